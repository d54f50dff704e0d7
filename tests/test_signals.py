"""SIGTERM and SIGINT leave no temporary file and the previous output intact; a later run removes stale ones."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import symilc
from symilc import files

ROOT = Path(__file__).resolve().parents[1]
LEARN = [sys.executable, "-m", "symilc.cli", "learn", "uncertain_gain", "--q-filter", "20", "--keep", "all", "-q"]


def _start(tmp_path, iterations):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([*LEARN, "--iterations", str(iterations), "--save", str(tmp_path / "run.npz")], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _temporaries(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def _wait_for_a_temporary(run, folder, budget=60.0):
    """Until a checkpoint is being written (a temporary file exists) or the budget is spent."""
    end = time.monotonic() + budget
    while time.monotonic() < end and run.poll() is None:
        if _temporaries(folder):
            return True
        time.sleep(0.001)
    return False


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"])
def test_a_signal_leaves_no_temporary_file_and_the_previous_output_intact(tmp_path, sig, code):
    before = _start(tmp_path, 3)
    assert before.wait(120) in (0, 1), before.communicate()
    previous = (tmp_path / "run.npz").read_bytes()
    run = _start(tmp_path, 100000)
    caught = _wait_for_a_temporary(run, tmp_path)
    run.send_signal(sig)
    assert run.wait(60) == code, run.communicate()
    err = run.communicate()[1].strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1
    assert _temporaries(tmp_path) == [], "a temporary file was left behind"
    saved = symilc.ILCResult.load(tmp_path / "run.npz")   # old and intact, or new and complete
    assert caught or (tmp_path / "run.npz").read_bytes() == previous
    assert saved.iterations >= 3


def test_a_later_run_removes_the_stale_temporaries_of_a_killed_one(tmp_path):
    run = _start(tmp_path, 100000)
    _wait_for_a_temporary(run, tmp_path)
    run.kill()   # SIGKILL: nothing can clean up
    run.wait(60)
    stale = tmp_path / f".run.npz.{files.host_tag()}-{run.pid}.abcdefgh.tmp"
    stale.write_bytes(b"half a file")   # what a write cut short leaves, whether or not the kill hit one
    alive = tmp_path / f".run.npz.{files.host_tag()}-{os.getpid()}.abcdefgh.tmp"   # a live writer's: left alone
    alive.write_bytes(b"in progress")
    later = _start(tmp_path, 3)
    assert later.wait(120) in (0, 1), later.communicate()
    assert _temporaries(tmp_path) == [alive.name]
    assert symilc.ILCResult.load(tmp_path / "run.npz").iterations == 3


def test_a_signal_before_the_write_holds_its_name_still_leaves_no_temporary(tmp_path, monkeypatch):
    """The window a signal can hit between the temporary file's creation and the writer's own cleanup."""
    made = files._new_temporary

    def interrupted(path, host):
        made(path, host)
        raise KeyboardInterrupt   # after the file exists, before atomic_write has its name

    monkeypatch.setattr(files, "_new_temporary", interrupted)
    with pytest.raises(KeyboardInterrupt), files.atomic_write(tmp_path / "out.bin") as handle:
        handle.write(b"never")
    assert _temporaries(tmp_path) != []
    files.remove_unfinished()
    assert _temporaries(tmp_path) == [] and not (tmp_path / "out.bin").exists()
