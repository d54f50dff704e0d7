"""The packed calls of the C build (symilc.packed_calls): the same bits as the calls one by one, fewer calls."""

from __future__ import annotations

import subprocess

import casadi as ca
import numpy as np
import pytest

import symilc
from symilc import packed_calls, simulation


def _function() -> ca.Function:
    """Calls that can share a vector (sin of four inputs, exp and log of sums), calls that cannot (a sin of a
    sin, a cos alone) and CasADi's reuse of its work variables across them."""
    x = ca.SX.sym("x", 6)
    inner = ca.sin(x[0]) + ca.sin(x[1]) * ca.sin(x[2]) - ca.sin(x[3] * x[4])
    chained = ca.sin(ca.sin(x[5]) + inner)
    growth = ca.exp(x[0] - x[1]) + ca.exp(-x[2] ** 2) + ca.log(1 + x[3] ** 2) * ca.log(2 + x[4] ** 2) + ca.cos(x[4])
    return ca.Function("packed_probe", [x], [ca.vertcat(inner, chained, growth, ca.tanh(x[5]) + ca.atan(x[0]))])


def _generated(function: ca.Function, tmp_path) -> str:
    generator = ca.CodeGenerator("probe.c")
    generator.add(function)
    generator.generate(str(tmp_path) + "/")
    return (tmp_path / "probe.c").read_text()


def _compiled(code: str, path, flags: tuple[str, ...]) -> ca.Function:
    compiler = simulation._compiler()
    source = path.with_suffix(".c")
    source.write_text(simulation._template("vector_math.h") + simulation._template("scalar_math.h") + code)
    libraries = ("-lmvec", "-lm") if "-DSYMILC_NO_MVEC" not in flags else ("-lm",)
    subprocess.run([compiler, *flags, "-fPIC", "-shared", "-ffp-contract=off", "-o", str(path), str(source), *libraries],
                   check=True, capture_output=True)
    return ca.external("packed_probe", str(path))


needs_mvec = pytest.mark.skipif(simulation._compiler() is None or not simulation._has_mvec(simulation._compiler()),
                                reason="needs a C compiler that links glibc's libmvec")


@needs_mvec
@pytest.mark.parametrize("flags", [("-O3", "-march=native"), ("-O2", "-mno-avx"), ("-O2", "-DSYMILC_NO_MVEC")],
                         ids=["native", "sse2", "no-libmvec"])
def test_packed_calls_give_the_bits_of_single_calls(tmp_path, flags):
    """Each lane of a packed call is what one call gives: on the machine's own vectors (4 wide), on SSE2's (2 wide,
    two calls per pack) and without libmvec (the C library lane by lane), the packed function's values equal the
    unpacked one's bit for bit, at arguments over many binades (libmvec's large-argument path among them)."""
    code = _generated(_function(), tmp_path)
    packed = packed_calls.packed(code)
    assert packed.count("symilc_pack_sin(") == 1 and packed.count("symilc_pack_exp(") == 1
    assert packed.count("symilc_pack_log(") == 1 and "symilc_pack_cos(" not in packed   # one cos: nothing to share
    log = packed.split("symilc_pack_log((symilc_pack){", 1)[1].split("}", 1)[0].split(", ")
    assert log[2:] == [packed_calls.PAD] * 2   # two logs: the other lanes on the fast path, no copy of an argument
    plain, packed = _compiled(code, tmp_path / "plain.so", flags), _compiled(packed, tmp_path / "packed.so", flags)
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1.0, 30.0, 1e7, 3e7):
        for _ in range(50):
            x = rng.normal(size=6) * scale
            a, b = np.array(plain(x)).ravel(), np.array(packed(x)).ravel()
            assert a.tobytes() == b.tobytes(), (x, a, b)


def test_a_function_with_other_statements_is_left_alone():
    """A body with a statement of a form CasADi's SX functions do not write (a loop, a work vector) is not
    rewritten, and the rest of the file is kept as it was."""
    code = ("static int casadi_f0(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) "
            "{\n  casadi_real a0, a1;\n  a0=arg[0]? arg[0][0] : 0;\n  a1=sin(a0);\n  for (i=0; i<2; ++i) w[i]=a1;\n"
            "  a0=sin(a1);\n  return 0;\n}\n")
    assert packed_calls.packed(code) == code


def test_the_trial_packs_its_delayed_functions_and_keeps_its_bits(tmp_path, monkeypatch):
    """The well-posed model's f has sin and cos of the delayed state only: an interval of 5 RK4 steps calls them
    26 times, packed into 7 calls and 2 single ones; the trial alone, packed, gives the bits of its SIMD lane,
    which is not packed."""
    problem = symilc.load_problem("wellposed_example")
    code = simulation._fixed_source(problem, simulation._fixed_parts(problem, 5, problem.delay))
    interval = packed_calls.packed(code).split("static int casadi_f0(", 1)[1].split("\n}\n", 1)[0]
    assert interval.count("symilc_pack_") == 7
    assert interval.count("=sin(") + interval.count("=cos(") == 2
    u = np.random.default_rng(3).normal(size=(4, problem.N + 1, 2)) * 0.3
    alone = symilc.simulate(problem, u[2], delay=problem.delay, build="fixed")
    lanes = symilc.simulate_batch(problem, u, delay=problem.delay)
    assert alone.x.tobytes() == lanes[2].x.tobytes()


def _shapes() -> ca.Function:
    """The statement shapes CasADi writes for an SX function, feeding packable calls and fed by them: if_else
    (``a1=(a2?a3:a4);``), comparisons, fmin/fmax, floor, casadi_sq, constants such as 1.e-3 and 1e30, more than ten
    work variables (a1 beside a10), calls of a call's result, and outputs stored between the calls."""
    x = ca.SX.sym("x", 6)
    c = [ca.if_else(x[0] > x[1], x[2], x[3]), x[4] <= 1e-3 * x[5], ca.fmin(x[0], x[5]), ca.fmax(x[1], -x[4]),
         ca.floor(x[2] * 0.5), x[3] ** 2, x[0] * 1e30, x[1] == x[2]]
    first = ca.vertcat(ca.sin(c[0]), ca.sin(c[1]), ca.cos(c[2]), ca.cos(c[3]), ca.exp(c[4] * 1e-3), ca.exp(-c[5]),
                       ca.log(1 + c[5]), ca.log(2 + ca.fabs(c[2])), ca.sin(c[6]), ca.cos(c[6] * 1e-30 + c[7]))
    second = ca.vertcat(ca.sin(first[0] + first[2]), ca.sin(first[1] - c[0]), ca.exp(ca.cos(first[4])),
                        ca.log(ca.exp(first[5]) + 1), ca.if_else(first[8] < 0, ca.sin(x[5]), ca.cos(x[5])))
    return ca.Function("packed_probe", [x], [first, ca.tanh(second) + ca.atan(x[0]), second[0] * x[1]])


SPECIAL = (0.0, -0.0, np.inf, -np.inf, np.nan, 2.0 ** 24, -2.0 ** 24, 2.0 ** 23 + 0.5, 1e22, -1e300, 5e-324, 709.8,
           -745.2, 1e-310)


@needs_mvec
@pytest.mark.parametrize("flags", [("-O3", "-march=native"), ("-O2", "-mno-avx"), ("-O2", "-DSYMILC_NO_MVEC")],
                         ids=["native", "sse2", "no-libmvec"])
def test_packed_calls_keep_the_bits_on_every_statement_shape_and_special_argument(tmp_path, flags):
    """Every shape of ``_shapes`` is parsed (each of the four functions is packed at least once) and the packed
    function's values equal the unpacked one's bit for bit, also at zeros of either sign, infinities, NaN (its sign
    and payload included), the 2^23 and 2^24 borders of libmvec's large-argument path, huge, subnormal and
    overflowing arguments: every lane of a pack meets the same vector function a single call meets."""
    code = _generated(_shapes(), tmp_path)
    assert all(name in code for name in ("?", "casadi_sq(", "fmin(", "floor(", "a10=", "1.0000000000000000e-03"))
    packed = packed_calls.packed(code)
    assert all(packed.count(f"symilc_pack_{f}(") >= 1 for f in packed_calls.FUNCTIONS), packed
    plain, packed = _compiled(code, tmp_path / "plain.so", flags), _compiled(packed, tmp_path / "packed.so", flags)
    rng = np.random.default_rng(1)
    for k in range(300):
        x = rng.normal(size=6) * 10.0 ** rng.integers(-3, 9)
        x[rng.integers(6, size=k % 4)] = rng.choice(SPECIAL, size=k % 4)
        for a, b in zip(plain(x), packed(x), strict=True):
            assert np.array(a).tobytes() == np.array(b).tobytes(), (x, a, b)


def test_the_derivative_builds_pack_and_keep_the_bits_of_their_lanes():
    """A plant with log and exp of the delayed state, if_else, fmin and floor, a state-dependent B, a parameter and a
    known input: its fixed trial alone (packed) gives the bits of its SIMD lane (not packed), and so do the
    tangent and adjoint products of the derivatives build (two directions run in C, packed; sixteen in lanes)."""
    from symilc import sensitivities

    plant = symilc.Plant(states=2, inputs=1, outputs=1, name="packed derivatives")
    x, xt, t = plant.x, plant.x_tau, plant.t
    a = plant.parameter("a", 0.5, (0.4, 0.6))
    d = plant.known_input("d")
    plant.set_dynamics(f=ca.vertcat(-x[0] + a * ca.log(1 + xt[0] ** 2) + 0.1 * ca.exp(-xt[1] ** 2) + 0.3 * d,
                                    -x[1] + ca.if_else(xt[0] > 0, ca.sin(xt[0]), ca.cos(xt[1]))
                                    + 0.1 * ca.fmin(xt[0], xt[1]) + 0.01 * ca.floor(xt[0])),
                       B=ca.vertcat(1 + 0.2 * ca.sin(x[0]), 0.5 + 0.1 * ca.cos(x[1])))
    plant.set_output(g=x[0] + 0.1 * ca.sin(x[1]) + 0.01 * ca.log(2 + x[0] ** 2))
    problem = symilc.Problem(plant, reference=0.5 * ca.sin(t), horizon=0.5, sample_time=0.02,
                             delay_bounds=(0.04, 0.08), delay=0.06, x0=[0.1, -0.2], gain=[[0.3], [0.0]],
                             known_inputs={"d": ca.sin(3 * t)})
    choice = simulation.step_choice(problem)
    parts = simulation._fixed_parts(problem, choice.substeps, problem.delay)
    source = packed_calls.packed(simulation._fixed_source(problem, parts, derivatives=True))
    assert all(source.count(f"symilc_pack_{f}(") >= 2 for f in packed_calls.FUNCTIONS)
    rng = np.random.default_rng(5)
    N, m, n = problem.N, plant.m, plant.n
    u = rng.normal(size=(4, N + 1, m)) * 0.3
    alone = symilc.simulate(problem, u[1], build="fixed")
    assert alone.success and alone.x.tobytes() == symilc.simulate_batch(problem, u, build="fixed")[1].x.tobytes()
    products = sensitivities.trial_derivatives(problem, problem.delay)
    assert products.compiled
    point = (u[1], np.asarray(problem.x0, float), np.asarray(plant.nominal_params, float), np.ones(1), np.zeros(1))
    du, dx0, dy = rng.normal(size=(16, N + 1, m)), rng.normal(size=(16, n)), rng.normal(size=(16, N + 1, plant.r))
    assert products.jvp(point, du[:2], dx0[:2]).tobytes() == products.jvp(point, du, dx0)[:2].tobytes()
    for few, many in zip(products.vjp(point, dy[:2]), products.vjp(point, dy), strict=True):
        assert few.tobytes() == many[:2].tobytes()
