"""A lean LALR driver over lark's own parse tables and the spec grammar's callbacks (core/parse.py).

Why its own module: it reads lark's internals (``parser.parser.parser.parse_table``, ``lalr_analysis.Shift``,
rule options), which are not a public API, so lark is pinned to the minor release it was written against
(pyproject.toml: ``lark>=1.3,<1.4``) and tests/test_parse.py checks it against lark's own loop on the
project's whole spec corpus and on fuzzed text. If lark's internals move, constructing it fails and
core/parse.py uses lark's own loop (the same results, ~3x slower).
"""

from __future__ import annotations

import re

from lark import Lark, Transformer

try:  # lark's internals (lark's own loop is used without them)
    from lark.parsers.lalr_analysis import Shift
except ImportError:  # pragma: no cover - another lark version
    Shift = None


class _Tok(str):
    """A lexed terminal: the text, with the fields the callbacks read (a cheap stand-in for lark.Token)."""

    __slots__ = ("type", "line", "column")


class FastLALR:
    """A lean driver over lark's own LALR tables and the same callbacks (about 3x faster than lark's loop).

    Why: lark's generic loop costs ~1 ms for Psi_collect, mostly unit reductions through the precedence
    ladder; here they are a single goto, filtered tokens are never built, and children are filtered by
    precomputed indices. It accepts exactly what lark accepts on the happy path; on any lexing or parse
    failure it returns None and parse() re-runs lark, which then produces the result or the error.
    """

    SHIFT, UNIT, PICK, CALL, SPLICE = range(5)

    def __init__(self, lark: Lark, build: Transformer):
        if Shift is None:  # pragma: no cover
            raise RuntimeError("lark's LALR internals are not where this driver expects them")
        table = lark.parser.parser.parser.parse_table
        self.start_states = {str(k): v for k, v in table.start_states.items()}
        self.end_states = {str(k): v for k, v in table.end_states.items()}
        self._lexer(lark)
        self.units: dict[tuple[int, int, str], int] = {}
        self._tables(table, self._rules(lark, build), {t.name for t in lark.terminals} | {"$END"})

    def _lexer(self, lark: Lark) -> None:
        """One master regex over the terminals; keywords are NAMEs looked up afterwards."""
        name_re = next(t for t in lark.terminals if t.name == "NAME").pattern.to_regexp()
        self.keywords: dict[str, str] = {}
        parts = []
        terms = sorted(lark.terminals, key=lambda t: (-t.priority, -t.pattern.max_width, t.name))
        for t in terms:
            if t.pattern.type == "str" and re.fullmatch(name_re, t.pattern.value):
                self.keywords[t.pattern.value] = t.name
                continue
            parts.append(f"(?P<{t.name}>{t.pattern.to_regexp()})")
        # Blanks before a token are skipped inside the match; newlines go through the ignore terminal.
        self.master = re.compile(r"[ \t\f\r]*(?:" + "|".join(parts) + ")")
        self.skip = frozenset(lark.ignore_tokens)
        self.keep_terms = frozenset(t.name for t in lark.terminals if not t.name.startswith("_"))

    def _rules(self, lark: Lark, build: Transformer) -> dict:
        """Per grammar rule, how a reduction builds its value: (kind, arguments)."""
        rule_info = {}
        for r in lark.rules:
            keep = []
            for i, sym in enumerate(r.expansion):
                if sym.is_term and sym.filter_out:
                    continue
                keep.append((i, (not sym.is_term) and sym.name.startswith("_")))
            origin = str(r.origin.name)
            size = len(r.expansion)
            if origin.startswith("_"):  # EBNF helper: its children are spliced into the parent
                rule_info[r] = (self.SPLICE, (size, tuple(keep), None, origin))
            elif r.options.expand1 and r.alias is None and len(keep) == 1 and not keep[0][1]:
                if size == 1:
                    rule_info[r] = (self.UNIT, origin)
                else:
                    rule_info[r] = (self.PICK, (size, keep[0][0], origin))
            else:
                fn = getattr(build, str(r.alias or origin))
                if any(sp for _, sp in keep):
                    rule_info[r] = (self.SPLICE, (size, tuple(keep), fn, origin))
                else:  # children by negative index into the value stack
                    rule_info[r] = (self.CALL, (size, tuple(i - size for i, _ in keep), fn, origin))
        return rule_info

    def _tables(self, table, rule_info: dict, term_names: set[str]) -> None:
        """lark's parse table as plain dicts: actions on terminals, gotos on rules."""
        self.actions: dict[int, dict[str, tuple]] = {}
        self.goto: dict[int, dict[str, int]] = {}
        for st, acts in table.states.items():
            a: dict[str, tuple] = {}
            g: dict[str, int] = {}
            for sym, (action, arg) in acts.items():
                sym = str(sym)
                if action is Shift:
                    if sym in term_names:
                        a[sym] = (self.SHIFT, arg)
                    else:
                        g[sym] = arg
                else:
                    a[sym] = rule_info[arg]
            self.actions[st] = a
            self.goto[st] = g

    def lex(self, text: str) -> list[tuple[str, _Tok | None]] | None:
        """(terminal type, token or None for filtered terminals), ending with ("$END", None); None if a
        character matches no terminal."""
        keywords, keep_terms, match, skip = self.keywords, self.keep_terms, self.master.match, self.skip
        out: list[tuple[str, _Tok | None]] = []
        line, line_start, pos, n = 1, 0, 0, len(text)
        while pos < n:
            m = match(text, pos)
            if m is None:
                if text[pos:].isspace():
                    break
                return None
            g = tt = m.lastgroup
            pos = m.end()
            if tt in skip:
                val = m.group(g)
                c = val.count("\n")
                if c:
                    line += c
                    line_start = m.start(g) + val.rindex("\n") + 1
                continue
            if tt == "NAME":
                tt = keywords.get(m.group(g), "NAME")
            if tt in keep_terms:
                tok = _Tok(m.group(g))
                tok.type = tt
                tok.line = line
                tok.column = m.start(g) - line_start + 1
                out.append((tt, tok))
            else:
                out.append((tt, None))
        out.append(("$END", None))
        return out

    def parse(self, text: str, start: str):
        tokens = self.lex(text)
        if tokens is None:
            return None
        actions, goto, units = self.actions, self.goto, self.units
        SHIFT, UNIT, PICK, CALL = self.SHIFT, self.UNIT, self.PICK, self.CALL
        ss = [self.start_states[start]]
        vs: list = []
        end = self.end_states[start]
        for tt, tok in tokens:
            while True:
                top = ss[-1]
                a = actions[top].get(tt)
                if a is None:
                    return None
                kind, arg = a
                if kind is SHIFT:
                    ss.append(arg)
                    vs.append(tok)
                    break
                if kind is UNIT:  # a chain of unit reductions depends only on (below, top, lookahead)
                    key = (ss[-2], top, tt)
                    new = units.get(key)
                    if new is None:
                        new = units[key] = self._unit_chain(ss[-2], arg, tt, end)
                    ss[-1] = new
                    if tt == "$END" and new == end:
                        return vs[-1]
                    continue
                if kind is CALL:
                    size, idx, fn, origin = arg
                    v = fn([vs[i] for i in idx])
                elif kind is PICK:
                    size, idx, origin = arg
                    v = vs[idx - size]
                else:
                    size, v, origin = _splice(arg, vs)
                del ss[-size:]
                del vs[-size:]
                ss.append(goto[ss[-1]][origin])
                vs.append(v)
                if tt == "$END" and ss[-1] == end:
                    return v
        return None  # pragma: no cover - "$END" always ends the loop above

    def _unit_chain(self, below: int, origin: str, tt: str, end: int) -> int:
        """The state a chain of unit reductions from ``below`` ends in, under lookahead ``tt``."""
        actions, goto = self.actions, self.goto
        new = goto[below][origin]
        while True:
            b = actions[new].get(tt)
            if b is None or b[0] is not self.UNIT or (tt == "$END" and new == end):
                return new
            new = goto[below][b[1]]


def _splice(arg: tuple, vs: list) -> tuple[int, object, str]:
    """A reduction whose children include EBNF helpers' lists, spliced in: (size, value, rule name)."""
    size, keep, fn, origin = arg
    base = len(vs) - size
    ch: list = []
    for i, splice in keep:
        if splice:
            ch.extend(vs[base + i])
        else:
            ch.append(vs[base + i])
    return size, (ch if fn is None else fn(ch)), origin
