"""Shared generators for the hardening, soak and crash-log tests: spec text, good and bad.

Everything is seeded: a ``random.Random`` drives the plain generators, and the same grammar walk runs
under hypothesis through :func:`spec_strategy` (so hypothesis can shrink a failing case). Nothing here
knows what the parser accepts; the tests decide that by asking it.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "static" / "specs"
LAB_TOML = ROOT / "static" / "scenarios" / "lab.toml"


def spec_texts() -> dict[str, str]:
    """The shipped specs by file name."""
    return {p.name: p.read_text(encoding="utf-8") for p in sorted(SPECS.glob("*.stl"))}


LAB_SPECS = ("collect.stl", "collect_dep2.stl", "avoid.stl")
"""Shipped specs written for the lab vocabulary; the others use the point robot's."""

# ---------------------------------------------------------------- a grammar walk

STATE_NAMES = ("x", "y", "theta", "d", "z", "beta")
LET_NAMES = ("d_obj", "theta_obj", "z_obj", "d_obj2", "d_dep", "theta_dep", "d_dep2", "z_dep")
ENTITIES = ("obj1", "obj2", "dep1", "dep2", "cone1", "cone2")
EVENTS = ("pick", "alarm", "go")
UNKNOWN = ("q", "speed", "obj9", "Dist", "nan", "inf", "NaN", "Infinity", "d_ob", "x1", "let", "G", "F", "U")
NUMBERS = (
    "0", "1", "0.5", "2", "3", "10", "30", ".25", "1e3", "1e-3", "1e308", "1.7976931348623157e308",
    "1e309", "9" * 400, "0.0000000001", "123456789012345678901234567890", "4.9e-324", "00", "1.", "1E5",
)


class Walk:
    """A random walk of the spec grammar. ``pick(n)`` returns an int in [0, n): random or hypothesis."""

    def __init__(self, pick, max_depth: int = 4):
        self.pick = pick
        self.max_depth = max_depth

    def choice(self, seq):
        return seq[self.pick(len(seq))]

    def chance(self, p_percent: int) -> bool:
        return self.pick(100) < p_percent

    # -- expressions
    def name(self) -> str:
        r = self.pick(20)
        if r < 8:
            return self.choice(STATE_NAMES)
        if r < 17:
            return self.choice(LET_NAMES)
        return self.choice(UNKNOWN)

    def number(self) -> str:
        return self.choice(NUMBERS) if self.chance(30) else str(self.pick(20))

    def expr(self, d: int = 0) -> str:
        r = self.pick(12) if d < self.max_depth else self.pick(4)
        if r == 0:
            return self.number()
        if r in (1, 2):
            return self.name()
        if r == 3:
            return f"{self.choice(ENTITIES)}.{self.choice(('x', 'y', 'z', 'w'))}"
        if r == 4:
            return f"dist({self.choice(ENTITIES)})"
        if r == 5:
            return f"dist({self.number()}, {self.number()})"
        if r == 6:
            return f"bearing({self.choice(ENTITIES)})"
        if r == 7:
            f = self.choice(("abs", "sqrt", "sin", "cos"))
            return f"{f}({self.expr(d + 1)})"
        if r == 8:
            f = self.choice(("min", "max", "hypot", "atan2"))
            return f"{f}({self.expr(d + 1)}, {self.expr(d + 1)})"
        if r == 9:
            return f"-{self.expr(d + 1)}"
        if r == 10:
            return f"({self.expr(d + 1)})"
        return f"{self.expr(d + 1)} {self.choice(('+', '-', '*', '/', '^'))} {self.expr(d + 1)}"

    def pred(self, d: int = 0) -> str:
        return f"{self.expr(d + 1)} {self.choice(('<', '<=', '>', '>='))} {self.expr(d + 1)}"

    # -- state formulas
    def state(self, d: int = 0, events: bool = False) -> str:
        r = self.pick(10) if d < self.max_depth else 0
        if r <= 4:
            return self.choice(EVENTS) if events and self.chance(40) else self.pred(d)
        if r == 5:
            return f"!{self.state(d + 1, events)}" if self.chance(50) else f"!({self.state(d + 1, events)})"
        if r == 6:
            return f"({self.state(d + 1, events)})"
        op = self.choice((" & ", " | "))
        return op.join(self.state(d + 1, events) for _ in range(2 + self.pick(2)))

    def bound(self) -> str:
        r = self.pick(10)
        if r == 0:
            return f"[{self.pick(20)},inf]"
        if r == 1:  # possibly lo > hi
            return f"[{self.pick(40)},{self.pick(40)}]"
        if r == 2:
            return f"[{self.choice(NUMBERS)},{self.choice(NUMBERS)}]"
        lo = self.pick(10)
        return f"[{lo},{lo + 1 + self.pick(60)}]"

    def body(self, d: int) -> str:
        s = self.state(d + 1)
        return f"({s})" if self.chance(85) else s

    # -- temporal specs
    def spec(self, d: int = 0) -> str:
        r = self.pick(10) if d < self.max_depth else self.pick(3)
        if r == 0:
            return f"F{self.bound()}{self.body(d)}"
        if r == 1:
            return f"G{self.bound()}{self.body(d)}"
        if r == 2:
            return f"({self.state(d + 1)}) U{self.bound()} ({self.state(d + 1)})"
        if r in (3, 4, 5):
            arrow = "->" if self.chance(90) else "=>"
            return f"G({self.state(d + 1, events=True)} {arrow} {self.spec(d + 1)})"
        if r == 6:
            return f"({self.spec(d + 1)})"
        op = self.choice((" & ", " | ", "\n& ", "\n| "))
        return op.join(self.spec(d + 1) for _ in range(2 + self.pick(2)))

    def document(self) -> str:
        lines = []
        for _ in range(self.pick(3) if self.chance(25) else 0):
            lines.append(f"let {self.choice(('k', 'r', 'd_obj', 'x', 'G', 'w2'))} = {self.expr(2)}")
        if self.chance(10):
            lines.append("# a comment")
        lines.append(self.spec())
        return "\n".join(lines)


def random_spec(rng: random.Random, max_depth: int = 4) -> str:
    return Walk(rng.randrange, max_depth).document()


def spec_strategy(max_depth: int = 4):
    """The same walk as a hypothesis strategy (imported lazily: only the fuzz tests need hypothesis)."""
    from hypothesis import strategies as st

    @st.composite
    def _spec(draw):
        return Walk(lambda n: draw(st.integers(0, n - 1)), max_depth).document()

    return _spec()


# ---------------------------------------------------------------- mutation

LOOKALIKES = {
    "F": ["Ｆ", "Ϝ"],  # fullwidth F, Greek digamma
    "G": ["Ｇ", "Ԍ"],
    "U": ["Ｕ", "Ս"],
    "a": ["а"],  # Cyrillic a
    "e": ["е"],  # Cyrillic e
    "o": ["о", "ο"],  # Cyrillic o, Greek omicron
    "x": ["х"],  # Cyrillic ha
    "p": ["р"],  # Cyrillic er
    "(": ["（", "❨"],
    ")": ["）", "❩"],
    "[": ["［"],
    "]": ["］"],
    "<": ["＜", "‹", "≺"],
    ">": ["＞", "›"],
    "-": ["−", "–", "‐"],
    "&": ["＆", "∧"],
    "|": ["｜", "∨", "ǀ"],
    ",": ["，", "‚"],
    ".": ["．", "·"],
    "0": ["０", "٠", "𝟎"],
    "1": ["１", "١", "l"],
    " ": ["\u00a0", "\u2009", "\u200b", "\u3000", "\t", "\v"],
}
INSERTS = list("()[]<>=!&|-+*/^.,;#\n GFU0123456789e") + [
    "inf", "nan", "-inf", "1e999", "let ", "->", "=>", "dist(", "bearing(", "abs(", "G(", "F[0,1](", "U[0,1]",
    "\x00", "\ufeff", "\ud800", "é", "∞", "🤖", "\r\n", "\\", "'", '"', "${x}", "__import__('os')",
]


def mutate(text: str, rng: random.Random, n_ops: int | None = None) -> str:
    """Apply 1..4 random edits: delete, insert, replace, swap, duplicate, look-alike, digit bump."""
    s = list(text)
    for _ in range(n_ops or 1 + rng.randrange(4)):
        if not s:
            s = list(rng.choice(INSERTS))
            continue
        i = rng.randrange(len(s))
        op = rng.randrange(8)
        if op == 0:
            del s[i : i + 1 + rng.randrange(3)]
        elif op == 1:
            s[i:i] = list(rng.choice(INSERTS))
        elif op == 2:
            s[i] = rng.choice(INSERTS)
        elif op == 3:
            j = rng.randrange(len(s))
            s[i], s[j] = s[j], s[i]
        elif op == 4:
            j = min(len(s), i + 1 + rng.randrange(20))
            s[i:i] = s[i:j]
        elif op == 5:
            cands = [k for k, c in enumerate(s) if c in LOOKALIKES]
            if cands:
                k = rng.choice(cands)
                s[k] = rng.choice(LOOKALIKES[s[k]])
        elif op == 6:
            digits = [k for k, c in enumerate(s) if c.isdigit()]
            if digits:
                k = rng.choice(digits)
                s[k] = str((int(s[k]) + 1 + rng.randrange(9)) % 10) if s[k].isascii() else "1"
        else:
            s[i] = s[i].upper() if s[i].islower() else s[i].lower()
    return "".join(s)


def random_bytes_text(rng: random.Random, n: int) -> str:
    """Bytes as the API or a file might deliver them, decoded the lenient ways a client might."""
    raw = bytes(rng.randrange(256) for _ in range(n))
    how = rng.randrange(3)
    if how == 0:
        return raw.decode("latin-1")
    if how == 1:
        return raw.decode("utf-8", "replace")
    return raw.decode("utf-8", "surrogateescape")


def random_unicode(rng: random.Random, n: int) -> str:
    out = []
    for _ in range(n):
        r = rng.randrange(10)
        if r < 4:
            out.append(chr(rng.randrange(32, 127)))
        elif r < 6:
            out.append(chr(rng.randrange(0x80, 0x800)))
        elif r < 8:
            out.append(chr(rng.randrange(0x800, 0xD800)))
        elif r == 8:
            out.append(chr(rng.randrange(0xE000, 0x110000)))
        else:
            out.append(chr(rng.randrange(0, 32)))
    return "".join(out)


def special_inputs() -> list[tuple[str, str]]:
    """Named pathological inputs: sizes, depths, numbers, look-alikes, injections."""
    alarm = "G(alarm -> F[0,7](dist(3, 4) < 1))"
    out = [
        ("empty", ""),
        ("blank", " \n\t\r "),
        ("comment only", "# nothing here\n"),
        ("nul", "\x00"),
        ("bom", "\ufeff" + alarm),
        ("lone surrogate", "G[0,1](x < 1)\ud800"),
        ("1 MB of x", "x" * (1 << 20)),
        ("1 MB valid prefix", alarm + " & G[0,1](x < 1)" * 70000),
        ("1 MB comment", "#" + "a" * (1 << 20) + "\n" + alarm),
        ("just over 64 KiB", alarm + " " * (64 * 1024)),
        ("64 KiB of é", "G[0,1](x < 1) #" + "é" * 40000),
        ("1e5 open parens", "(" * 100_000),
        ("1e5 nested parens", "G[0,1](" + "(" * 100_000 + "x < 1" + ")" * 100_000 + ")"),
        ("1e5 close parens", ")" * 100_000),
        ("3e4 nested parens", "G[0,1](" + "(" * 30_000 + "x < 1" + ")" * 30_000 + ")"),
        ("5e3 nested triggers", "G(a -> " * 5_000 + "F[0,1](x > 1)" + ")" * 5_000),
        ("1e5 brackets", "F" + "[" * 100_000),
        ("1e5 nots", "G[0,1](" + "!" * 100_000 + "(x < 1))"),
        ("1e5 minus", "G[0,1](" + "-" * 100_000 + "x < 1)"),
        ("1e5 plus chain", "G[0,1](" + "x + " * 15_000 + "x < 1)"),
        ("long and chain", " & ".join(["G[0,1](x < 1)"] * 4000)),
        ("long or chain", " | ".join(["F[0,1](x > 1)"] * 4000)),
        ("1e4 nested triggers", "G(a -> " * 10_000 + "F[0,1](x > 1)" + ")" * 10_000),
        ("deep abs", "G[0,1](" + "abs(" * 1000 + "x" + ")" * 1000 + " < 1)"),
        ("deep power", "G[0,1](" + "x ^ " * 3000 + "2 < 1)"),
        ("huge number", "G[0,1](x < " + "9" * 5000 + ")"),
        ("huge exponent", "G[0,1](x < 1e99999999999999)"),
        ("overflow float", "G[0,1](x < 1e309)"),
        ("max float", "G[0,1](x < 1.7976931348623157e308)"),
        ("denormal", "G[0,1](x < 4.9e-325)"),
        ("huge bound", "F[0,1e309](x > 1)"),
        ("huge bound digits", "F[0," + "9" * 400 + "](x > 1)"),
        ("huge finite bound", "F[0,1e308](x > 1)"),
        ("bound lo > hi", "F[9,7](x > 1)"),
        ("negative bound", "F[-1,7](x > 1)"),
        ("negative zero bound", "F[-0,7](x > 1)"),
        ("inf lower bound", "F[inf,inf](x > 1)"),
        ("nan bound", "F[0,nan](x > 1)"),
        ("nan literal", "G[0,1](x < nan)"),
        ("NaN literal", "G[0,1](x < NaN)"),
        ("inf literal", "G[0,1](x < inf)"),
        ("-inf literal", "G[0,1](x > -inf)"),
        ("Infinity literal", "G[0,1](x < Infinity)"),
        ("float('nan')", "G[0,1](x < float('nan'))"),
        ("0/0", "G[0,1](x < 0/0)"),
        ("1/0", "G[0,1](x < 1/0)"),
        ("sqrt(-1)", "G[0,1](x < sqrt(-1))"),
        ("(-1)^0.5", "G[0,1](x < (-1)^0.5)"),
        ("10^400", "G[0,1](x < 10^400)"),
        ("unknown name", "G[0,1](speed < 1)"),
        ("unknown entity", "G[0,1](dist(obj9) < 1)"),
        ("unknown attribute", "G[0,1](obj1.w < 1)"),
        ("unknown function", "G[0,1](tan(x) < 1)"),
        ("wrong arity", "G[0,1](dist(1, 2, 3) < 1)"),
        ("event in predicate", "G[0,1](pick < 1)"),
        ("entity as number", "G[0,1](obj1 < 1)"),
        ("keyword as let", "let G = 1\nG[0,1](x < 1)"),
        ("let shadows state", "let x = 1\nG[0,1](x < 1)"),
        ("let cycle", "let a = b\nlet b = a\nG[0,1](a < 1)"),
        ("let twice", "let a = 1\nlet a = 2\nG[0,1](a < 1)"),
        ("temporal in predicate", "G[0,1](F[0,1](x < 1) < 1)"),
        ("not temporal", "!F[0,1](x < 1)"),
        ("bare predicate", "x < 1"),
        ("bare event", "alarm"),
        ("python", "__import__('os').system('true')"),
        ("python eval", "eval('1')"),
        ("shell", "$(rm -rf /)"),
        ("json", json.dumps({"op": "modify", "spec": alarm})),
        ("html", "<script>alert(1)</script>"),
        ("format string", "{0.__class__}"),
        ("crlf", alarm.replace(" ", "\r\n")),
        ("tabs and vt", alarm.replace(" ", "\t\v\f")),
        ("fullwidth F", "Ｆ[0,1](x > 1)"),
        ("fullwidth G", "Ｇ(alarm -> F[0,7](dist(3, 4) < 1))"),
        ("cyrillic a in alarm", "G(аlarm -> F[0,7](dist(3, 4) < 1))"),
        ("cyrillic x", "G[0,1](х < 1)"),
        ("cyrillic o in obj1", "G[0,1](dist(оbj1) < 1)"),
        ("greek omicron in d_obj", "G(pick -> F[0,30](d_οbj < 1))"),
        ("fullwidth parens", "G[0,1]（x < 1）"),
        ("unicode minus", "G[0,1](x > −1)"),
        ("unicode less", "G[0,1](x ＜ 1)"),
        ("unicode and", "G[0,1](x < 1) ∧ F[0,1](y > 1)"),
        ("arabic digit", "G[0,1](x < ١)"),
        ("fullwidth digit", "G[0,1](x < １)"),
        ("math bold digit", "G[0,1](x < 𝟏)"),
        ("nbsp", "G[0,1](x\u00a0< 1)"),
        ("zero width space", "G[0,1](x\u200b< 1)"),
        ("rtl override", "G[0,1](x < 1)\u202e"),
        ("emoji", "G[0,1](🤖 < 1)"),
        ("combining", "G\u0301[0,1](x < 1)"),
        ("ligature", "G[0,1](ﬁ < 1)"),
        ("arrow unicode", "G(alarm → F[0,7](x > 1))"),
    ]
    return out
