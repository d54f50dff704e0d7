"""CasADi SX expressions as typst math.

``to_typst(expr, symbols)`` walks the SX graph (``op()``, ``dep(i)``, ``is_symbolic()``,
``is_constant()``) into a small tree, tidies it for reading — exactly, never approximately:
constants in front, ``a + (-b)`` as ``a - b``, ``x sq(x)`` as ``x^3``, ``c*pi`` as ``c pi`` — and
prints it with the fewest parentheses that keep the meaning: sums < unary minus < products <
fractions < powers < atoms. Matrices become ``mat(delim: "[", a, b; c, d)``.

``plant_symbols(plant)`` names the plant's symbols as the paper does: x[i] -> x_(i+1),
x_tau[i] -> x_(i+1)(t - tau), u[i] -> u_(i+1), t -> t, parameters by their names.
"""

from __future__ import annotations

import math
import re
from fractions import Fraction

import casadi as ca

from symilc.errors import SymilcValueError

# precedence: the tighter an operator binds, the higher
REL, SUM, NEG, PROD, FRAC, POW, ATOM = 0, 1, 2, 3, 4, 5, 6

GREEK = frozenset(
    "alpha beta gamma delta epsilon zeta eta theta iota kappa lambda mu nu xi omicron pi rho sigma tau upsilon "
    "phi chi psi omega".split())
GREEK = GREEK | {g.capitalize() for g in GREEK}

_FUNCTIONS = {
    ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_TAN: "tan", ca.OP_ASIN: "arcsin", ca.OP_ACOS: "arccos",
    ca.OP_ATAN: "arctan", ca.OP_SINH: "sinh", ca.OP_COSH: "cosh", ca.OP_TANH: "tanh", ca.OP_ASINH: "op(\"arsinh\")",
    ca.OP_ACOSH: "op(\"arcosh\")", ca.OP_ATANH: "op(\"artanh\")", ca.OP_EXP: "exp", ca.OP_LOG: "ln",
    ca.OP_SQRT: "sqrt", ca.OP_FABS: "abs", ca.OP_FLOOR: "floor", ca.OP_CEIL: "ceil", ca.OP_SIGN: "op(\"sign\")",
    ca.OP_ERF: "op(\"erf\")", ca.OP_ERFINV: "op(\"erf\")^(-1)",
}
_BINARY_FUNCTIONS = {
    ca.OP_FMIN: "min", ca.OP_FMAX: "max", ca.OP_ATAN2: "op(\"atan2\")", ca.OP_HYPOT: "op(\"hypot\")",
    ca.OP_COPYSIGN: "op(\"copysign\")", ca.OP_REMAINDER: "op(\"rem\")",
}
_RELATIONS = {ca.OP_LT: "<", ca.OP_LE: "<=", ca.OP_EQ: "=", ca.OP_NE: "!=", ca.OP_AND: "and", ca.OP_OR: "or"}
_POWER_PREFIX = ("sin", "cos", "tan", "sinh", "cosh", "tanh")   # sin(x)^2 is written sin^2(x)


# --- the tree ---------------------------------------------------------------------------------------
# ("num", value) ("sym", typst) ("add", a, b) ("sub", a, b) ("mul", a, b) ("div", a, b) ("neg", a)
# ("pow", a, b) ("fn", name, args...) ("rel", op, a, b) ("not", a) ("ifz", cond, a) ("mod", a, b)

def _num(value: float) -> tuple:
    return ("num", float(value) + 0.0)   # + 0.0 turns -0.0 into 0.0


def _is_num(node, value=None) -> bool:
    return node[0] == "num" and (value is None or node[1] == value)


def _is_int(node) -> bool:
    return node[0] == "num" and float(node[1]).is_integer()


def _neg(a: tuple) -> tuple:
    if a[0] == "num":
        return _num(-a[1])
    if a[0] == "neg":
        return a[1]
    return ("neg", a)


def _sum(op: str, a: tuple, b: tuple) -> tuple:
    """a + b (``op`` "add") or a - b ("sub") without zero terms, a + (-b) written a - b and a - (-b) a + b."""
    if _is_num(b, 0.0):
        return a
    if _is_num(a, 0.0):
        return b if op == "add" else _neg(b)
    if b[0] == "neg" or (b[0] == "num" and b[1] < 0):
        return ("sub" if op == "add" else "add", a, _neg(b))
    return (op, a, b)


def _signed(op, a: tuple, b: tuple) -> tuple | None:
    """op(a, b) with a minus sign of a or b (or of a negative constant a) pulled out in front; None if none."""
    if a[0] == "neg":
        return _neg(op(a[1], b))
    if b[0] == "neg":
        return _neg(op(a, b[1]))
    if a[0] == "num" and a[1] < 0:
        return _neg(op(_num(-a[1]), b))
    return None


def _base_exp(node: tuple) -> tuple[tuple, tuple]:
    return (node[1], node[2]) if node[0] == "pow" else (node, _num(1.0))


def _mul(a: tuple, b: tuple) -> tuple:
    if b[0] == "num" and a[0] != "num":
        a, b = b, a                       # constants in front
    if _is_num(a, 1.0):
        return b
    if _is_num(a, -1.0):
        return _neg(b)
    signed = _signed(_mul, a, b)
    if signed is not None:
        return signed
    (ba, ea), (bb, eb) = _base_exp(a), _base_exp(b)
    if ba == bb and ba[0] != "num" and _is_int(ea) and _is_int(eb):
        return _pow(ba, _num(ea[1] + eb[1]))     # x * x^2 = x^3 (CasADi writes x^3 as x*sq(x))
    if b[0] == "mul" and b[1][0] == "num" and a[0] != "num":
        return _mul(b[1], _mul(a, b[2]))         # x (2 y) = 2 x y
    return ("mul", a, b)


def _div(a: tuple, b: tuple) -> tuple:
    if _is_num(b, 1.0):
        return a
    signed = _signed(_div, a, b)
    return ("div", a, b) if signed is None else signed


def _pow(a: tuple, b: tuple) -> tuple:
    if _is_num(b, 1.0):
        return a
    if _is_num(b, 0.5):
        return ("fn", "sqrt", a)
    if a[0] == "pow" and _is_int(a[2]) and _is_int(b):
        return _pow(a[1], _num(a[2][1] * b[1]))    # sq(sq(x)) = x^4
    return ("pow", a, b)


# CasADi operations -> tree nodes, from the trees of their operands
_NODES = {
    ca.OP_ADD: lambda a, b: _sum("add", a, b), ca.OP_SUB: lambda a, b: _sum("sub", a, b), ca.OP_MUL: _mul,
    ca.OP_TWICE: lambda a: _mul(_num(2.0), a), ca.OP_DIV: _div, ca.OP_INV: lambda a: _div(_num(1.0), a),
    ca.OP_NEG: _neg, ca.OP_SQ: lambda a: _pow(a, _num(2.0)), ca.OP_POW: _pow, ca.OP_CONSTPOW: _pow,
    ca.OP_LOG1P: lambda a: ("fn", "ln", _sum("add", _num(1.0), a)),
    ca.OP_EXPM1: lambda a: _sum("sub", ("fn", "exp", a), _num(1.0)),
    ca.OP_NOT: lambda a: ("not", a), ca.OP_IF_ELSE_ZERO: lambda c, a: ("ifz", c, a), ca.OP_FMOD: lambda a, b: ("mod", a, b),
}


def _tree(e: ca.SX, symbols: dict[str, str]) -> tuple:
    if e.is_constant():
        return _num(float(e))
    if e.is_symbolic():
        name = e.name()
        return ("sym", symbols[name] if name in symbols else symbol_name(name))
    op = e.op()
    d = [_tree(e.dep(i), symbols) for i in range(e.n_dep())]
    if op in _NODES:
        return _NODES[op](*d)
    if op in _FUNCTIONS:
        return ("fn", _FUNCTIONS[op], d[0])
    if op in _BINARY_FUNCTIONS:
        return ("fn", _BINARY_FUNCTIONS[op], d[0], d[1])
    if op in _RELATIONS:
        return ("rel", _RELATIONS[op], d[0], d[1])
    raise SymilcValueError("expression", f"uses CasADi operation {op} ({e}), which has no typst form",
                           "write it with arithmetic, powers and the elementary functions")


# --- printing ---------------------------------------------------------------------------------------
def format_number(value: float, digits: int = 12) -> str:
    """A number as typst math: integers without ``.0``, ``digits`` significant digits at most, trailing
    zeros dropped (0.1 not 0.1000000001), large and small ones as ``m times 10^(e)``, a non-round
    ratio p/q of small integers (1/1.5 = 0.666...) as ``frac(p, q)``, and a non-round multiple c pi
    of pi (for instance 0.1*pi = 0.314159...) as ``c pi``."""
    if not math.isfinite(value):
        return "oo" if value > 0 else ("-oo" if value < 0 else "\"NaN\"")
    ratio = _fraction(value)
    if ratio is not None:
        p, q = ratio
        return f"{'-' if p < 0 else ''}frac({abs(p)}, {q})"
    if value != 0 and not _round(value, 6) and _round(value / math.pi, 4):
        coeff = _plain(value / math.pi, 4)
        return "pi" if coeff == "1" else ("-pi" if coeff == "-1" else f"{coeff} pi")
    return _plain(value, digits)


def _fraction(value: float, largest: int = 64) -> tuple[int, int] | None:
    """(p, q) with q <= ``largest`` when ``value`` is p/q to 1e-12 but has no short decimal form."""
    if value == 0 or _round(value, 6) or abs(value) > 1e6:
        return None
    ratio = Fraction(value).limit_denominator(largest)
    if ratio.denominator > 1 and math.isclose(ratio.numerator / ratio.denominator, value, rel_tol=1e-12):
        return ratio.numerator, ratio.denominator
    return None


def _round(value: float, digits: int) -> bool:
    """``value`` has at most ``digits`` significant digits (to 1e-12 relative)."""
    return math.isclose(float(f"{value:.{digits}g}"), value, rel_tol=1e-12, abs_tol=0.0)


def _plain(value: float, digits: int) -> str:
    text = f"{value:.{digits}g}"
    if "e" in text:
        mantissa, exponent = text.split("e")
        exponent = str(int(exponent))
        if float(mantissa) == 1.0 or float(mantissa) == -1.0:
            return f"{'-' if mantissa.startswith('-') else ''}10^({exponent})"
        return f"{mantissa} times 10^({exponent})"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _prec(node: tuple, digits: int) -> int:
    kind = node[0]
    if kind == "num":
        text = format_number(node[1], digits)
        return NEG if text.startswith("-") else (PROD if (" " in text or "^" in text) else ATOM)
    return {"sym": ATOM, "add": SUM, "sub": SUM, "neg": NEG, "mul": PROD, "div": FRAC, "pow": POW,
            "fn": ATOM, "rel": REL, "not": NEG, "ifz": ATOM, "mod": PROD}[kind]


def _wrap(node: tuple, level: int, digits: int, in_exp: bool) -> str:
    text = _print(node, digits, in_exp)
    return f"({text})" if _prec(node, digits) < level else text


# infix nodes: (operator, precedence the left and the right operand must have to go without parentheses)
_INFIX = {"add": ("+", SUM, SUM), "sub": ("-", SUM, NEG), "mod": ("mod", POW, POW)}


def _infix(a: tuple, op: str, b: tuple, left: int, right: int, digits: int, in_exp: bool) -> str:
    return f"{_wrap(a, left, digits, in_exp)} {op} {_wrap(b, right, digits, in_exp)}"


def _print(node: tuple, digits: int, in_exp: bool = False) -> str:
    kind = node[0]
    if kind == "num":
        text = format_number(node[1], digits)
        return re.sub(r"frac\((\d+), (\d+)\)", r"\1/\2", text) if in_exp else text
    if kind == "sym":
        return node[1]
    if kind in _INFIX:
        op, left, right = _INFIX[kind]
        return _infix(node[1], op, node[2], left, right, digits, in_exp)
    if kind == "rel":
        return _infix(node[2], node[1], node[3], SUM, SUM, digits, in_exp)
    if kind == "neg":
        return f"-{_wrap(node[1], PROD, digits, in_exp)}"
    if kind == "mul":
        left, right = _wrap(node[1], PROD, digits, in_exp), _wrap(node[2], PROD, digits, in_exp)
        mixed = left[-1:].isdigit() and right.startswith("frac(") and right[5:6].isdigit()   # 2 frac(1, x) reads 2 1/x
        joint = " dot " if right[:1].isdigit() or mixed else " "
        return left + joint + right
    if kind == "div":
        if in_exp:
            return f"{_wrap(node[1], POW, digits, in_exp)}/{_wrap(node[2], POW, digits, in_exp)}"
        return f"frac({_print(node[1], digits)}, {_print(node[2], digits)})"
    if kind == "pow":
        base, exponent = node[1], node[2]
        exp_text = _print(exponent, digits, True)
        exp_text = exp_text if re.fullmatch(r"[0-9]|[A-Za-z]", exp_text) else f"({exp_text})"
        if base[0] == "fn" and base[1] in _POWER_PREFIX and exponent[0] == "num" and exponent[1] > 0:
            return f"{base[1]}^{exp_text}({_print(base[2], digits, in_exp)})"
        return f"{_wrap(base, POW + 1 if base[0] != 'fn' else ATOM, digits, in_exp)}^{exp_text}"
    if kind == "fn":
        args = ", ".join(_print(a, digits, in_exp) for a in node[2:])
        return f"{node[1]}({args})"
    if kind == "not":
        return f"not {_wrap(node[1], ATOM, digits, in_exp)}"
    if kind == "ifz":
        return f"cases({_print(node[2], digits)} & \"if\" {_print(node[1], digits)}, 0 & \"otherwise\")"
    raise AssertionError(kind)


# --- public -----------------------------------------------------------------------------------------
def symbol_name(name: str) -> str:
    """A CasADi symbol name as typst math: ``a`` -> a, ``alpha`` -> alpha, ``k_1``/``k1`` -> k_1,
    ``k_gx`` -> k_"gx", ``gain`` -> "gain" (upright: typst reads bare multi-letter words as names)."""
    match = re.fullmatch(r"([A-Za-z]+?)_?([0-9]+)", name)
    if match:
        base, sub = match.groups()
    elif "_" in name.strip("_"):
        base, sub = name.strip("_").split("_", 1)
    else:
        base, sub = name, ""
    out = _word(base)
    if sub:
        sub_text = sub if sub.isdigit() else _word(sub)
        out += f"_{sub_text}" if len(sub_text) == 1 or sub_text in GREEK else f"_({sub_text})"
    return out


def _word(word: str) -> str:
    if (len(word) == 1 and word.isalpha()) or word in GREEK:
        return word
    return '"' + word.replace("\\", "\\\\").replace('"', '\\"') + '"'


def plant_symbols(plant) -> dict[str, str]:
    """Typst names of a plant's symbols, keyed by CasADi name (see the module docstring)."""
    def index(i: int, size: int) -> str:
        return "" if size == 1 else (f"_{i + 1}" if i < 9 else f"_({i + 1})")

    out = {plant.t.name(): "t"}
    for i in range(plant.n):
        out[plant.x[i].name()] = f"x{index(i, plant.n)}"
        out[plant.x_tau[i].name()] = f"x{index(i, plant.n)}(t - tau)"
    for i in range(plant.m):
        out[plant.u[i].name()] = f"u{index(i, plant.m)}"
    for q in plant.parameters:
        out[q.symbol.name()] = symbol_name(q.name)
    return out


def to_typst(expr, symbols: dict[str, str] | None = None, digits: int = 12) -> str:
    """``expr`` (SX, DM, number or array) as typst math (without the ``$``): a scalar as is, anything
    larger as ``mat(delim: "[", ...)`` with ``,`` between entries and ``;`` between rows."""
    sx = expr if isinstance(expr, ca.SX) else ca.SX(ca.DM(expr))
    sx = ca.densify(sx)
    symbols = symbols or {}
    cells = [[_print(_tree(sx[i, j], symbols), digits) for j in range(sx.shape[1])] for i in range(sx.shape[0])]
    if sx.shape == (1, 1):
        return cells[0][0]
    return 'mat(delim: "[", ' + "; ".join(", ".join(row) for row in cells) + ")"


# --- what the report's fonts can show --------------------------------------------------------------
_COVERED = ((0x20, 0x7E), (0xA0, 0x24F), (0x370, 0x3FF), (0x400, 0x4FF), (0x1E00, 0x1EFF), (0x2000, 0x206F),
            (0x20A0, 0x20BF), (0x2100, 0x214F), (0x2190, 0x22FF))


def unsupported_characters(text: str) -> list[str]:
    """The characters of ``text`` the report's embedded fonts (Libertinus Serif, New Computer Modern)
    have no glyph for (CJK, emoji, ...), each once, in order."""
    out = []
    for ch in str(text):
        if ch not in out and ch not in "\n\t" and not any(lo <= ord(ch) <= hi for lo, hi in _COVERED):
            out.append(ch)
    return out


# --- prose with ASCII formulas (the verdict's sentences) as typst markup -------------------------------
_NORM = re.compile(r"\|\|(.+?)\|\|(_(?:\d|inf|oo)\b)?")
_IDENT = r"[A-Za-z]+\d*(?:_(?:\([^()\s]*\)|\{[^{}\s]*\}|[A-Za-z0-9]+))?'?"
_FUNCTION_WORDS = {"sup", "inf", "max", "min", "sin", "cos", "tan", "exp", "ln", "log", "det", "norm"}
_MATH_WORD = re.compile(rf"""^(?:
    {_IDENT}_\S*                                  # x_d, g_x(x_d(0)), u_(k+1), sigma_min(B)
  | (?:tau|rho|sigma|omega|lambda|Delta)\d*(?:\(\S*\))?   # tau, tau1, rho(t)
  | Itilde\S*                                     # I tilde
  | [A-Za-z]\(\S*\)                               # r(w), L(0), B(t)
  | \S*\^\S+                                      # M^k, B^T, B)^{-1}
  | (?:sup)?\|\S+\|                                # sup|e|, |Q|
  | \d+(?:\.\d+)?e[-+]?\d+                          # 1e-3
  | \x00\d+\x00                                   # a protected norm
)$""", re.VERBOSE)
_OPERATOR = {"<", ">", "=", "<=", ">=", "+", "-", "!=", "in", "x"}
_NUMBER = re.compile(r"^[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?$")


def _math_of(text: str) -> str:
    """One ASCII formula (``||I - Itilde L(0) g_x||_2 < 1``) as typst math."""
    text = _NORM.sub(lambda m: f"norm({m.group(1)})" + (m.group(2) or "").replace("inf", "oo"), text)
    text = text.replace("{", "(").replace("}", ")").replace("<=", "≤").replace(">=", "≥").replace("!=", "≠")
    text = re.sub(r"([A-Za-z]+)_([A-Za-z0-9]+)'", r"\1'_\2", text)                  # x_d' -> x'_d
    text = re.sub(r"([A-Za-z]_(?:\([^()]*\)|[A-Za-z0-9]+))\(", r"\1 (", text)       # g_x(x) -> g_x (x)
    out, pos = [], 0
    for match in re.finditer(r"[A-Za-z]+\d*_[A-Za-z0-9]+|[A-Za-z]+\d*|\d+(?:\.\d+)?(?:e[-+]?\d+)?", text):
        out.append(text[pos:match.start()])
        word = match.group()
        pos = match.end()
        if "_" in word:                            # k_f1 -> k_"f1", x_d -> x_d, sigma_min -> sigma_"min"
            out.append(symbol_name(word))
        elif word[0].isdigit():
            out.append(format_number(float(word), 6) if "e" in word else word)
        elif word == "Itilde":
            out.append("tilde(I)")
        elif word in _FUNCTION_WORDS or (len(word) == 1 and word.isalpha()):
            out.append(word)
        elif re.fullmatch(r"(tau|rho|sigma|omega|lambda|Delta)\d*", word):
            base = word.rstrip("0123456789")
            out.append(base + (f"_{word[len(base):]}" if word != base else ""))
        elif re.fullmatch(r"[a-z]\d+", word):      # x0, tau2 -> x_0
            out.append(f"{word[0]}_{word[1:]}")
        else:
            out.append('"' + word + '"')
    out.append(text[pos:])
    return "".join(out)


_MARKUP_SPECIAL = re.compile(r"([\\*_#$`<>@\[\]~=/'\"+-])|(?<=\.)\.|\.(?=\.)")   # shown as the characters
_ENUMERATION = re.compile(r"^(\s*\d+)\.")
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")


def escape(text, start: bool = True) -> str:
    """Any text as typst markup that shows exactly these characters: the one escaping of text a user gave
    (names, paths, failure reasons, a gain's record) and of the words ``prose`` does not typeset.

    Every character typst markup gives a meaning to is escaped: emphasis, math, code, labels, references,
    links and comments, the list, enumeration and heading markers, smart quotes, dashes, "..." and the
    "1." of an enumeration at the start; line breaks become spaces and other control characters are
    dropped (a PDF line cannot show them). ``start`` False: the text goes after other text on its line
    (a "1." there is no enumeration).
    """
    text = _CONTROL.sub("", re.sub(r"\s*[\r\n]+\s*", " ", str(text)))
    text = _MARKUP_SPECIAL.sub(r"\\\g<0>", text)
    return _ENUMERATION.sub(r"\1\\.", text) if start else text


def _markup_text(text: str) -> str:
    return escape(text.replace("<=", "≤").replace(">=", "≥"), start=False)


def prose(text: str) -> str:
    """A sentence with ASCII formulas (``||M^k||_2 < 1 from k = 101``, ``x_d``, ``tau = 0.035``) as
    typst markup: the formulas become ``$...$`` math, everything else is escaped text."""
    text = str(text)
    norms: list[str] = []

    def protect(m):
        norms.append(m.group(0))
        return f"\x00{len(norms) - 1}\x00"

    tokens = re.split(r"(\s+)", _NORM.sub(protect, text))
    words = tokens[0::2]
    math_at = [False] * len(words)
    for i, word in enumerate(words):
        core = _core(word)
        math_at[i] = bool(core) and bool(_MATH_WORD.match(core))
    for i in range(len(words) - 1, 0, -1):   # sup, max before a formula belong to it
        if _core(words[i - 1]) in ("sup", "max", "min") and math_at[i]:
            math_at[i - 1] = True
    for i, word in enumerate(words):   # a capital letter beside a formula belongs to it: B (B^T B)^{-1}
        if re.fullmatch(r"\(?[A-Z]\)?", word) and ((i > 0 and math_at[i - 1]) or (i + 1 < len(words) and math_at[i + 1])):
            math_at[i] = True
    # a formula goes on over "op operand" pairs: ``rho(t) < 1``, ``tau = 0.035``, ``k = 101``
    for i in range(len(words) - 2):
        if words[i + 1] in _OPERATOR and (math_at[i] or re.fullmatch(r"[A-Za-z]", _core(words[i]))):
            nxt = _core(words[i + 2])
            if math_at[i + 2] or _NUMBER.match(nxt) or re.fullmatch(r"[A-Za-z]", nxt):
                math_at[i] = math_at[i + 1] = math_at[i + 2] = True
    out, i = [], 0
    while i < len(words):
        if not math_at[i]:
            out.append(_markup_text(_restore(words[i], norms)))
            if i < len(tokens) // 2:
                out.append(tokens[2 * i + 1])
            i += 1
            continue
        j = i
        while (j + 1 < len(words) and math_at[j + 1] and not words[j].endswith((";", ":", ".", ","))
               and not (_NUMBER.match(_core(words[j + 1])) and words[j] not in _OPERATOR)):
            j += 1
        span = "".join(w + (tokens[2 * k + 1] if k < j else "") for k, w in zip(range(i, j + 1), words[i:j + 1]))
        span = _restore(span, norms)
        core = _core(span)
        start = span.index(core)
        out.append(_markup_text(span[:start]) + f"${_math_of(core)}$" + _markup_text(span[start + len(core):]))
        if j < len(tokens) // 2:
            out.append(tokens[2 * j + 1])
        i = j + 1
    return "".join(out)


def _core(word: str) -> str:
    """``word`` without the punctuation around it and without unbalanced brackets at its ends."""
    core = word.rstrip(",;:.")
    while True:
        if core.endswith("]") and core.count("]") > core.count("["):
            core = core[:-1]
        elif core.startswith("[") and core.count("[") > core.count("]"):
            core = core[1:]
        elif core.startswith("(") and core.count("(") > core.count(")"):
            core = core[1:]
        elif core.endswith(")") and core.count(")") > core.count("("):
            core = core[:-1]
        else:
            return core.rstrip(",;:.")


def _restore(text: str, norms: list[str]) -> str:
    return re.sub("\x00(\\d+)\x00", lambda m: norms[int(m.group(1))], text)
