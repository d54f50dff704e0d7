"""CasADi -> typst math: exact strings for the shipped models, and random expression trees that must
typeset without warnings and whose tidied tree must equal the CasADi expression numerically."""

import math
import re

import casadi as ca
import numpy as np
import pytest
import typst
from hypothesis import given, settings
from hypothesis import strategies as st

import symilc
import symilc.shipped
from symilc.mathfmt import _tree, format_number, plant_symbols, symbol_name, to_typst


@pytest.fixture(scope="module")
def compiler():
    fonts = typst.Fonts(include_system_fonts=False, include_embedded_fonts=True)
    return typst.Compiler(font_paths=fonts, ignore_system_fonts=True)


def typeset(compiler, math_text: str) -> None:
    """Compile ``$ math_text $``; any warning fails."""
    source = f'#set page(width: auto, height: auto)\n$ {math_text} $\n'.encode()
    _, warnings = compiler.compile_with_warnings(source, format="pdf")
    assert not warnings, [w.message for w in warnings]


def shipped(name):
    problem = symilc.load_problem(name)
    return problem, plant_symbols(problem.plant)


def test_seed_example_exact():
    problem, s = shipped("seed_example")
    p = problem.plant
    assert to_typst(p.f, s) == 'mat(delim: "[", 2 x_1 + 3 sin(x_2(t - tau)); 5 x_2 + 2 cos(x_1(t - tau)))'
    assert to_typst(p.B, s) == 'mat(delim: "[", 2 t + 1, t^2; 1 - t, 1)'
    assert to_typst(p.w, s) == 'mat(delim: "[", 0.4 cos(0.1 pi t); 0.6 cos(0.1 pi t))'
    assert to_typst(p.g, s) == 'mat(delim: "[", 2 x_1 sin(x_2); x_2 cos(x_1))'
    assert to_typst(p.v, s) == 'mat(delim: "[", 0.1 sin(0.1 pi t); 0.2 sin(0.1 pi t))'
    assert to_typst(problem.reference, s) == 'mat(delim: "[", 2 t^2 - 3; 1 + t^3)'
    assert to_typst(problem.gain, s) == 'mat(delim: "[", 0.01 (2 t + 1), 0.01 t^2; 0.02 (1 - t), 0.02)'


def test_wellposed_example_exact():
    problem, s = shipped("wellposed_example")
    p = problem.plant
    assert to_typst(p.f, s) == 'mat(delim: "[", -2 x_1 + 3 sin(x_2(t - tau)); -5 x_2 + 2 cos(x_1(t - tau)))'
    assert to_typst(p.B, s) == 'mat(delim: "[", 2 + sin(0.5 t), 1; -0.5, 1 + 0.5 cos(0.3 t))'
    assert to_typst(p.w, s) == 'mat(delim: "[", 0.4 cos(0.1 pi t); 0.6 cos(0.1 pi t))'
    assert to_typst(p.g, s) == 'mat(delim: "[", 2 x_1 + sin(x_2); x_2 + 0.5 cos(x_1))'
    assert to_typst(p.v, s) == 'mat(delim: "[", 0.1 sin(0.1 pi t); 0.2 sin(0.1 pi t))'
    assert to_typst(problem.reference, s) == (
        'mat(delim: "[", 2 (0.5 + 0.3 sin(0.5 t)) + sin(1 + 0.5 cos(0.3 t)); '
        '1 + 0.5 cos(0.3 t) + 0.5 cos(0.5 + 0.3 sin(0.5 t)))')
    assert to_typst(problem.desired_state, s) == 'mat(delim: "[", 0.5 + 0.3 sin(0.5 t); 1 + 0.5 cos(0.3 t))'


def test_stable_variant_exact():
    problem, s = shipped("stable_variant")
    assert to_typst(problem.plant.f, s) == (
        'mat(delim: "[", -2 x_1 + 3 sin(x_2(t - tau)); -5 x_2 + 2 cos(x_1(t - tau)))')
    assert to_typst(problem.reference, s) == (
        'mat(delim: "[", 2 (0.5 + 0.3 sin(0.5 t)) sin(1 + 0.5 cos(0.3 t)); '
        '(1 + 0.5 cos(0.3 t)) cos(0.5 + 0.3 sin(0.5 t)))')


def test_linear_delay_exact():
    problem, s = shipped("linear_delay")
    p = problem.plant
    assert to_typst(p.f, s) == (
        'mat(delim: "[", 0.5 x_2 - x_1 + 0.2 a x_1(t - tau); -2 x_2 + a (0.3 x_1(t - tau) - 0.1 x_2(t - tau)))')
    assert to_typst(p.B, s) == 'mat(delim: "[", 1, 0; 0.5, 1)'
    assert to_typst(p.w, s) == 'mat(delim: "[", 0; 0)'
    assert to_typst(p.g, s) == 'mat(delim: "[", x_1; x_2)'
    assert to_typst(problem.reference, s) == 'mat(delim: "[", sin(t); 1 - cos(2 t))'
    assert to_typst(problem.gain, s) == 'mat(delim: "[", 0.5, 0; 0, 0.5)'


def test_shipped_models_typeset(compiler):
    assert {"linear_delay", "seed_example", "stable_variant", "wellposed_example"} <= set(symilc.shipped.names())
    for name in symilc.shipped.names():
        problem = symilc.load_problem(name)
        s = plant_symbols(problem.plant)
        for expr in (problem.plant.f, problem.plant.B, problem.plant.w, problem.plant.g, problem.plant.v,
                     problem.reference):
            typeset(compiler, to_typst(expr, s))


@pytest.mark.parametrize("value, text", [
    (2.0, "2"), (-3.0, "-3"), (0.1, "0.1"), (0.1 + 0.2, "0.3"), (0.1000000000001, "0.1"), (1e-5, "10^(-5)"),
    (1.5e-7, "1.5 times 10^(-7)"), (2.5e20, "2.5 times 10^(20)"), (math.pi, "pi"), (-math.pi, "-pi"),
    (0.1 * math.pi, "0.1 pi"), (2 * math.pi, "2 pi"), (3.14, "3.14"), (0.0, "0"), (-0.0, "0"), (123456.0, "123456"),
])
def test_numbers(value, text):
    assert format_number(value) == text


def test_numbers_digits():
    assert format_number(0.123456789, 4) == "0.1235"
    assert format_number(2 / 3) == "frac(2, 3)"      # not 0.666666666667 (issue 14)


@pytest.mark.parametrize("name, text", [
    ("a", "a"), ("alpha", "alpha"), ("k_1", "k_1"), ("k1", "k_1"), ("k12", "k_(12)"), ("gain", '"gain"'),
    ("k_gx", 'k_("gx")'), ("theta_a", "theta_a"), ("Omega", "Omega"),
])
def test_symbol_names(name, text):
    assert symbol_name(name) == text


def test_operators_and_parentheses():
    x, y, z = (ca.SX.sym(n) for n in "xyz")
    cases = [
        (x - (y - z), "x - (y - z)"), ((x - y) - z, "x - y - z"), (x + (y + z), "x + y + z"),
        (x - (-y), "x + y"), (x + (-y), "x - y"), (x * (-y), "-x y"), (-(x + y), "-(x + y)"),
        ((x + y) * z, "(x + y) z"), (x * (y + z), "x (y + z)"), (-x * y, "-x y"), (x**2, "x^2"),
        (x**3, "x^3"), (x**4, "x^4"), ((x + 1)**2, "(x + 1)^2"), (ca.power(x, 1.5), "x^(1.5)"),
        (ca.power(x, -2), "frac(1, x^2)"), (ca.power(x, y / 2), "x^(y/2)"), (ca.power(x, 1 / (y + 1)), "x^(1/(y + 1))"),
        (ca.sqrt(x), "sqrt(x)"), (x**0.5, "sqrt(x)"), (x / y, "frac(x, y)"), (1 / x, "frac(1, x)"),
        (-x / y, "-frac(x, y)"), ((x / y)**2, "(frac(x, y))^2"), (ca.sin(x)**2, "sin^2(x)"),
        (ca.exp(x)**2, "exp(x)^2"), (ca.exp(-x), "exp(-x)"), (ca.log(x), "ln(x)"), (ca.fabs(x - y), "abs(x - y)"),
        (ca.tanh(x), "tanh(x)"), (ca.atan2(y, x), 'op("atan2")(y, x)'), (ca.fmin(x, y), "min(x, y)"),
        (2 * (x * 3), "6 x"), (x * 2, "2 x"), (2 * ca.sin(x), "2 sin(x)"),
        (2 * (3 / (x + y)), "2 dot frac(3, x + y)"), (y * (2 / x), "y frac(2, x)"),
        (-(x**2), "-x^2"),
        (ca.power(1 - x, 3), "(1 - x)^3"), (3 * ca.pi * x, "3 pi x"), (x - 2 * y, "x - 2 y"), (x + (-2) * y, "x - 2 y"),
        (x - y * z, "x - y z"), (x - (-2), "x + 2"), (ca.pi * x, "pi x"), (x * ca.sin(y) * 2, "2 x sin(y)"),
        (ca.fmod(x, y), "x mod y"), (x <= y, "x <= y"), (ca.SX(0), "0"),
    ]
    wrong = [(str(expr), to_typst(expr), text) for expr, text in cases if to_typst(expr) != text]
    assert not wrong


def test_unknown_operation():
    x = ca.SX.sym("x")
    with pytest.raises(symilc.SymilcValueError, match="^expression: "):
        to_typst(x.printme(1))


def test_matrix_layout(compiler):
    x = ca.SX.sym("x", 3)
    m = ca.blockcat([[x[0], 0, x[1] / 2], [1, -x[2], ca.sin(x[0])**2]])
    text = to_typst(m)
    assert text == 'mat(delim: "[", x_0, 0, frac(x_1, 2); 1, -x_2, sin^2(x_0))'
    typeset(compiler, text)


# --- property: random trees ---------------------------------------------------------------------
SYMBOLS = [ca.SX.sym(n) for n in ("x", "y", "t", "alpha", "k_1")]
UNARY = [ca.sin, ca.cos, ca.exp, ca.tanh, ca.sqrt, ca.fabs, ca.log, ca.atan, lambda a: -a, lambda a: a**2,
         lambda a: a**3, ca.sinh]
BINARY = [lambda a, b: a + b, lambda a, b: a - b, lambda a, b: a * b, lambda a, b: a / b,
          lambda a, b: ca.power(a, b), ca.fmax, ca.atan2, ca.hypot]
leaves = st.one_of(
    st.sampled_from(SYMBOLS),
    st.sampled_from([0.0, 1.0, -1.0, 2.0, 0.5, -3.0, 0.1, math.pi, 0.1 * math.pi, 1e-6, 2.5e7]).map(ca.SX))
trees = st.recursive(
    leaves,
    lambda children: st.one_of(
        st.tuples(st.sampled_from(UNARY), children).map(lambda p: p[0](p[1])),
        st.tuples(st.sampled_from(BINARY), children, children).map(lambda p: p[0](p[1], p[2]))),
    max_leaves=12)


def evaluate(node, env):
    """Numeric value of a tidied tree, for checking that tidying changed nothing."""
    kind = node[0]
    if kind == "num":
        return np.float64(node[1])
    if kind == "sym":
        return np.float64(env[node[1]])
    args = [evaluate(a, env) for a in node[2:]] if kind == "fn" else [evaluate(a, env) for a in node[1:]]
    ops = {"add": lambda a, b: a + b, "sub": lambda a, b: a - b, "mul": lambda a, b: a * b,
           "div": lambda a, b: a / b, "neg": lambda a: -a, "pow": lambda a, b: a**b}
    if kind in ops:
        return ops[kind](*args)
    fns = {"sin": np.sin, "cos": np.cos, "exp": np.exp, "tanh": np.tanh, "sqrt": np.sqrt, "abs": np.abs,
           "ln": np.log, "arctan": np.arctan, "sinh": np.sinh, "max": np.fmax, 'op("atan2")': np.arctan2,
           'op("hypot")': np.hypot}
    return fns[node[1]](*args)


@settings(max_examples=150, deadline=None)
@given(trees)
def test_random_trees(compiler, expr):
    text = to_typst(expr)
    typeset(compiler, text)
    env_values = {"x": 0.7, "y": 1.3, "t": 0.4, "alpha": 2.1, "k_1": 0.9}
    names = {"x": "x", "y": "y", "t": "t", "alpha": "alpha", "k_1": "k_1"}
    fn = ca.Function("e", SYMBOLS, [expr])
    expected = float(fn(*env_values.values()))
    with np.errstate(all="ignore"):
        got = float(evaluate(_tree(expr, {}), {names[k]: v for k, v in env_values.items()}))
    if np.isfinite(expected) and abs(expected) < 1e12:
        assert got == pytest.approx(expected, rel=1e-9, abs=1e-12)


# --- property: the printed string means the expression -------------------------------------------------
class Reader:
    """A reader for to_typst's output grammar (sums, unary minus, juxtaposition/dot/times, frac, powers,
    functions, sin^2(x)), evaluating as it parses: parentheses the printer dropped would change the value."""

    TOKEN = re.compile(r'\s*("NaN"|op\("[a-z0-9]+"\)|[A-Za-z]+(?:_[0-9]+)?|[0-9]+(?:\.[0-9]+)?|[-+^(),/])')
    FUNCTIONS = {"sin": np.sin, "cos": np.cos, "exp": np.exp, "tanh": np.tanh, "sqrt": np.sqrt, "abs": np.abs,
                 "ln": np.log, "arctan": np.arctan, "sinh": np.sinh, "max": np.fmax, 'op("atan2")': np.arctan2,
                 'op("hypot")': np.hypot, "frac": np.divide}

    def __init__(self, text: str, env: dict):
        self.tokens, pos = [], 0
        text = text.rstrip()
        while pos < len(text):
            match = self.TOKEN.match(text, pos)
            assert match, text[pos:]
            self.tokens.append(match.group(1))
            pos = match.end()
        self.env, self.i = env, 0

    def peek(self):
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def take(self, expected=None):
        token = self.peek()
        assert expected is None or token == expected, (token, expected, self.tokens)
        self.i += 1
        return token

    def value(self):
        out = self.sum()
        assert self.peek() is None, self.tokens[self.i:]
        return out

    def sum(self):
        out = self.term()
        while self.peek() in ("+", "-"):
            out = out + self.term() if self.take() == "+" else out - self.term()
        return out

    def term(self):
        if self.peek() == "-":
            self.take()
            return -self.term()
        return self.product()

    def starts_operand(self, token):
        return token is not None and token not in ("+", "-", ")", ",", "^", "/", "dot", "times")

    def product(self):
        out = self.quotient()
        while self.peek() in ("dot", "times") or self.starts_operand(self.peek()):
            if self.peek() in ("dot", "times"):
                self.take()
            out = out * self.quotient()
        return out

    def quotient(self):
        out = self.power()
        while self.peek() == "/":
            self.take()
            out = out / self.power()
        return out

    def exponent(self):
        token = self.take()
        if token == "(":
            out = self.sum()
            self.take(")")
            return out
        return self.atom_of(token)

    def power(self):
        token = self.take()
        if token in self.FUNCTIONS:
            exponent = 1.0
            if self.peek() == "^":
                self.take()
                exponent = self.exponent()
            self.take("(")
            args = [self.sum()]
            while self.peek() == ",":
                self.take()
                args.append(self.sum())
            self.take(")")
            base = self.FUNCTIONS[token](*args)
            base = base**exponent
        elif token == "(":
            base = self.sum()
            self.take(")")
        else:
            base = self.atom_of(token)
        if self.peek() == "^":
            self.take()
            base = base ** self.exponent()
        return base

    def atom_of(self, token):
        if token[0].isdigit():
            return np.float64(token)
        if token == "pi":
            return np.float64(math.pi)
        if token in ("oo", '"NaN"'):
            return np.float64(math.inf if token == "oo" else math.nan)
        return np.float64(self.env[token])


@settings(max_examples=300, deadline=None)
@given(trees)
def test_printed_string_means_the_expression(expr):
    env = {"x": 0.7, "y": 1.3, "t": 0.4, "alpha": 2.1, "k_1": 0.9}
    expected = float(ca.Function("e", SYMBOLS, [expr])(*env.values()))
    text = to_typst(expr)
    with np.errstate(all="ignore"):
        got = float(Reader(text, env).value())
    if np.isfinite(expected) and abs(expected) < 1e12:
        assert got == pytest.approx(expected, rel=1e-6, abs=1e-9), text


def test_plant_symbols_scalar_and_many_states(compiler):
    p = symilc.Plant(states=1, inputs=1, outputs=1, name="scalar")
    k = p.parameter("k_1", nominal=2.0, bounds=(1.0, 3.0))
    alpha = p.parameter("alpha", nominal=0.5)
    p.set_dynamics(f=-k * p.x + alpha * p.x_tau, B=1 + 0 * p.t)
    p.set_output(g=p.x)
    s = plant_symbols(p)
    assert to_typst(p.f, s) == "alpha x(t - tau) - k_1 x"   # CasADi itself reorders -a + b as b - a
    typeset(compiler, to_typst(p.f, s))
    big = symilc.Plant(states=10, inputs=1, outputs=1)
    s = plant_symbols(big)
    assert to_typst(big.x[9] + big.x_tau[8] * big.u[0], s) == "x_(10) + x_9(t - tau) u"


def test_ratios_of_small_integers_print_as_fractions():
    x = ca.SX.sym("x")
    assert format_number(1 / 1.5) == "frac(2, 3)" and format_number(-1 / 3) == "-frac(1, 3)"
    assert format_number(0.035) == "0.035" and format_number(0.1234567) == "0.1234567"
    assert to_typst(x ** (1 / 3)) == "x^(1/3)"


PROSE = [
    ("||I - Itilde L(0) g_x(x_d(0), 0)|| < 1", "$norm(I - tilde(I) L(0) g_x (x_d (0), 0)) < 1$"),
    ("certified by ||M^k||_2 < 1 from k = 101;", "certified by $norm(M^k)_2 < 1$ from $k = 101$;"),
    ("linearized along x_d, u_d", "linearized along $x_d$, $u_d$"),
    ("Itilde(t) = B (B^T B)^{-1} B^T, the range", "$tilde(I)(t) = B (B^T B)^(-1) B^T$, the range"),
    ("||(I - Itilde)(x_d' - f)|| = 0", "$norm((I - tilde(I))(x'_d - f)) = 0$"),
    ("(7) holds (sup rho = 0.794)", "(7) holds $(sup rho = 0.794)$"),
    ("x_d on [0, T + tau2] with (2)", "$x_d$ on \\[0, $T + tau_2$\\] with (2)"),
    ("spectral radius <= 0.788", "spectral radius ≤ 0.788"),
]


@pytest.mark.parametrize("text, markup", PROSE)
def test_prose_typesets_the_ascii_formulas(text, markup):
    from symilc.mathfmt import prose

    assert prose(text) == markup


def test_prose_compiles_without_warnings(compiler):
    from symilc.mathfmt import prose

    source = "#set page(width: 12cm, height: auto)\n" + "\n\n".join(prose(t) for t, _ in PROSE)
    _, warnings = compiler.compile_with_warnings(source.encode(), format="pdf")
    assert not warnings


def test_characters_the_report_fonts_lack():
    from symilc.mathfmt import unsupported_characters

    assert unsupported_characters("two tanks, Kessel Ä, τ-Regler, Ёмкость") == []
    assert unsupported_characters("水箱 two 水") == ["水", "箱"]
    assert unsupported_characters("plant 🚀") == ["🚀"]
