"""Atomic writes: an error or a crash mid-write leaves the previous file, for every file symilc writes."""

import os
import subprocess
import sys

import matplotlib
import numpy as np
import pytest

import symilc
import symilc.files
from symilc.files import atomic_write, save_figure, write_bytes, write_text

matplotlib.use("Agg")


def test_round_trip_and_permissions(tmp_path):
    target = tmp_path / "a.txt"
    umask = os.umask(0o022)
    try:
        assert write_text(target, "héllo\n") == target
        assert target.read_text(encoding="utf-8") == "héllo\n"
        assert (target.stat().st_mode & 0o777) == 0o644  # not mkstemp's 0600
        write_bytes(target, b"\x00\x01")
        assert target.read_bytes() == b"\x00\x01"
    finally:
        os.umask(umask)


def test_permissions_are_the_callers_when_given(tmp_path):
    """``permissions`` sets the mode bits whatever the umask (a private file: 0600), replacing an existing file's."""
    target = tmp_path / "private.bin"
    target.write_bytes(b"old")
    os.chmod(target, 0o644)
    umask = os.umask(0)
    try:
        with atomic_write(target, permissions=0o600) as handle:
            handle.write(b"new")
    finally:
        os.umask(umask)
    assert target.read_bytes() == b"new" and (target.stat().st_mode & 0o777) == 0o600


def test_error_mid_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "a.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_write(target) as handle:
            handle.write(b"new, half")
            raise RuntimeError("boom")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]  # the temporary file is gone too


def test_an_exclusive_write_creates_or_leaves_the_first_writers_file(tmp_path):
    target = tmp_path / "manifest.json"
    with atomic_write(target, "w", exclusive=True) as handle:
        handle.write("first")
    with pytest.raises(FileExistsError), atomic_write(target, "w", exclusive=True) as handle:
        handle.write("second")
    assert target.read_text() == "first" and sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json"]


def test_a_killed_process_leaves_the_old_file(tmp_path):
    """A process that dies mid-write (os._exit: no cleanup, no flush) leaves the target untouched."""
    target = tmp_path / "a.bin"
    target.write_bytes(b"old")
    script = (
        "import importlib.util, os, sys\n"
        f"spec = importlib.util.spec_from_file_location('files', {symilc.files.__file__!r})\n"
        "files = importlib.util.module_from_spec(spec); spec.loader.exec_module(files)\n"
        "with files.atomic_write(sys.argv[1]) as handle:\n"
        "    handle.write(b'x' * 100000); handle.flush(); os._exit(3)\n")
    run = subprocess.run([sys.executable, "-c", script, str(target)], capture_output=True)
    assert run.returncode == 3
    assert target.read_bytes() == b"old"


def test_the_folder_must_exist(tmp_path):
    with pytest.raises(FileNotFoundError):
        write_text(tmp_path / "missing" / "a.txt", "x")


def writers(problem, tmp_path):
    """Each of symilc's file writers, as (suffix, call)."""
    import matplotlib.pyplot as plt

    u = np.zeros((problem.N + 1, problem.plant.m))
    n, r = problem.plant.n, problem.plant.r
    run = symilc.ILCResult(problem.timepts, np.zeros((1, problem.N + 1, r)), u[None], np.zeros((1, problem.N + 1, r)),
                           np.zeros((1, n)), problem.delay, True, "")
    fig = plt.figure()
    return {
        "gain": (".json", lambda p: symilc.Gain.constant(np.eye(n, r), problem.horizon).save(p)),
        "learning checkpoint": (".npz", lambda p: run.save(p)),
        "trial csv": (".csv", lambda p: symilc.write_trial(p, problem, u, problem.x0)),
        "trial npz": (".npz", lambda p: symilc.write_trial(p, problem, u, problem.x0)),
        "figure": (".png", lambda p: save_figure(fig, p)),
    }


@pytest.mark.parametrize("name", ["gain", "learning checkpoint", "trial csv", "trial npz", "figure"])
def test_every_writer_is_atomic(name, tmp_path, monkeypatch):
    problem = symilc.load_problem("linear_delay")
    suffix, write = writers(problem, tmp_path)[name]
    target = tmp_path / f"out{suffix}"
    write(target)
    assert target.stat().st_size > 0
    target.write_bytes(b"old")

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(symilc.files.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        write(target)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == [target.name]
