"""A verdict does not depend on what ran before: ``verify`` on the same arguments gives the same JSON, byte for byte,
a second time in one process (the trials from memory), once more with an empty compile cache (every trial built and
compiled anew), and under a caller's BLAS limit of one or two threads (verify runs its numerics on one thread:
``lifted.one_blas_thread``). On the formed path and on the matrix-free path (the n > m plant, tests/nm_plant.py, at
N = 40; the matrix-free path forced through ``method``), and on a shipped model with a parameter box (linear_delay,
formed: the worst scenario is named among radii that agree to rounding, docs/guide/verdict.md)."""

import collections
import pathlib
import types

import nm_plant
import pytest
from threadpoolctl import threadpool_limits

import symilc
from symilc import simulation


def _nm(method: str) -> str:
    p = nm_plant.problem(40)   # a new object each time: nothing kept on a problem carries over
    return symilc.verify(p, law=nm_plant.law(p), delays=[p.delay], method=method, confirm=30, start=20,
                         progress=False).to_json()


def _shipped(method: str) -> str:
    p = symilc.load_problem("linear_delay")
    return symilc.verify(p, q_filter=20.0, delays=[0.02, 0.05], method=method, confirm=0, start=0,
                         progress=False).to_json()


@pytest.mark.parametrize(("verdict", "method"), [(_nm, "dense"), (_nm, "operator"), (_shipped, "dense")],
                         ids=["n > m formed", "n > m matrix-free", "linear_delay formed"])
def test_verify_gives_the_same_json_whatever_ran_before(verdict, method, tmp_path, monkeypatch):
    first = verdict(method)
    assert verdict(method) == first                      # warm: the compiled trials from memory
    monkeypatch.setenv("SYMILC_CACHE", str(tmp_path))   # an empty compile cache, and nothing in memory
    monkeypatch.setattr(simulation, "_TRIALS", collections.OrderedDict())
    assert verdict(method) == first
    assert any(tmp_path.glob("symilc_fixed_*.so"))       # the trials were built there, not found elsewhere
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            assert verdict(method) == first, f"{threads} BLAS thread(s)"


def test_a_library_other_code_wrote_is_never_loaded(tmp_path, monkeypatch):
    """A trial's cache key holds the digest of the text that writes its library (``simulation._GENERATOR_FILES``):
    a copy of those files gives this code's digest, and a copy with one changed template line (another release,
    or another checkout sharing the user cache folder) another digest, hence other keys, so its library is never
    the one loaded here, whatever ``_VERSION`` says."""
    package = pathlib.Path(simulation.__file__).parent

    def copy(change: bool) -> pathlib.Path:
        root = tmp_path / ("changed" if change else "same")
        for name in simulation._GENERATOR_FILES:
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            text = (package / name).read_text()
            if change and name == "templates/fixed_trial.c":
                text += "/* another generator */\n"
            (root / name).write_text(text)
        return root

    for change in (False, True):
        root = copy(change)
        monkeypatch.setattr(simulation, "resources", types.SimpleNamespace(files=lambda _package, root=root: root))
        assert (simulation._generator() == simulation._GENERATOR) is not change
    p = nm_plant.problem(40)
    key = simulation.trial_key(p, 6, 0.05, horizon=False)
    monkeypatch.setattr(simulation, "_GENERATOR", simulation._generator())   # the changed copy's digest
    assert simulation.trial_key(nm_plant.problem(40), 6, 0.05, horizon=False) != key


def test_the_bounds_of_assumption_2_draw_from_the_budgets_seed(monkeypatch):
    """The samples behind A2's bounds are seeded from ``Budget.seed`` like every other random start of verify (with
    its default 0 they are the samples ``plant_bounds``' own default draws)."""
    from symilc import verification

    seen = []
    real = verification.plant_bounds

    def recording(*args, **kwargs):
        seen.append(kwargs.get("seed"))
        return real(*args, **kwargs)

    monkeypatch.setattr(verification, "plant_bounds", recording)
    p = symilc.load_problem("wellposed_example")
    for seed in (0, 7):
        symilc.verify(p, delays=[p.delay], confirm=0, start=0, progress=False, budget=symilc.Budget(seed=seed))
    assert seen == [0, 7]


def test_a_sampled_map_has_the_same_digits_whatever_the_callers_blas_threads():
    """``sampled_map`` (which a study and a comparison call directly) runs on one BLAS thread too: its spectral radius
    and ||M||_2 are the same bits under a caller's limit of one or two threads."""
    from symilc.desired import desired_trajectory, resample
    from symilc.lifted import sampled_map

    p = nm_plant.problem(40)
    near = resample(p, desired_trajectory(p), p.timepts, p.delay)
    seen = set()
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            m = sampled_map(p, nm_plant.law(p), p.delay, near)
        seen.add((m.full.spectral_radius, m.full.norm, m.u_analysis.spectral_radius, m.rate))
    assert len(seen) == 1, seen
