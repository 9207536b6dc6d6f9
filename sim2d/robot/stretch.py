"""The Hello Robot Stretch as the controller sees it, and the wheel commands the simulator applies.

State and control are the paper's (§V):

    x = [x, y, theta, d, z, beta]        u = [v_x, v_y, omega, v_d, v_z, v_beta]

Units and limits live in ONE place, :class:`StretchLimits` (docs/stretch.md repeats them for the README):

- ``x, y`` metres: the base origin, the midpoint of the drive-wheel axle (the point the base rotates about).
- ``theta`` radians: base heading (direction of forward driving), unwrapped.
- ``d`` metres: gripper-tip distance from the base origin, perpendicular to the heading. The arm points
  sideways, towards ``theta + pi/2``, so the paper's theta_E = |theta - atan2(E.y - y, E.x - x) + pi/2| is 0
  exactly when entity E lies on the arm's line; then ``d = dist(E)`` puts the tip on E. Range [0, 1.1] m:
  an *idealised* reach measured from the base origin. The real telescoping stroke is 0.52 m, mounted
  off-centre; the paper's spec (``|d - d_obj| < 0.05`` right after ``d_obj < 1``, ``d < 0.2`` while
  carrying) needs a reach of about 1 m from the base reference point, so we model that.
- ``z`` metres: lift height of the gripper, range [0, 1.1] m at <= 0.15 m/s.
- ``beta`` centimetres: gripper aperture, range [0, 12.5] cm at <= 5 cm/s; ``beta < 1`` is closed and
  ``beta > 3`` is open in the paper's numbers.

The controller sees a holonomic, control-affine base (drift 0, input matrix identity, box bounds), as the
paper says. The simulator turns (v_x, v_y, omega) into differential-drive commands (v, w) with
:func:`wheel_command`: feedback linearisation about a reference point ``lookahead`` metres ahead of the
axle, faded in with the planar speed, plus the controller's own omega:

    v     = cos(theta) v_x + sin(theta) v_y                  (the forward part is always driven)
    w_fl  = (-sin(theta) v_x + cos(theta) v_y) / lookahead   (turn so the reference point moves sideways)
    w     = sigma(|(v_x, v_y)|) * w_fl + omega

sigma is 0 below ``fl_speed_lo`` (0.16 m/s), 1 above ``fl_speed_hi`` (0.21 m/s), smooth in between. Driving
(the controller asks for 0.2-0.3 m/s) is thus full feedback linearisation: the look-ahead point moves with
(v_x, v_y) and the axle follows it, lagging by at most ``lookahead``. Slow planar commands, which the
controller issues while it aligns, reaches with the arm or deposits, do not turn the base: only their
forward part is driven and the heading follows the controller's omega. (A diff drive cannot move sideways,
which is exactly where the arm points; feedback-linearising a small sideways correction would swing the
heading, and with it the arm, by far more than the 0.1 rad alignment the spec asks for.) With
(v_x, v_y) = 0 the base turns in place about the axle at omega, which leaves (x, y) and every ``dist``
unchanged. (v, w) is then saturated: |v| <= base_speed, |w| <= yaw_rate, and both wheel speeds
v +- w track/2 <= wheel_speed, by scaling (v, w) together so the reference point keeps its direction.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

STATE_NAMES = ("x", "y", "theta", "d", "z", "beta")
POSITION_NAMES = STATE_NAMES[:2]
HEADING_NAME = STATE_NAMES[2]
JOINT_NAMES = STATE_NAMES[3:]
"""The arm's reach d (m), the lift height z (m) and the gripper opening beta (cm): ``StretchLimits.ranges``
order."""
CONTROL_NAMES = ("vx", "vy", "omega", "vd", "vz", "vbeta")
ARM_OFFSET = math.pi / 2
"""The arm points at heading + ARM_OFFSET (the paper's + pi/2 in theta_obj)."""


@dataclass(frozen=True)
class StretchLimits:
    """Every limit and unit of the simulated Stretch (Hello Robot's published parameters where they exist)."""

    # base (differential drive)
    base_speed: float = 0.3
    """m/s, forward speed of the base (Hello Robot: 0.3 m/s)."""
    base_accel: float = 0.3
    """m/s^2, wheel acceleration limit (Hello Robot: 0.3 m/s^2); the world applies it to the wheel speeds when
    ``accel_limit`` is on (off by default: the controller commands velocities)."""
    track: float = 0.3153
    """m, distance between the drive wheels."""
    wheel_speed: float = 0.3
    """m/s, per-wheel speed limit."""
    yaw_rate: float = 1.6
    """rad/s, base turn rate cap (2 * wheel_speed / track = 1.90 rad/s turning in place; capped lower)."""
    lookahead: float = 0.1
    """m, feedback-linearisation reference point ahead of the axle."""
    fl_speed_lo: float = 0.16
    """m/s; planar commands slower than this do not turn the base (see the module docstring)."""
    fl_speed_hi: float = 0.21
    """m/s; planar commands faster than this are fully feedback-linearised."""
    base_radius: float = 0.17
    """m, collision footprint of the base (a circle)."""
    # arm (telescoping, idealised reach from the base origin)
    d_min: float = 0.0
    d_max: float = 1.1
    """m; idealised (the real stroke is 0.52 m, mounted off-centre)."""
    arm_speed: float = 0.4
    """m/s (Hello Robot: 0.4 m/s)."""
    # lift
    z_min: float = 0.0
    z_max: float = 1.1
    """m (Hello Robot: 0-1.10 m)."""
    lift_speed: float = 0.15
    """m/s (Hello Robot: 0.15 m/s)."""
    # gripper aperture, centimetres
    beta_min: float = 0.0
    beta_max: float = 12.5
    """cm (Hello Robot: ~0.125 m open)."""
    gripper_speed: float = 5.0
    """cm/s."""
    beta_closed: float = 1.0
    """cm; the paper's ``beta < 1`` means closed."""
    beta_open: float = 3.0
    """cm; the paper's ``beta > 3`` means open."""
    # grasping
    grasp_beta: float = 1.5
    """cm; closing below this with an object at the tip grasps it."""
    grasp_planar_tol: float = 0.12
    """m; tip-to-object planar distance for a grasp. The paper's own tolerances (|d - d_obj| < 0.05 and
    theta_obj < 0.1 rad at d_obj < 1 m) allow a tip error up to sqrt(0.05^2 + 0.1^2) = 0.112 m, so a
    tighter grasp tolerance would let Ψ_collect be satisfied with the object left behind."""
    grasp_z_tol: float = 0.06
    """m; |z - object z| for a grasp."""
    release_beta: float = 3.0
    """cm; opening above this releases a held object."""

    @property
    def planar_speed(self) -> float:
        """Per-axis bound on v_x and v_y given to the controller: base_speed / sqrt(2) = 0.212 m/s.

        The core's models have box bounds; this is the square inscribed in the 0.3 m/s disc, so every
        command in the box is one the base can actually drive, and the controller's time estimates
        (fastest rate under the box) are achievable. Diagonal commands reach the full 0.3 m/s.
        """
        return self.base_speed / math.sqrt(2.0)

    def ranges(self) -> tuple[tuple[float, float], ...]:
        """(lo, hi) per joint state, in ``JOINT_NAMES`` order (d, z, beta)."""
        return ((self.d_min, self.d_max), (self.z_min, self.z_max), (self.beta_min, self.beta_max))

    def as_dict(self) -> dict:
        return asdict(self)


DEFAULT_LIMITS = StretchLimits()


@dataclass(frozen=True)
class StretchModel:
    """``core.model.Model`` for the Stretch: xdot = u (holonomic base, kinematic joints), box bounds on u."""

    limits: StretchLimits = DEFAULT_LIMITS
    state_names: tuple[str, ...] = STATE_NAMES
    control_names: tuple[str, ...] = CONTROL_NAMES
    _umax: np.ndarray = field(default=None, compare=False, repr=False, hash=False)  # type: ignore[assignment]
    _eye: np.ndarray = field(default=None, compare=False, repr=False, hash=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        L = self.limits
        umax = np.array(
            [L.planar_speed, L.planar_speed, L.yaw_rate, L.arm_speed, L.lift_speed, L.gripper_speed],
            dtype=float,
        )
        umax.setflags(write=False)
        eye = np.eye(6)
        eye.setflags(write=False)
        object.__setattr__(self, "_umax", umax)
        object.__setattr__(self, "_eye", eye)

    @property
    def u_max(self) -> np.ndarray:
        return self._umax

    @property
    def u_min(self) -> np.ndarray:
        return -self._umax

    @property
    def control_weights(self) -> np.ndarray:
        """Cost of each control in the CBF-QP. Driving the base sideways turns a differential drive (the
        feedback linearisation's w_fl = v_lateral / lookahead) and so loses the arm's alignment: the arm,
        lift, gripper and turning in place do what they can before the base translates."""
        return np.array([100.0, 100.0, 1.0, 1.0, 1.0, 1.0])

    def drift(self, x: np.ndarray) -> np.ndarray:
        return np.zeros(6)

    def input_matrix(self, x: np.ndarray) -> np.ndarray:
        return self._eye

    def realized_input_matrix(self, x: np.ndarray) -> np.ndarray:
        """The base moves its centre only along its heading (``wheel_command``: v = the commanded planar
        velocity projected on the heading, the lateral part turns it): the planar block is h h^T."""
        c, s = math.cos(float(x[2])), math.sin(float(x[2]))
        m = np.eye(6)
        m[0, 0], m[0, 1], m[1, 0], m[1, 1] = c * c, c * s, s * c, s * s
        return m


def arm_direction(theta: float) -> tuple[float, float]:
    """Unit vector the arm extends along (heading + pi/2); nan for a non-finite heading (math.sin raises)."""
    if not math.isfinite(theta):
        return math.nan, math.nan
    return -math.sin(theta), math.cos(theta)


def tip_position(x) -> tuple[float, float, float]:
    """Gripper tip (x, y, z) in metres for a state vector ``[x, y, theta, d, z, beta]``."""
    ax, ay = arm_direction(float(x[2]))
    d = float(x[3])
    return float(x[0]) + d * ax, float(x[1]) + d * ay, float(x[4])


def reference_point(x, limits: StretchLimits = DEFAULT_LIMITS) -> tuple[float, float]:
    """The feedback-linearisation point ``lookahead`` ahead of the axle."""
    th = float(x[2])
    return float(x[0]) + limits.lookahead * math.cos(th), float(x[1]) + limits.lookahead * math.sin(th)


def fl_weight(speed: float, limits: StretchLimits = DEFAULT_LIMITS) -> float:
    """sigma: 0 below fl_speed_lo, 1 above fl_speed_hi, smoothstep in between."""
    lo, hi = limits.fl_speed_lo, limits.fl_speed_hi
    if speed <= lo:
        return 0.0
    if speed >= hi:
        return 1.0
    s = (speed - lo) / (hi - lo)
    return s * s * (3.0 - 2.0 * s)


def wheel_command(
    theta: float, vx: float, vy: float, omega: float, limits: StretchLimits = DEFAULT_LIMITS
) -> tuple[float, float]:
    """Unicycle command (v, w) for a holonomic (vx, vy) of the reference point plus a turn rate omega.

    See the module docstring for the blend and the saturation.
    """
    c, s = math.cos(theta), math.sin(theta)
    v = c * vx + s * vy
    sigma = fl_weight(math.hypot(vx, vy), limits)
    w = sigma * (-s * vx + c * vy) / limits.lookahead + omega
    return saturate_unicycle(v, w, limits)


def saturate_unicycle(v: float, w: float, limits: StretchLimits = DEFAULT_LIMITS) -> tuple[float, float]:
    """Scale (v, w) by one factor so that |v|, |w| and both wheel speeds respect the limits."""
    if not (math.isfinite(v) and math.isfinite(w)):
        return 0.0, 0.0
    k = 1.0
    av, aw = abs(v), abs(w)
    if av > limits.base_speed:
        k = min(k, limits.base_speed / av)
    if aw > limits.yaw_rate:
        k = min(k, limits.yaw_rate / aw)
    wheel = av + aw * limits.track / 2
    if wheel > limits.wheel_speed:
        k = min(k, limits.wheel_speed / wheel)
    return v * k, w * k


def wheel_speeds(v: float, w: float, limits: StretchLimits = DEFAULT_LIMITS) -> tuple[float, float]:
    """(left, right) wheel rim speeds in m/s for a unicycle command."""
    h = w * limits.track / 2
    return v - h, v + h


def clip_joint_rates(u, limits: StretchLimits = DEFAULT_LIMITS) -> tuple[float, float, float]:
    """(v_d, v_z, v_beta) clipped to their speed limits (NaN -> 0)."""
    out = []
    for val, lim in ((u[3], limits.arm_speed), (u[4], limits.lift_speed), (u[5], limits.gripper_speed)):
        f = float(val)
        if not math.isfinite(f):
            f = 0.0
        out.append(min(lim, max(-lim, f)))
    return out[0], out[1], out[2]


LIMIT_WORDS = {"d": "m reach", "z": "m lift height", "beta": "cm gripper opening"}
"""How the predictor names a joint limit in a warning: 'd > 1.5 is beyond the 1.1 m reach'."""


def state_box(limits: StretchLimits, arena: tuple[float, float]) -> tuple[tuple[float, float], ...]:
    """The state limits (lo, hi) per state variable: the arena for the base, the joint ranges, any heading."""
    w, h = arena
    return ((0.0, float(w)), (0.0, float(h)), (-math.inf, math.inf)) + limits.ranges()


def kinematic_advance(limits: StretchLimits, box: tuple[tuple[float, float], ...], substep: float = 0.05):
    """x after applying u for dt on the differential drive the simulator drives (``wheel_command``, no
    collisions), joints clipped to their rates and ranges: the predictor's model of the Stretch. Why not
    the controller's holonomic model: a diff drive turns before it drives sideways, and a prediction that
    ignores that promises deadlines the robot then misses by seconds."""
    lo = np.array([b[0] for b in box], float)
    hi = np.array([b[1] for b in box], float)

    def advance(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        n = max(1, int(math.ceil(dt / substep - 1e-9)))
        hstep = dt / n
        px, py, th = float(x[0]), float(x[1]), float(x[2])
        vx, vy, om = float(u[0]), float(u[1]), float(u[2])
        for _ in range(n):
            v, w = wheel_command(th, vx, vy, om, limits)
            px += hstep * v * math.cos(th)
            py += hstep * v * math.sin(th)
            th += hstep * w
        vd, vz, vb = clip_joint_rates(u, limits)
        out = np.array([px, py, th, x[3] + dt * vd, x[4] + dt * vz, x[5] + dt * vb], float)
        return np.clip(out, lo, hi)

    return advance


def grasp_stepper(limits: StretchLimits, objects: dict, depots: dict, held: str | None):
    """The world's grasp and release rules for the predictor, over the env vector: ``objects`` and ``depots``
    map names to their (x, y, z) env indices. A held object follows the tip; closing below ``grasp_beta``
    with the tip at an object grasps it; opening above ``release_beta`` puts it down (on a depot's top under
    it, else the floor). Why: the spec's triggers read where the object is (``d_obj < 1 & theta_obj < 0.1``
    stays true while it is carried), so a prediction with objects frozen in place re-arms what the run
    does not."""
    state = {"held": held}

    def step(x0: np.ndarray, x1: np.ndarray, env: np.ndarray) -> np.ndarray:
        tx, ty, tz = tip_position(x1)
        h = state["held"]
        if h is None and x0[5] >= limits.grasp_beta > x1[5]:
            for name, (ix, iy, iz) in objects.items():
                if (math.hypot(env[ix] - tx, env[iy] - ty) <= limits.grasp_planar_tol
                        and abs(env[iz] - tz) <= limits.grasp_z_tol):
                    state["held"] = h = name
                    break
        elif h is not None and x0[5] <= limits.release_beta < x1[5]:
            ix, iy, iz = objects[h]
            env[ix], env[iy] = tx, ty
            env[iz] = next((env[dz] for dx, dy, dz, r in depots.values()
                            if math.hypot(env[dx] - tx, env[dy] - ty) <= r), 0.0)
            state["held"] = None
            return env
        if h is not None:
            ix, iy, iz = objects[h]
            env[ix], env[iy], env[iz] = tx, ty, tz
        return env

    return step
