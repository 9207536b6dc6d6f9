"""``retask check SPEC_FILE|-``: parse, validate, abstract and translate a spec, and report it.

Exit 0 when valid; exit 2 on a bad spec, printing ``FILE:LINE:COL: message``, the offending line with a
caret, and what was expected. ``--scenario FILE`` checks against that scenario's vocabulary (names of
state, entities and lets); without it, the scenario the spec names in a leading ``# scenario: PATH``
comment, else the built-in point-robot vocabulary (state ``x``, ``y``).

Why in sim2d: the command line reads scenario files and the built-in lab (``retask_static``); the check
itself (``core.check.check_text``) needs only a vocabulary, so core stays free of files and worlds.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

from core.check import check_text
from core.errors import RetaskError, SpecError
from core.vocabulary import POINT_ROBOT, Vocabulary
from retask_static import resolve
from sim2d.robot.scenario import load_scenario

_DIRECTIVE = re.compile(r"^\s*#\s*scenario:\s*(\S+)\s*$")


def declared_scenario(text: str, spec_path: str | None) -> str | None:
    """A spec may name the world it is written for in a leading comment ``# scenario: PATH`` (relative to
    the spec file), so ``retask check static/specs/collect.stl`` needs no ``--scenario``."""
    for line in text.splitlines()[:10]:
        m = _DIRECTIVE.match(line)
        if m:
            base = os.path.dirname(spec_path) if spec_path else "."
            return os.path.normpath(os.path.join(base, m.group(1)))
    return None


def _vocabulary(path: str | None) -> Vocabulary:
    return POINT_ROBOT if path is None else load_scenario(path).vocabulary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="retask check", description=__doc__.splitlines()[0])
    ap.add_argument("spec", help="spec file, a built-in name (e.g. collect), or - for standard input")
    ap.add_argument("--scenario", help="check against this scenario's vocabulary (a file or a built-in name)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    args.spec = resolve("spec", args.spec)
    source = "<stdin>" if args.spec == "-" else args.spec
    try:
        if args.spec == "-":
            text = sys.stdin.read()
        else:
            with open(args.spec, encoding="utf-8") as fh:
                text = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"{source}: cannot read: {exc}"
        print(json.dumps({"ok": False, "error": {"message": msg, "line": None, "column": None}})
              if args.json else msg, file=sys.stdout if args.json else sys.stderr)
        return 2
    try:
        scenario = args.scenario and resolve("scenario", args.scenario)
        scenario = scenario or declared_scenario(text, None if args.spec == "-" else args.spec)
        vocab = _vocabulary(scenario)
        out = check_text(text, vocab, source)
    except SpecError as exc:
        if args.json:
            print(json.dumps({"ok": False, "error": {"message": exc.message, "line": exc.line,
                                                     "column": exc.column, "expected": exc.expected}}))
        else:
            print(exc.format(), file=sys.stderr)
        return 2
    except RetaskError as exc:
        if args.json:
            print(json.dumps({"ok": False, "error": {"message": exc.message, "line": None, "column": None}}))
        else:
            print(f"{source}: {exc.message}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"spec ({source}):\n  {out['spec']}")
    print(f"LTL:\n  {out['ltl']}")
    print("propositions:")
    for p in out["propositions"]:
        print(f"  {p['name']:>5}  {p['kind']:<8} {p['text']}" + (f"   (armed by {p['trigger']})"
                                                                    if p.get("trigger") else ""))
    print(f"events: {', '.join(out['events']) or '-'}")
    sizes = ", ".join(f"{a['states']} states/{a['edges']} edges" for a in out["automata"])
    print(f"automata ({len(out['automata'])} components, implicit product): {sizes}")
    print(f"prep time: {out['prep_ms']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
