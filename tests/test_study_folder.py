"""A study folder holds one study: a lock keeps a second run out, chunks say which study wrote them."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import symilc
from symilc.cli import main
from symilc.errors import SymilcValueError
from symilc.study_folder import MANIFEST, StudyFolder

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["study", "uncertain_gain", "--samples", "8", "--chunk-size", "2", "--q-filter", "20", "--scheduler", "serial"]


@pytest.fixture(scope="module")
def problem():
    return symilc.load_problem("uncertain_gain")


def _clean(problem, seed):
    return symilc.study(problem, samples=8, chunk_size=2, q_filter=20.0, seed=seed, scheduler="serial")


def _cli(*extra):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "symilc.cli", *ARGS, *extra], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_two_studies_started_together_into_one_folder(problem, tmp_path):
    """Seeds 0 and 1 started at once into one new folder: one is refused (exit 2, one line), every chunk in the
    folder is the winner's, and a later resume with the loser's seed is refused too."""
    out = tmp_path / "together"
    runs = {seed: _cli("--seed", str(seed), "--out", str(out), "--json") for seed in (0, 1)}
    done = {seed: (run.wait(timeout=120), *run.communicate()) for seed, run in runs.items()}
    codes = sorted(code for code, _, _ in done.values())
    assert codes == [0, 2], done
    winner = next(seed for seed, (code, _, _) in done.items() if code == 0)
    loser = 1 - winner
    err = done[loser][2].strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1
    assert "in use by another running study" in err or "other settings (seed:" in err
    assert json.loads((out / MANIFEST).read_text())["seed"] == winner
    clean = {seed: _clean(problem, seed) for seed in (0, 1)}
    import pyarrow.parquet as pq

    table = pq.read_table(out).sort_by("sample")
    assert table.column("radius").to_numpy().tobytes() == clean[winner].columns["radius"].tobytes()
    # a later resume with the loser's seed is refused; with the winner's it reuses every chunk, unchanged
    with pytest.raises(SymilcValueError, match=f"other settings \\(seed: {winner} there vs {loser} here\\)"):
        symilc.study(problem, samples=8, chunk_size=2, q_filter=20.0, seed=loser, scheduler="serial", out=out)
    again = symilc.study(problem, samples=8, chunk_size=2, q_filter=20.0, seed=winner, scheduler="serial", out=out)
    assert again.resumed == 4 and again.computed == 0
    assert again.columns["radius"].tobytes() == clean[winner].columns["radius"].tobytes()


def test_a_chunk_of_another_study_is_never_counted(problem, tmp_path, capsys):
    """A chunk copied in from a study with another seed is refused on resume (exit 2 naming the seed), never mixed."""
    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    for seed, folder in ((0, ours), (1, theirs)):
        symilc.study(problem, samples=8, chunk_size=2, q_filter=20.0, seed=seed, scheduler="serial", out=folder)
    shutil.copy(theirs / "part-000002.parquet", ours / "part-000002.parquet")
    assert main([*ARGS, "--seed", "0", "--out", str(ours)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "part-000002.parquet" in err and "seed: 1 there vs 0 here" in err
    (ours / "part-000002.parquet").unlink()   # without it the chunk is recomputed: the clean table
    resumed = symilc.study(problem, samples=8, chunk_size=2, q_filter=20.0, seed=0, scheduler="serial", out=ours)
    assert resumed.resumed == 3 and resumed.computed == 1
    assert resumed.columns["radius"].tobytes() == _clean(problem, 0).columns["radius"].tobytes()


def test_the_lock_keeps_a_second_run_out(tmp_path):
    settings = {"seed": 0}
    with StudyFolder(tmp_path / "locked", settings):
        with pytest.raises(SymilcValueError, match="in use by another running study"):
            StudyFolder(tmp_path / "locked", settings)
    StudyFolder(tmp_path / "locked", settings).close()   # released with the first


def test_the_manifest_records_what_decides_the_table(problem, tmp_path):
    out = tmp_path / "manifest"
    symilc.study(problem, samples=2, chunk_size=2, q_filter=20.0, seed=3, scheduler="serial", out=out)
    manifest = json.loads((out / MANIFEST).read_text())
    assert {"fingerprint", "law", "distributions", "delays", "seed", "samples", "symilc", "identity"} <= set(manifest)
    assert manifest["fingerprint"] == {**symilc.gain.fingerprint(problem), "start": manifest["fingerprint"]["start"]}
    other = problem.replace(x0=np.asarray(problem.x0) + 0.5)
    with pytest.raises(SymilcValueError, match="fingerprint"):
        symilc.study(other, samples=2, chunk_size=2, q_filter=20.0, seed=3, scheduler="serial", out=out)


def test_a_hostile_manifest_is_refused_cleanly(tmp_path):
    folder = tmp_path / "hostile"
    folder.mkdir()
    (folder / MANIFEST).write_text("[" * 50_000 + "]" * 50_000)
    with pytest.raises(SymilcValueError, match="^out: .*nests 50000 levels"):
        StudyFolder(folder, {"seed": 0})
    (folder / MANIFEST).write_text('["not", "a", "manifest"]')
    with pytest.raises(SymilcValueError, match="^out: .*is not a study manifest"):
        StudyFolder(folder, {"seed": 0})
    (folder / MANIFEST).unlink()
    StudyFolder(folder, {"seed": 0}).close()   # the refusals released the lock
