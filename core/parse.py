"""Event-based STL text -> typed AST (core/ast.py), with located, worded errors.

Why this shape: the grammar (core/grammar.lark) is LALR and runs with an inline transformer, so text
becomes frozen AST nodes in one pass without a parse tree. The grammar cannot tell an arithmetic "("
from a formula "(", so the transformer sorts every node into a layer (expression, state formula,
temporal spec) and refuses misplaced layers there. Name checks need the vocabulary and run after.
Every failure is a ``SpecError``; lark, recursion and numeric exceptions never escape.
"""

from __future__ import annotations

import difflib
import math
import re
import unicodedata
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

from lark import Lark, Token, Transformer
from lark.exceptions import LarkError, UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from core import ast as A
from core.errors import SpecError
from core.lalr import FastLALR
from core.printer import format_formula
from core.vocabulary import POINT_ROBOT, Vocabulary

__all__ = [
    "FUNCTIONS",
    "MAX_BYTES",
    "MAX_DEPTH",
    "SpecError",
    "parse",
    "parse_expr",
    "resolved_lets",
    "vocab_lets",
]

MAX_BYTES = 64 * 1024
MAX_DEPTH = 64
FUNCTIONS: dict[str, tuple[int, int | None]] = {
    "abs": (1, 1),
    "sqrt": (1, 1),
    "min": (2, None),
    "max": (2, None),
    "hypot": (2, 2),
    "atan2": (2, 2),
    "sin": (1, 1),
    "cos": (1, 1),
    "dist": (1, 2),
    "bearing": (1, 1),
}
"""Function name -> (min, max) argument count (max None: any number)."""
KEYWORDS = frozenset({"G", "F", "U", "let", "inf"})

_EXPR_T = (A.Num, A.Name, A.Attr, A.Neg, A.BinOp, A.Call)
_PRED = (A.Pred,)
_STATE_T = (A.Pred, A.Event, A.Not, A.And, A.Or)
_EXAMPLE = "e.g. G[0,10](x < 1) or G(alarm -> F[0,5](x > 2))"


class _Err(Exception):
    """A located error raised inside the transformer/validator; parse() adds text and source."""

    def __init__(self, message: str, pos: A.Pos | None, expected: str | None = None):
        super().__init__(message)
        self.message = message
        self.pos = pos
        self.expected = expected


def _tpos(tok: Token) -> A.Pos:
    return A.Pos(tok.line, tok.column)


def _snippet(node) -> str:
    try:
        s = format_formula(node)
    except Exception:  # the snippet is decoration only
        return ""
    return f" '{s}'" if len(s) <= 40 else ""


def _layer(node) -> str:
    if isinstance(node, A.TEMPORAL):
        return "temporal formula"
    if isinstance(node, A.Pred):
        return "comparison"
    if isinstance(node, _STATE_T):
        return "state formula"
    return "expression"


def _expr(node, where: str = "here"):
    if isinstance(node, _EXPR_T):
        return node
    raise _Err(f"a {_layer(node)}{_snippet(node)} cannot be used as a number {where}", node.pos)


def _state(node, where: str):
    """Coerce to a state formula: a bare name in a Boolean place is an event."""
    t = type(node)
    if t in _STATE_T:
        return node
    if t is A.Name:
        return A.Event(node.name, node.pos)
    if isinstance(node, A.TEMPORAL):
        raise _Err(
            f"{where} must be a state formula (comparisons joined by !, &, |), not a temporal formula",
            node.pos,
        )
    raise _Err(
        f"expected a comparison after the expression{_snippet(node)}",
        node.pos,
        expected="a comparison (<, <=, >, >=)",
    )


def _spec(node, where: str):
    if isinstance(node, A.TEMPORAL):
        return node
    if isinstance(node, _STATE_T) or type(node) is A.Name:
        raise _Err(
            f"{where} must be a temporal formula (F[a,b] ..., G[a,b] ..., ... U[a,b] ..., G(... -> ...)); "
            f"wrap the state formula{_snippet(node)} in F[a,b](...) or G[a,b](...)",
            node.pos,
        )
    raise _Err(f"{where} must be a temporal formula, {_EXAMPLE}", node.pos)


def _junction(ch: list, state_cls, spec_cls, op: str):
    temporal = [isinstance(c, A.TEMPORAL) for c in ch]
    if any(temporal):
        for c, t in zip(ch, temporal, strict=True):
            if not t:
                raise _Err(
                    f"'{op}' joins a temporal formula with a {_layer(c)}{_snippet(c)}; put state formulas "
                    "inside F[a,b](...), G[a,b](...) or U",
                    c.pos,
                )
        return spec_cls(tuple(ch), ch[0].pos)
    return state_cls(tuple(_state(c, f"an operand of '{op}'") for c in ch), ch[0].pos)


def _number(tok: Token) -> float:
    try:
        v = float(tok)
    except (ValueError, OverflowError):  # pragma: no cover - the lexer only passes numerals
        raise _Err(f"bad number '{tok}'", _tpos(tok), expected="a number") from None
    if not math.isfinite(v):
        raise _Err(f"number '{tok}' is too large (not finite)", _tpos(tok), expected="a finite number")
    return v


class _Build(Transformer):
    """Inline LALR callbacks: children in, frozen AST nodes out (vocabulary-independent checks only)."""

    def start(self, ch):
        return tuple(ch[:-1]), _spec(ch[-1], "a spec")

    def expr_start(self, ch):
        return _expr(ch[0], "")

    def let_def(self, ch):
        name = ch[0]
        return A.Let(str(name), _expr(ch[1], f"in 'let {name}'"), _tpos(name))

    def or_(self, ch):
        return _junction(ch, A.Or, A.SpecOr, "|")

    def and_(self, ch):
        return _junction(ch, A.And, A.SpecAnd, "&")

    def until(self, ch):
        left, bound, right = ch
        return A.Until(bound, _state(left, "the left side of U"), _state(right, "the right side of U"), left.pos)

    def always(self, ch):
        g, bound, body = ch
        return A.Always(bound, _state(body, "the body of G[a,b]"), _tpos(g))

    def eventually(self, ch):
        f, bound, body = ch
        return A.Eventually(bound, _state(body, "the body of F[a,b]"), _tpos(f))

    def trigger(self, ch):
        g, cond, body = ch
        return A.Trigger(_state(cond, "a trigger condition"), _spec(body, "the body of a trigger"), _tpos(g))

    def not_(self, ch):
        tok, arg = ch
        if isinstance(arg, A.TEMPORAL):
            raise _Err("'!' cannot negate a temporal formula, only a state formula", _tpos(tok))
        return A.Not(_state(arg, "the operand of '!'"), _tpos(tok))

    def pred(self, ch):
        left, op, right = ch
        return A.Pred(_expr(left, f"left of '{op}'"), str(op), _expr(right, f"right of '{op}'"), left.pos)

    def bound(self, ch):
        tok, (lo, lo_pos), (hi, hi_pos) = ch
        if lo > hi:
            raise _Err(
                f"bound [{_fmt(lo)}, {_fmt(hi)}]: the lower end exceeds the upper end",
                lo_pos,
                expected=f"a lower end <= {_fmt(hi)}",
            )
        return A.Bound(lo, hi, _tpos(tok))

    def bnum(self, ch):
        return _number(ch[0]), _tpos(ch[0])

    def bneg(self, ch):
        minus, tok = ch
        v = _number(tok)
        if v != 0.0:
            raise _Err(f"bound -{tok} is negative; time bounds are >= 0", _tpos(minus), "a number >= 0")
        return 0.0, _tpos(minus)

    def binf(self, ch):
        return math.inf, _tpos(ch[0])

    def binop(self, ch):
        left, op, right = ch
        return A.BinOp(str(op), _expr(left, f"left of '{op}'"), _expr(right, f"right of '{op}'"), left.pos)

    def neg(self, ch):
        tok, arg = ch
        arg = _expr(arg, "after '-'")
        if type(arg) is A.Num:  # canonical form: -3 is Num(-3.0), not Neg(Num(3.0))
            return A.Num(-arg.value, _tpos(tok))
        return A.Neg(arg, _tpos(tok))

    def num(self, ch):
        return A.Num(_number(ch[0]), _tpos(ch[0]))

    def name(self, ch):
        return A.Name(str(ch[0]), _tpos(ch[0]))

    def attr(self, ch):
        ent, att = ch
        return A.Attr(str(ent), str(att), _tpos(ent))

    def call(self, ch):
        func = str(ch[0])
        args = tuple(_expr(a, f"as an argument of {func}()") for a in ch[1:] if a is not None)
        lo, hi = FUNCTIONS[func]
        if len(args) < lo or (hi is not None and len(args) > hi):
            want = f"{lo}" if lo == hi else (f"{lo} or more" if hi is None else f"{lo} to {hi}")
            raise _Err(
                f"{func}() takes {want} argument{'s' if want != '1' else ''}, got {len(args)}",
                _tpos(ch[0]),
                expected=f"{want} argument{'s' if want != '1' else ''}",
            )
        return A.Call(func, args, _tpos(ch[0]))


def _fmt(v: float) -> str:
    if math.isinf(v):
        return "inf"
    return str(int(v)) if v.is_integer() and abs(v) < 1e16 else repr(v)


_GRAMMAR = (Path(__file__).with_name("grammar.lark")).read_text()
_BUILD = _Build()
_PARSER = Lark(
    _GRAMMAR,
    parser="lalr",
    start=["start", "expr_start"],
    transformer=_BUILD,
    maybe_placeholders=False,
    lexer="basic",  # keywords are reserved everywhere (as in the fast driver); builds in half the time
)
# The one LALR conflict is benign and resolved as shift (binary minus): after "let a = b", a "-" continues
# the expression; a spec that starts with "-" after a let needs "let a = b;" (tests/test_parse.py pins this).



try:
    _FAST: FastLALR | None = FastLALR(_PARSER, _BUILD)
except Exception:  # pragma: no cover - lark's internals moved (another version): use lark's own loop
    _FAST = None


# ---------------------------------------------------------------- syntax errors in words

_WORDS = {
    "NUMBER": "a number",
    "NAME": "a name",
    "FUNC": "a function call",
    "CMP": "a comparison (<, <=, >, >=)",
    "INF": "'inf'",
    "_LPAR": "'('",
    "_RPAR": "')'",
    "LSQB": "'['",
    "_RSQB": "']'",
    "_COMMA": "','",
    "_DOT": "'.'",
    "_EQ": "'='",
    "_SEMI": "';'",
    "_ARROW": "'->'",
    "_AND": "'&'",
    "_OR": "'|'",
    "NOT": "'!'",
    "G": "'G'",
    "F": "'F'",
    "_U": "'U'",
    "_LET": "'let'",
    "$END": "the end of the spec",
}
_OPERATORS = {"PLUS", "MINUS", "STAR", "SLASH", "POW"}
_OPERAND = {"NUMBER", "NAME", "FUNC", "_LPAR", "MINUS"}
_ORDER = ["_LET", "CMP", "_AND", "_OR", "_U", "_ARROW", "_COMMA", "_RPAR", "_RSQB", "_SEMI", "$END"]


def _join(words: list[str]) -> str:
    if len(words) <= 1:
        return "".join(words)
    return ", ".join(words[:-1]) + " or " + words[-1]


def expected_words(names: Iterable[str]) -> str:
    """Lark terminal names -> a short English list ("a number", "']'", "a comparison (<, <=, >, >=)")."""
    exp = set(names)
    words: list[str] = []
    if "NUMBER" in exp and "NAME" in exp:  # an operand is expected
        if "G" in exp or "F" in exp:
            words.append("a formula (G[a,b] ..., F[a,b] ..., G(... -> ...)) or a predicate such as x < 1")
        elif "NOT" in exp:
            words.append("a predicate such as x < 1, '!' or '('")
        else:
            words.append("an expression (a number, a name, a call or '(')")
        exp -= _OPERAND | {"G", "F", "NOT"}
    elif "NUMBER" in exp:  # inside a bound
        words.append("'inf' or a number" if "INF" in exp else "a number")
        exp -= {"NUMBER", "MINUS", "INF"}
    if exp & _OPERATORS and "PLUS" in exp:
        words.append("an arithmetic operator (+, -, *, /, ^)")
        exp -= _OPERATORS | {"_DOT"}
    for n in _ORDER:
        if n in exp:
            words.append(_WORDS[n])
            exp.discard(n)
    words.extend(_WORDS.get(n, n.lower()) for n in sorted(exp))
    return _join(words)


def _end_pos(text: str) -> A.Pos:
    """Just after the last character that is not blank or comment (where 'end of input' happens)."""
    lines = text.split("\n")
    for i in range(len(lines) - 1, -1, -1):
        s = lines[i].split("#", 1)[0].rstrip()
        if s:
            return A.Pos(i + 1, len(s) + 1)
    return A.Pos(1, 1)


_IDENT_BEFORE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)\s*$")


def _syntax_error(e: UnexpectedInput, text: str, source: str) -> SpecError:
    if isinstance(e, UnexpectedToken):
        tok = e.token
        exp = set(getattr(e, "accepts", None) or e.expected)
        if tok.type == "$END":
            pos = _end_pos(text)
            found = "end of the spec"
        else:
            pos = A.Pos(tok.line, tok.column)
            found = f"'{tok}'"
        msg = f"unexpected {found}"
        extra = None
        line = text.split("\n")[pos.line - 1] if pos.line >= 1 else ""
        before = line[: pos.column - 1]
        if str(tok) == "(" and tok.type == "_LPAR":
            m = _IDENT_BEFORE.search(before)
            if m and m.group(1) not in KEYWORDS:
                msg = f"unknown function '{m.group(1)}'{_did_you_mean(m.group(1), FUNCTIONS)}"
                pos = A.Pos(pos.line, m.start(1) + 1)
                exp = set()
                extra = "a function: " + ", ".join(FUNCTIONS)
        elif tok.type in ("G", "F") and re.search(r"!\s*$", before):
            msg = "'!' cannot negate a temporal formula, only a state formula"
            pos = A.Pos(pos.line, before.rindex("!") + 1)
        elif tok.type == "CMP":
            msg += "; comparisons cannot be chained (write a < b & b < c)"
        elif tok.type == "_ARROW":
            msg += "; '->' belongs in a trigger G(condition -> spec), which takes no bound"
        elif tok.type == "_EQ":
            msg += "; comparisons are <, <=, > and >= (there is no equality predicate)"
        elif "_ARROW" in exp and tok.type == "_RPAR":
            msg += "; G without a bound is a trigger G(condition -> spec); write G[a,b](...) for 'always'"
        elif tok.type == "INF":
            msg += "; 'inf' is only allowed as the upper end of a bound"
        return _located(msg, pos, text, source, extra or expected_words(exp) or None)
    if isinstance(e, UnexpectedCharacters):
        pos = A.Pos(e.line, e.column)
        ch = text[e.pos_in_stream] if 0 <= e.pos_in_stream < len(text) else "?"
        hint = _lookalike(ch)
        msg = f"unexpected character {ch!r}" + (f"; did you mean {hint!r}? (specs are plain ASCII)" if hint else "")
        return _located(msg, pos, text, source, None)
    pos = _end_pos(text)
    return _located("unexpected end of the spec", pos, text, source, None)


_CONFUSABLE = {
    "∧": "&", "∨": "|", "¬": "!", "→": "->", "⇒": "=>", "≤": "<=", "≥": ">=", "−": "-", "–": "-", "—": "-",
    "□": "G", "◇": "F", "а": "a", "е": "e", "о": "o", "р": "p", "с": "c", "х": "x", "у": "y", "і": "i",
    "А": "A", "В": "B", "Е": "E", "К": "K", "М": "M", "Н": "H", "О": "O", "Р": "P", "С": "C", "Т": "T",
    "Х": "X", "α": "a", "ο": "o", "ρ": "p", "Α": "A", "Β": "B", "Ε": "E", "Ο": "O", "Ρ": "P", "Τ": "T",
    "“": '"', "”": '"', "‘": "'", "’": "'",
}


def _lookalike(ch: str) -> str | None:
    """The ASCII an operator probably meant: the paper's symbols (∧ ∨ → ≤ □ ◇) pasted in, full-width or
    Cyrillic/Greek look-alike letters."""
    if ch in _CONFUSABLE:
        return _CONFUSABLE[ch]
    nf = unicodedata.normalize("NFKC", ch)
    return nf if nf != ch and nf.isascii() and nf.isprintable() else None


def _located(msg: str, pos: A.Pos | None, text: str, source: str, expected: str | None) -> SpecError:
    line = col = src = None
    if pos is not None:
        line, col = pos.line, pos.column
        lines = text.split("\n")
        if 1 <= line <= len(lines):
            src = lines[line - 1].rstrip("\r")
    return SpecError(msg, line=line, column=col, expected=expected, source_line=src, source=source)


def _did_you_mean(name: str, candidates: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return f"; did you mean '{close[0]}'?" if close else ""


# ---------------------------------------------------------------- pre-checks

_BLANK = re.compile(r"(?:\s|#[^\n]*)*")
_BRACKETS = re.compile(r"[()\[\]]|#[^\n]*")


def _precheck(text: str, source: str) -> None:
    if not isinstance(text, str):
        raise SpecError(f"spec text must be a str, not {type(text).__name__}", source=source)
    if len(text) > MAX_BYTES or len(text.encode("utf-8", "replace")) > MAX_BYTES:
        # located at the first character past the limit (no source line: that may be the whole megabyte)
        p = len(text.encode("utf-8", "replace")[:MAX_BYTES].decode("utf-8", "ignore"))
        ln, col = text.count("\n", 0, p) + 1, p - (text.rfind("\n", 0, p) + 1) + 1
        raise SpecError(f"spec text is over {MAX_BYTES // 1024} KiB", line=ln, column=col, source=source, kind="spec")
    if _BLANK.match(text).end() == len(text):  # (fullmatch backtracks through every comment before failing)
        raise _located("empty spec", A.Pos(1, 1), text, source, f"a temporal formula, {_EXAMPLE}")
    if text.count("(") + text.count("[") <= MAX_DEPTH:
        return  # cannot nest deeper than the limit
    depth = 0
    for m in _BRACKETS.finditer(text):
        c = m.group()
        if c == "(" or c == "[":
            depth += 1
            if depth > MAX_DEPTH:
                p = m.start()
                ln = text.count("\n", 0, p) + 1
                col = p - (text.rfind("\n", 0, p) + 1) + 1
                raise _located(f"brackets nested deeper than {MAX_DEPTH} levels", A.Pos(ln, col), text, source, None)
        elif c == ")" or c == "]":
            depth -= 1


def _check_depth(roots: Iterable) -> None:
    """Iterative, so a pathological chain (x+x+...+x, !!!...) is refused before anything recurses. The
    operands of a top-level ``&`` checked before (the same nodes: ``_run_split`` reuses them) are not
    walked again."""
    stack = []
    for r in roots:
        if type(r) is A.SpecAnd:
            stack.extend((a, 2) for a in r.args if _DEPTH_OK.get(id(a)) is not a)
        else:
            stack.append((r, 1))
    _walk_depth(stack)
    for r in roots:
        if type(r) is A.SpecAnd:
            if len(_DEPTH_OK) >= _CHUNKS_MAX:
                _DEPTH_OK.clear()
            _DEPTH_OK.update((id(a), a) for a in r.args)


_DEPTH_OK: dict[int, object] = {}


def _walk_depth(stack: list) -> None:
    while stack:
        n, d = stack.pop()
        if d > MAX_DEPTH:
            raise _Err(f"formula nested deeper than {MAX_DEPTH} levels", getattr(n, "pos", None))
        for c in A.children(n):
            stack.append((c, d + 1))


# ---------------------------------------------------------------- vocabulary-dependent checks


class _Names:
    """The names a spec may use, and the located checks that use them."""

    def __init__(self, vocab: Vocabulary, let_names: Iterable[str], events: Iterable[str] = ()):
        self.vocab = vocab
        self.state = frozenset(vocab.state)
        self.entities = {e: frozenset(a) for e, a in vocab.entities}
        self.lets = frozenset(let_names)
        self.declared = None if vocab.events is None else frozenset(vocab.events)
        self.events = frozenset(events) | (self.declared or frozenset())

    def known(self) -> list[str]:
        return sorted(self.state | self.lets)

    def expr(self, e) -> None:
        """Check every name, attribute and call of an expression (the first problem in source order).

        Why recursion over the types here, not ``A.value_nodes``: every parse checks every expression,
        and the generator doubled the time of these checks (16 -> 33 us for Psi_collect)."""
        t = type(e)
        if t is A.Num:
            return
        if t is A.Name:
            if e.name not in self.state and e.name not in self.lets:
                self._unknown_name(e)
        elif t is A.Attr:
            self._attr(e)
        elif t is A.Neg:
            self.expr(e.arg)
        elif t is A.BinOp:
            self.expr(e.left)
            self.expr(e.right)
        elif t is A.Call:
            self._call(e)
            if not A.is_entity_call(e):
                for a in e.args:
                    self.expr(a)

    def _unknown_name(self, e: A.Name) -> None:
        """Raise the error for a name that is neither a state variable nor a let."""
        n = e.name
        if n in self.events:
            raise _Err(
                f"event '{n}' cannot be used inside a predicate; events are true/false, "
                f"use them in a trigger G({n} -> ...)",
                e.pos,
            )
        if n in self.entities:
            raise _Err(f"'{n}' is an entity, not a number; use {n}.x, dist({n}) or bearing({n})", e.pos)
        if n.lower() in ("inf", "nan", "infinity"):
            raise _Err(f"non-finite number '{n}' is not allowed here", e.pos, "a finite number")
        known = self.known()
        hint = _did_you_mean(n, known)
        if not hint and len(known) <= 12:
            hint = f"; known names: {', '.join(known)}"
        raise _Err(f"unknown name '{n}'{hint}", e.pos, "a state variable or a let name")

    def _attr(self, e: A.Attr) -> None:
        attrs = self.entities.get(e.entity)
        if attrs is None:
            hint = _did_you_mean(e.entity, self.entities) or (
                f"; entities: {', '.join(self.entities)}" if self.entities else "; there are no entities"
            )
            raise _Err(f"unknown entity '{e.entity}'{hint}", e.pos, "an entity name")
        if e.attr not in attrs:
            raise _Err(
                f"entity '{e.entity}' has no attribute '{e.attr}' (it has {', '.join(sorted(attrs))})",
                e.pos,
                "an attribute name",
            )

    def _call(self, e: A.Call) -> None:
        """What a call needs of the vocabulary (its value arguments are checked by ``expr``)."""
        if e.func in A.ENTITY_FUNCTIONS:
            px, py = self.vocab.position
            if px not in self.state or py not in self.state:
                raise _Err(f"{e.func}() needs the robot position, which this vocabulary lacks", e.pos)
        if e.func == "bearing":
            h = self.vocab.heading
            if h is None or h not in self.state:
                raise _Err("bearing() needs a robot heading, which this vocabulary does not have", e.pos)
        if A.is_entity_call(e):
            a = e.args[0]
            if type(a) is not A.Name or a.name not in self.entities:
                ents = ", ".join(self.entities) or "none in this vocabulary"
                raise _Err(f"{e.func}(E) takes an entity name (entities: {ents})", a.pos, "an entity name")

    def event(self, ev: A.Event) -> None:
        n = ev.name
        if n in self.state:
            kind = "a state variable"
        elif n in self.lets:
            kind = "a let name"
        elif n in self.entities:
            kind = "an entity"
        elif self.declared is None or n in self.declared:
            return
        else:
            listed = f"; events: {', '.join(sorted(self.declared))}" if self.declared else "; none is declared"
            hint = _did_you_mean(n, self.declared) or listed
            raise _Err(f"unknown event '{n}'{hint}", ev.pos, "an event the scenario declares")
        raise _Err(
            f"'{n}' is {kind}, not an event; write a comparison such as {n} < 1",
            ev.pos,
            "a comparison (<, <=, >, >=)",
        )

    def state_formula(self, f, where: str | None) -> None:
        """Check a phi (where = operator name: events refused) or an alpha (where None)."""
        for n in A.walk(f, _PRED):
            t = type(n)
            if t is A.Pred:
                self.expr(n.left)
                self.expr(n.right)
            elif t is A.Event:
                self.event(n)
                if where is not None:
                    raise _Err(
                        f"event '{n.name}' cannot appear in {where}; events are uncontrolled and belong in "
                        f"a trigger condition, G({n.name} -> ...)",
                        n.pos,
                    )

    def spec(self, s) -> None:
        """Check a temporal formula; operands of a top-level ``&`` checked before against the same names (the
        same nodes: ``_run_split`` reuses them) are not checked again."""
        if type(s) is not A.SpecAnd:
            self._spec(s)
            return
        ctx = (self.vocab, self.lets, self.events)
        for a in s.args:
            key = (id(a), ctx)
            if _NAMES_OK.get(key) is not a:
                self._spec(a)
                if len(_NAMES_OK) >= _CHUNKS_MAX:
                    _NAMES_OK.clear()
                _NAMES_OK[key] = a

    def _spec(self, s) -> None:
        for n in A.skeleton(s):
            t = type(n)
            if t is A.Eventually:
                self.state_formula(n.body, "the body of F")
            elif t is A.Always:
                self.state_formula(n.body, "the body of G")
            elif t is A.Until:
                self.state_formula(n.left, "an operand of U")
                self.state_formula(n.right, "an operand of U")
            elif t is A.Trigger:
                self.state_formula(n.cond, None)


_NAMES_OK: dict[tuple, object] = {}
_EVENTS: dict[int, tuple[object, frozenset[str]]] = {}


def _trigger_events(f) -> frozenset[str]:
    """``A.trigger_events(f)``, remembered per top-level ``&`` operand (by identity, the node kept)."""
    if type(f) is not A.SpecAnd:
        return A.trigger_events(f)
    out: set[str] = set()
    for a in f.args:
        hit = _EVENTS.get(id(a))
        if hit is None or hit[0] is not a:
            if len(_EVENTS) >= _CHUNKS_MAX:
                _EVENTS.clear()
            hit = _EVENTS[id(a)] = (a, A.trigger_events(a))
        out |= hit[1]
    return frozenset(out)


def _let_deps(e, lets, state) -> list[A.Name]:
    """The let names ``e`` refers to, last first (the order the cycle search visits them)."""
    return [n for n in A.value_nodes(e) if type(n) is A.Name and n.name in lets and n.name not in state][::-1]


def _check_cycles(lets: dict[str, A.Let], state: frozenset[str]) -> None:
    """Refuse let definitions that refer to themselves, directly or through other lets (iterative DFS)."""
    done: set[str] = set()
    for root in lets:
        if root in done:
            continue
        path: list[str] = [root]
        stack = [iter(_let_deps(lets[root].expr, lets, state))]
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                stack.pop()
                done.add(path.pop())
                continue
            if nxt.name in path:
                cyc = path[path.index(nxt.name) :] + [nxt.name]
                raise _Err(f"let '{cyc[0]}' refers to itself ({' -> '.join(cyc)})", lets[cyc[0]].pos)
            if nxt.name not in done:
                path.append(nxt.name)
                stack.append(iter(_let_deps(lets[nxt.name].expr, lets, state)))


@lru_cache(maxsize=64)
def vocab_lets(vocab: Vocabulary) -> dict[str, A.Let]:
    """The vocabulary's default lets, parsed and checked once per vocabulary (do not mutate the result)."""
    out: dict[str, A.Let] = {}
    names = [n for n, _ in vocab.lets]
    checker = _Names(vocab, names)
    for name, text in vocab.lets:
        src = f"<vocabulary let {name}>"
        if name in checker.state or name in checker.entities or name in KEYWORDS or name in FUNCTIONS:
            msg = f"vocabulary let '{name}' clashes with a state, entity or reserved name"
            raise SpecError(msg, source=src)
        e = parse_expr(text, vocab, source=src, _check=False)
        try:
            checker.expr(e)
        except _Err as err:
            raise _located(err.message, err.pos, text, src, err.expected) from None
        out[name] = A.Let(name, e, None)
    try:
        _check_cycles(out, checker.state)
    except _Err as err:
        raise SpecError(err.message, source="<vocabulary lets>") from None
    return out


def resolved_lets(spec: A.Spec, vocab: Vocabulary) -> dict[str, A.Expr]:
    """All let definitions in force for ``spec``: the vocabulary's, overridden by the spec's own."""
    lets = dict(vocab_lets(vocab))
    if not spec.lets:  # checked once per vocabulary (vocab_lets)
        return {n: let.expr for n, let in lets.items()}
    for let in spec.lets:
        lets[let.name] = let
    try:
        _check_cycles(lets, frozenset(vocab.state))
    except _Err as err:
        text = spec.source or ""
        raise _located(err.message, err.pos, text, "<spec>", None) from None
    return {n: let.expr for n, let in lets.items()}


# ---------------------------------------------------------------- entry points


def _run(text: str, start: str, source: str):
    try:
        out = _FAST.parse(text, start) if _FAST is not None else None
        if out is not None:
            return out
        return _PARSER.parse(text, start=start)
    except _Err as e:
        raise _located(e.message, e.pos, text, source, e.expected) from None
    except UnexpectedInput as e:
        raise _syntax_error(e, text, source) from None
    except SpecError:
        raise
    except (LarkError, RecursionError, ValueError, OverflowError, TypeError, IndexError) as e:
        raise SpecError(f"cannot parse spec: {type(e).__name__}: {e}", source=source) from None


def parse(text: str, vocab: Vocabulary = POINT_ROBOT, *, source: str = "<spec>",
          lets: tuple[A.Let, ...] = ()) -> A.Spec:
    """Parse and validate a whole spec (``let`` lines then one temporal formula) against ``vocab``.

    ``Spec.lets`` holds the spec's own ``let`` lines; ``resolved_lets`` adds the vocabulary's defaults.
    ``lets``: definitions already parsed and checked (the running spec's, for an edit that adds to it),
    usable in ``text`` like the vocabulary's and overriding them, but not part of the result's own lets.
    Results are cached by (text, vocab, source, lets): specs are immutable, and modify/dry-run re-parse often.
    """
    if type(text) is str:
        try:
            return _parse_cached(text, vocab, source, lets)
        except TypeError:  # an unhashable vocabulary-like object: parse without the cache
            pass
    return _parse(text, vocab, source, lets)


@lru_cache(maxsize=64)
def _parse_cached(text: str, vocab: Vocabulary, source: str, lets: tuple[A.Let, ...]) -> A.Spec:
    return _parse(text, vocab, source, lets)


_COMMENT = re.compile(r"#[^\n]*")
_JOIN = re.compile(r"[&|]")
_SIGNS = re.compile(r"[()\[\]&|]")
_CHUNKS: dict[tuple[str, int, int], tuple] = {}
_CHUNKS_MAX = 512


def _top_operands(text: str) -> list[int] | None:
    """Offsets of the top-level ``&`` of ``text`` (outside brackets and comments); None if there is none or
    a top-level ``|`` (which binds looser, so the operands are not the formula's conjuncts)."""
    if "#" in text and _SIGNS.search("".join(_COMMENT.findall(text))):
        # comments with brackets or joins blanked (same offsets): they do not count
        text = _COMMENT.sub(lambda m: " " * len(m.group()), text)
    cuts: list[int] = []
    depth, prev = 0, 0
    for m in _JOIN.finditer(text):  # the depth at each & or |, counted by str.count between them
        i = m.start()
        depth += (text.count("(", prev, i) + text.count("[", prev, i) - text.count(")", prev, i)
                  - text.count("]", prev, i))
        prev = i
        if depth == 0:
            if text[i] == "|":
                return None
            cuts.append(i)
    return cuts or None


_LEAD = re.compile(r"(?:[ \t\f\r\n]+|#[^\n]*)*")
_WS = " \t\f\r\n"


def _trim(text: str, a: int, b: int) -> tuple[int, int]:
    """``text[a:b]`` without its leading and trailing whitespace and comments (which the lexer drops), so
    an edited comment does not make a statement new. ``#`` only ever starts a comment."""
    a = _LEAD.match(text, a, b).end()
    while b > a:
        while b > a and text[b - 1] in _WS:
            b -= 1
        h = text.find("#", max(a, text.rfind("\n", a, b) + 1), b)
        if h < 0:
            break
        b = h
    return a, b


def _run_chunk(text: str, start: int, end: int, line: int, col: int):
    """One top-level operand parsed alone, at its place (padding keeps every line and column that of
    ``text``); cached by (operand text, line, column): an unchanged statement of an edited spec is not
    parsed again. None if it does not parse alone (the whole text is then parsed, for the exact error)."""
    chunk = text[start:end]
    if not chunk:
        return None
    key = (chunk, line, col)
    hit = _CHUNKS.get(key)
    if hit is not None:
        return hit
    try:
        out = _FAST.parse("\n" * (line - 1) + " " * (col - 1) + chunk, "start")
    except (_Err, SpecError, LarkError, RecursionError, ValueError, OverflowError, TypeError, IndexError):
        return None
    if out is None:
        return None
    if len(_CHUNKS) >= _CHUNKS_MAX:
        _CHUNKS.clear()
    _CHUNKS[key] = out
    return out


def _run_split(text: str, source: str):
    """``_run(text, "start")``, reusing the parse of unchanged top-level ``&`` operands (an edit changes one
    or two statements of a spec; parsing the rest again was two thirds of a timing modification). The
    result is the whole parse's: the same lets, and the same ``SpecAnd`` of the same operands at the same
    positions. Any operand that fails alone sends the whole text to ``_run``, so errors stay exactly its."""
    cuts = _top_operands(text) if _FAST is not None else None
    if cuts is None:
        return _run(text, "start", source)
    lets: tuple = ()
    args = []
    bounds = [-1, *cuts, len(text)]
    for i in range(len(bounds) - 1):
        a, b = _trim(text, bounds[i] + 1, bounds[i + 1])
        line = text.count("\n", 0, a) + 1
        col = a - (text.rfind("\n", 0, a) + 1) + 1
        out = _run_chunk(text, a, b, line, col)
        if out is None or (i and out[0]):  # a let after an '&' is the whole parse's error to word
            return _run(text, "start", source)
        if not i:
            lets = out[0]
        args.append(out[1])
    return lets, A.SpecAnd(tuple(args), args[0].pos)


def _parse(text: str, vocab: Vocabulary, source: str, given: tuple[A.Let, ...] = ()) -> A.Spec:
    _precheck(text, source)
    lets, formula = _run_split(text, source)
    try:
        _check_depth((formula, *lets))
        own = [let.name for let in lets]
        seen: set[str] = set()
        state = frozenset(vocab.state)
        ents = set(vocab.entity_names)
        for let in lets:
            if let.name in seen:
                raise _Err(f"let '{let.name}' is defined twice", let.pos)
            seen.add(let.name)
            if let.name in state or let.name in ents or let.name in KEYWORDS:
                what = "a state variable" if let.name in state else "an entity or a reserved word"
                raise _Err(f"let '{let.name}' would shadow {what}", let.pos, "another name")
        base = vocab_lets(vocab)
        if given:
            base = {**base, **{let.name: let for let in given}}
        names = _Names(vocab, [*base, *own], _trigger_events(formula))
        for let in lets:
            names.expr(let.expr)
        if lets:  # the vocabulary's and the given lets were checked when they were parsed
            merged = dict(base)
            merged.update({let.name: let for let in lets})
            _check_cycles(merged, state)
        names.spec(formula)
    except _Err as e:
        raise _located(e.message, e.pos, text, source, e.expected) from None
    except SpecError:
        raise
    except (RecursionError, ValueError, OverflowError, TypeError, KeyError, IndexError, AttributeError) as e:
        # a safety net for the contract (only SpecError escapes); the fuzz tests never reach it
        raise SpecError(f"cannot check spec: {type(e).__name__}: {e}", source=source) from None
    return A.Spec(lets, formula, source=text)


def parse_expr(text: str, vocab: Vocabulary = POINT_ROBOT, *, source: str = "<expr>", _check: bool = True) -> A.Expr:
    """Parse one arithmetic expression (e.g. a vocabulary let's text), checking names against ``vocab``."""
    _precheck(text, source)
    e = _run(text, "expr_start", source)
    try:
        _check_depth((e,))
        if _check:
            _Names(vocab, vocab_lets(vocab)).expr(e)
    except _Err as err:
        raise _located(err.message, err.pos, text, source, err.expected) from None
    return e
