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
