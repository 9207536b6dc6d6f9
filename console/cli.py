"""``retask`` command line: ``check`` (parse, abstract, translate), ``sim`` (sim2d headless runner),
``console`` (operator console; ``--fleet NAME``: the fleet console), ``robot`` (one fleet robot on Zenoh),
``fleet`` (start a scenario's robots)."""

from __future__ import annotations

import sys

USAGE = "usage: retask {check,sim,console,robot,fleet} ...  (retask COMMAND --help for details)"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    # Why imports here, not at the top: each command loads only its own stack (``retask check`` needs no
    # viser or Zenoh, ``retask sim`` no viser: the console's imports take seconds). A start-up choice,
    # not a circle: none of these modules imports console.cli (tests/test_layers.py checks both).
    if cmd == "check":
        from sim2d.task.checkcli import main as run
    elif cmd == "sim":
        from sim2d.task.runner import main as run
    elif cmd == "console" and any(a == "--fleet" or a.startswith("--fleet=") for a in rest):
        from console.fleet import main as run
    elif cmd == "console":
        from console.startup import main as run
    elif cmd == "robot":
        from console.robot import main as run
    elif cmd == "fleet":
        from console.fleet import launch as run
    else:
        print(f"retask: unknown command {cmd!r}\n{USAGE}", file=sys.stderr)
        return 2
    if cmd == "console":  # before anything starts: a viser without the privates the console reads is refused
        from console.viser_adapter import ViserMismatch, check

        try:
            check(urdf="--no-urdf" not in rest and run.__module__ == "console.startup")
        except ViserMismatch as e:
            print(f"retask console: {e}", file=sys.stderr)
            return 2
    return run(rest)


if __name__ == "__main__":
    sys.exit(main())
