"""Monte Carlo studies: same table serially, on a 2-worker LocalCluster, after a lost worker and after a resume;
the convergence probability against a dense grid; bad input rejected before any work."""

import json
import os
import signal

import distributed  # the test extra installs dask and pyarrow; the fallback without Dask is tested below
import numpy as np
import pytest

import symilc
from symilc import studies
from symilc.cli import main
from symilc.desired import desired_trajectory, resample
from symilc.errors import SymilcError, SymilcTypeError, SymilcValueError
from symilc.lifted import Budget, sampled_map
from symilc.studies import parse_distribution

MODEL = "uncertain_gain"
SETTINGS = {"samples": 24, "chunk_size": 4, "seed": 7, "q_filter": 20.0}


@pytest.fixture(scope="module")
def problem():
    return symilc.load_problem(MODEL)


@pytest.fixture(scope="module")
def serial(problem):
    """The reference table: every chunk computed in this process, in order."""
    return symilc.study(problem, scheduler="serial", **SETTINGS)


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=40)
    with distributed.Client(cluster) as client:
        yield client
    cluster.close()


def same_table(a, b) -> None:
    assert list(a.columns) == list(b.columns)
    for name in a.columns:
        if name == "message":
            assert list(a.columns[name]) == list(b.columns[name])
        else:   # bit for bit, NaN where NaN
            x, y = np.asarray(a.columns[name]), np.asarray(b.columns[name])
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name


def test_table_is_tidy_and_seeded_per_sample(problem, serial):
    assert len(serial) == 24 and list(serial.columns["sample"]) == list(range(24))
    assert set(serial.columns) == {"sample", "b", "delay", "radius", "map_converged", "converged", "iterations_to_tol",
                                   "first_error", "final_error", "message"}
    lo, hi = problem.delay_bounds
    assert np.all((serial.columns["b"] >= 0.5) & (serial.columns["b"] <= 2.5))
    assert np.all((serial.columns["delay"] >= lo) & (serial.columns["delay"] <= hi))
    # sample i's values depend on (seed, i) only: a study of other size and chunking draws the same first plants
    other = symilc.study(problem, samples=5, chunk_size=2, seed=7, q_filter=20.0, scheduler="serial")
    for name in ("b", "delay", "radius"):
        assert other.columns[name].tobytes() == serial.columns[name][:5].tobytes()
    # the radius is the sampled map of that plant, linearized along its own u_d (computed here directly)
    law = symilc.make_law("paper", problem, q_filter=20.0)
    base = desired_trajectory(problem)
    b, tau = float(serial.columns["b"][3]), float(serial.columns["delay"][3])
    direct = sampled_map(problem, law, tau, resample(problem, base, problem.timepts, tau, params=[b]), params=[b],
                         build="sweep")   # the study's build for delays drawn uniformly
    assert serial.columns["radius"][3] == pytest.approx(direct.full.spectral_radius, rel=1e-12)
    assert np.array_equal(serial.columns["converged"], serial.columns["radius"] < 1)


def test_local_cluster_gives_the_serial_table_bit_for_bit(problem, serial, client):
    parallel = symilc.study(problem, scheduler=client, **SETTINGS)
    same_table(parallel, serial)
    assert parallel.computed == 6 and parallel.resumed == 0


def test_a_killed_worker_loses_nothing(problem, serial, client):
    pids = client.run(os.getpid)
    killed, in_flight = [], []

    def kill_one(done, total):   # after the first chunk, kill a worker that holds chunks not yet done
        if not killed:
            busy = {w: keys for w, keys in client.processing().items() if keys and w in pids}
            worker = next(iter(busy), next(iter(pids)))
            in_flight.extend(busy.get(worker, ()))
            killed.append(pids[worker])
            os.kill(pids[worker], signal.SIGKILL)

    result = symilc.study(problem, scheduler=client, progress=kill_one, **SETTINGS)
    assert in_flight, "the killed worker had no chunk in flight: nothing was recomputed"
    assert killed[0] not in client.run(os.getpid).values()   # the nanny started a new process
    same_table(result, serial)


def test_an_interrupted_study_resumes_where_it_stopped(problem, serial, client, tmp_path):
    out = tmp_path / "study"
    seen = []

    def interrupt(done, total):   # Ctrl-C after the second chunk written
        seen.append(done)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        symilc.study(problem, scheduler=client, out=out, progress=interrupt, **SETTINGS)
    parts = sorted(out.glob("part-*.parquet"))
    assert len(parts) == 2 and (out / "_study.json").exists()
    resumed = symilc.study(problem, scheduler="serial", out=out, **SETTINGS)
    assert resumed.resumed == 2 and resumed.computed == 4
    same_table(resumed, serial)
    # the folder reads as one table; a third start computes nothing
    import pyarrow.parquet as pq

    table = pq.read_table(out).sort_by("sample")
    assert table.column("radius").to_numpy().tobytes() == serial.columns["radius"].tobytes()
    again = symilc.study(problem, scheduler="serial", out=out, **SETTINGS)
    assert again.computed == 0 and again.resumed == 6
    with pytest.raises(SymilcValueError, match="out: .*other settings \\(seed: 7 there vs 8 here\\)"):
        symilc.study(problem, scheduler="serial", out=out, **{**SETTINGS, "seed": 8})


def test_process_pool_fallback_where_dask_is_absent(problem, serial, monkeypatch):
    monkeypatch.setattr(studies, "_dask", lambda: None)
    same_table(symilc.study(problem, workers=2, **SETTINGS), serial)
    with pytest.raises(SymilcValueError, match="scheduler: .*needs Dask"):
        symilc.study(problem, scheduler="tcp://127.0.0.1:1", **SETTINGS)


def test_convergence_probability_agrees_with_a_dense_grid(problem):
    """The worst vertex (b = 2.5) diverges: the fraction of the (b, tau) box where the sampled map's radius is
    below 1, from a dense grid evaluated directly, lies in the study's 95 % interval (uniform b and tau).

    A 95 % interval misses by design in 1 of 20 seeds: 60 samples at seed 11 did (53 of 60 converged against
    0.772 on the grid, a 1.6 % event), so the test uses 200 samples at the default seed."""
    result = symilc.study(problem, samples=200, chunk_size=50, q_filter=20.0, scheduler="serial")
    p, lo, hi = result.convergence_probability()
    law = symilc.make_law("paper", problem, q_filter=20.0)
    base = desired_trajectory(problem)
    radii = [sampled_map(problem, law, tau, resample(problem, base, problem.timepts, tau, params=[b]), params=[b],
                         budget=Budget(kmax=1)).full.spectral_radius
             for b in np.linspace(0.5, 2.5, 41) for tau in np.linspace(*problem.delay_bounds, 3)]
    grid = float(np.mean(np.array(radii) < 1))
    assert 0.6 < grid < 0.9 and max(radii) > 1.3   # a box whose upper end diverges
    assert lo <= grid <= hi
    assert lo <= 1 - float(np.mean(np.array(radii) >= 1)) <= hi
    exact_lo, exact_hi = result.convergence_probability(method="exact")[1:]
    assert exact_lo <= grid <= exact_hi
    worst = result.scenarios(3)
    assert all(s["parameters"][0] > 2 for s in worst) and len(worst) == 3
    assert worst[0]["delay"] == result.worst(1)[0]["delay"]


def test_learning_runs_batched_per_chunk(problem):
    """what='both': a learning run per plant, batched per chunk, equal to a plain loop of simulate + law.update."""
    result = symilc.study(problem, samples=6, chunk_size=3, seed=1, what="both", iterations=30,
                          distributions={"b": "uniform:0.7,2.5"}, q_filter=20.0, scheduler="serial")
    c = result.columns
    assert np.all(np.isfinite(c["radius"])) and np.all(np.isfinite(c["final_error"]))
    law = symilc.make_law("paper", problem, q_filter=20.0)
    for j in (0, int(np.argmax(c["b"]))):
        b, tau = [float(c["b"][j])], float(c["delay"][j])
        u, x0, sup = problem.u0, problem.x0, []
        for _ in range(30):
            trial = symilc.simulate(problem, u, x0=x0, delay=tau, params=b, build="sweep")   # the study's build
            sup.append(float(np.max(np.abs(law.reference - trial.y))))
            if sup[-1] > 1e3 * max(1.0, sup[0]):
                break
            u, x0 = law.update(u, trial.y, x0)
        assert c["final_error"][j] == pytest.approx(sup[-1], rel=1e-12)
    grows = c["b"] > 2.1
    assert grows.any() and np.all(~c["converged"][grows]) and np.all(c["final_error"][grows] > c["first_error"][grows])
    good = c["converged"]
    assert good.any() and np.all(c["iterations_to_tol"][good] <= 30) and np.all(c["final_error"][good] < 1e-3)
    noisy = symilc.study(problem, samples=2, chunk_size=2, seed=1, what="learn", iterations=5, noise=(0.0, 1e-3),
                         scheduler="serial")
    assert np.all(np.isnan(noisy.columns["radius"])) and np.all(noisy.columns["final_error"] != c["final_error"][:2])
    assert len(result.plot().axes) == 3


def test_both_counts_the_maps_and_the_runs_apart(problem):
    """what='both' with a tolerance below the Q-filter's floor: every run misses it, yet the maps of the plants with
    b < 2 converge. The headline says both counts, and the map's decision is a column of its own, equal to what a
    study of the maps alone decides."""
    kwargs = dict(samples=4, chunk_size=4, seed=3, distributions={"b": "uniform:0.5,1.5"}, q_filter=20.0,
                  scheduler="serial")
    both = symilc.study(problem, what="both", iterations=20, tol=1e-9, **kwargs)
    maps = symilc.study(problem, what="verify", **kwargs)
    assert not both.columns["converged"].any()
    assert both.columns["map_converged"].all() and np.array_equal(both.columns["map_converged"], maps.columns["converged"])
    assert both.message.startswith("4 sampled plants (both): sampled map converges: 4; runs that met tol 1e-09: 0 (P")
    assert maps.message.startswith("4 sampled plants (verify): converged (sampled map) 4 (P = 1.000")


@pytest.mark.parametrize("kwargs, field", [
    ({"samples": 0}, "samples"),
    ({"chunk_size": 1.5}, "chunk_size"),
    ({"what": "fit"}, "what"),
    ({"seed": -1}, "seed"),
    ({"distributions": {"c": "normal:1,0.1"}}, "distributions"),
    ({"distributions": {"b": "normal:1,-0.1"}}, "distributions['b']"),
    ({"distributions": {"b": "beta:1,2"}}, "distributions['b']"),
    ({"distributions": ["b"]}, "distributions"),
    ({"delays": "grid:x"}, "delays"),
    ({"delays": 0.5}, "delays"),
    ({"delays": "log"}, "delays"),
    ({"noise": (0.1, 0.0)}, "noise"),
    ({"tol": 0}, "tol"),
    ({"iterations": 0}, "iterations"),
    ({"out": 3}, "out"),
    ({"scheduler": 3.0}, "scheduler"),
    ({"law_or_gain": np.ones((2, 2))}, "gain"),
])
def test_bad_input_is_rejected_before_work(problem, kwargs, field, tmp_path):
    with pytest.raises(SymilcError) as info:
        symilc.study(problem, **{"samples": 4, **kwargs})
    assert info.value.field == field
    with pytest.raises(SymilcTypeError, match="problem"):
        symilc.study("uncertain_gain")


def test_distribution_forms():
    assert parse_distribution("normal:1,0.5", "d").kind == "normal"
    assert parse_distribution(("uniform", 0, 2), "d").b == 2.0
    assert parse_distribution(1.5, "d").draw(np.random.default_rng(0)) == 1.5
    with pytest.raises(SymilcValueError):
        parse_distribution("uniform:2,1", "d")


def test_cli_study(tmp_path, capsys, monkeypatch):
    out = tmp_path / "cli"
    code = main(["study", str(MODEL), "--samples", "8", "--chunk-size", "4", "--dist", "b=uniform:0.5,1.5",
                 "--q-filter", "20", "--delays", "grid:3", "--scheduler", "serial", "--out", str(out), "--json",
                 "--plot", str(tmp_path / "study.png")])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["samples"] == 8 and summary["converged"] == 8
    assert (tmp_path / "study.png").stat().st_size > 0 and len(list(out.glob("part-*.parquet"))) == 2
    assert main(["study", str(MODEL), "--dist", "b:normal", "--scheduler", "serial"]) == 2
    assert "--dist" in capsys.readouterr().err
    # the model-based laws run through a study too (the law object travels to the workers)
    assert main(["study", str(MODEL), "--law", "newton", "--samples", "2", "--scheduler", "serial", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["samples"] == 2
    assert main(["study", str(MODEL), "--law", "newton", "--q-filter", "20", "--scheduler", "serial"]) == 2

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(studies, "study", interrupted)
    assert main(["study", str(MODEL), "--out", str(out)]) == 130
    assert "run the same command again to resume" in capsys.readouterr().err


def test_report_section(problem, serial, tmp_path):
    import pypdf

    skipped = {name: "not asked" for name in ("verification", "synthesis", "learning")}
    path = symilc.write_report(problem, tmp_path / "study.pdf", study=serial, skipped=skipped)
    reader = pypdf.PdfReader(path)
    text = " ".join(" ".join(page.extract_text().split()) for page in reader.pages)
    p, lo, hi = serial.convergence_probability()
    assert "Robustness study" in text and f"Converged: {int(np.sum(serial.columns['converged']))} of 24" in text
    worst = serial.worst(1)[0]
    assert f"= {worst['b']:.4g}, τ = {worst['delay']:.4g}" in text   # the name b is typeset as math
    (data,) = reader.attachments["results.json"]
    summary = json.loads(data)["study"]
    assert summary["interval"] == [lo, hi] and summary["settings"]["seed"] == 7
    assert "Robustness study" not in " ".join(
        page.extract_text() for page in pypdf.PdfReader(symilc.write_report(
            problem, tmp_path / "plain.pdf", skipped=skipped)).pages)
    with pytest.raises(SymilcTypeError, match="study"):
        symilc.write_report(problem, tmp_path / "bad.pdf", study={"b": [1.0]})


def test_a_neutral_fixed_point_family_counts_as_converging():
    """n > m (the verifier's plant): the x0 block keeps an eigenvalue exactly 1, a semisimple family of fixed
    points the error does not see; the study reports the other modes' rate and counts the plant as converging."""
    from test_verification import n_greater_m_problem

    problem, _ = n_greater_m_problem()
    result = symilc.study(problem, samples=2, chunk_size=2, delays=0.035, q_filter=8.0, scheduler="serial")
    sm = symilc.verify(problem, q_filter=8.0, delays=[0.035], confirm=0).results["sampled"][0.035]
    assert sm.full.spectral_radius == pytest.approx(1.0, abs=1e-9) and sm.decision == "fixed-point family"
    assert np.all(result.columns["converged"]) and np.all(result.columns["radius"] < 1)
    assert result.columns["radius"][0] == pytest.approx(sm.rate, rel=1e-9)
    assert "fixed-point family" in result.columns["message"][0]


def test_result_repr_is_short_and_has_no_truth_value(serial):
    text = repr(serial)
    p, lo, hi = serial.convergence_probability()
    assert text.startswith("StudyResult(24 samples (verify), P(converge) = ") and f"{p:.3g}" in text and len(text) < 200
    with pytest.raises(TypeError, match="ambiguous"):
        bool(serial)
    import matplotlib.pyplot as plt

    fig = plt.figure()
    assert serial.plot(fig) is fig and serial.plot().axes
    plt.close("all")


def test_worst_samples_feed_back_into_the_verifier(problem, serial):
    worst = serial.scenarios(2)
    points = [s["parameters"] for s in worst]
    verdict = symilc.verify(problem, parameters=points, delays=[worst[0]["delay"]], q_filter=20.0, confirm=0)
    checked = {tuple(s.params) for s in verdict.scenarios}
    assert all(tuple(p) in checked for p in points) and "2 given parameter point(s)" in verdict.checked
    direct = sampled_map(problem, symilc.make_law("paper", problem, q_filter=20.0), worst[0]["delay"],
                         resample(problem, desired_trajectory(problem), problem.timepts, worst[0]["delay"],
                                  params=points[0]), params=points[0])
    row = next(s for s in verdict.scenarios if tuple(s.params) == tuple(points[0]))
    assert row.radius == pytest.approx(direct.rate, rel=1e-9)
    assert row.radius > 1   # the study's worst plant diverges, so the verdict that checks it must say so
    assert verdict.converges is False and verdict.exit_code_for(False) == 1 and "does not converge" in verdict.verdict
    for bad, what in (([[3.0]], "outside the bounds"), ([[1.0, 2.0]], "shape"), ([[np.nan]], "non-finite"),
                      ("b", "not numeric")):
        with pytest.raises(symilc.SymilcError, match=f"^parameters: .*{what}"):
            symilc.verify(problem, parameters=bad, confirm=0)


def test_the_payload_ships_no_compiled_cache():
    """What a study ships to its workers: the Problem as its ``__getstate__`` says (no trial derivatives) and the
    Plant without its compiled functions; both caches here hold something that cannot be pickled at all."""
    import pickle

    import casadi as ca

    problem = symilc.load_problem("linear_delay")
    problem.__dict__["_derivatives"] = {"cached": lambda: None}
    problem.plant.__dict__["_functions"] = lambda: None
    plan = {"what": "verify"}
    with ca.global_unpickle_context():
        shipped, law, back = pickle.loads(studies._payload(problem, "paper", plan))
    assert "_derivatives" not in shipped.__dict__ and shipped.plant._functions is None
    assert law == "paper" and back == plan and shipped.name == problem.name and shipped.N == problem.N
    fresh = symilc.load_problem("linear_delay")
    np.testing.assert_array_equal(symilc.simulate(shipped, shipped.u0).y, symilc.simulate(fresh, fresh.u0).y)
