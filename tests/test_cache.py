"""The compile cache loads only libraries it built itself, from a folder only the user can write."""

import os
import shutil
import subprocess
from collections import OrderedDict

import numpy as np
import pytest

import symilc
from symilc import cache, simulation
from symilc.errors import SymilcWarning

PLANTED = r"""
#include <stdio.h>
__attribute__((constructor)) static void planted(void) { FILE *f = fopen("@MARKER@", "w"); if (f) fclose(f); }
int symilc_batch(void) { return 0; }
"""
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs a C compiler")


def decay_problem(name):
    plant = symilc.Plant(1, 1, 1, name=name)
    plant.set_dynamics(f=-plant.x + 0 * plant.x_tau, B=1.0)
    plant.set_output(g=plant.x)
    return symilc.Problem(plant, reference=0.0, horizon=1.0, sample_time=0.1, delay_bounds=(0.0, 0.1), delay=0.05,
                          x0=[1.0])


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """An empty cache folder of this test and nothing compiled in memory."""
    monkeypatch.setenv("SYMILC_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(simulation, "_TRIALS", OrderedDict())
    monkeypatch.setattr(simulation, "_PROBLEMS", OrderedDict())
    return tmp_path


def _plant_library(folder, library, marker):
    """A library at ``library`` whose loading creates ``marker``; returns its bytes."""
    source = folder / "planted.c"
    source.write_text(PLANTED.replace("@MARKER@", str(marker)))
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(library), str(source)], check=True)
    return library.read_bytes()


def _run(problem):
    simulation._TRIALS.clear()   # what a fresh process would do: look on disk
    return symilc.simulate(problem, None, delay=0.05)


def test_the_cache_folder_is_private(fresh):
    folder = cache.cache_dir()
    assert folder == (fresh / "cache").resolve()
    assert (os.stat(folder).st_mode & 0o777) == 0o700 and os.stat(folder).st_uid == os.geteuid()


@needs_gcc
@pytest.mark.parametrize("attack", ["wrong hash", "wrong mode", "wrong owner", "no sidecar"])
def test_a_planted_library_is_not_loaded(fresh, attack):
    """A library planted under the expected name is never loaded: the trial is rebuilt and right, the reason said."""
    if attack == "wrong owner" and os.geteuid() != 0:
        pytest.skip("giving a file to another user needs root")
    problem = decay_problem(f"planted {attack}")
    exact = np.exp(-problem.timepts)
    np.testing.assert_allclose(_run(problem).x[:, 0], exact, rtol=1e-7)   # builds and records the library
    library = simulation._library(problem, 6, 0.05, simulation._compiler())
    sidecar = library.with_name(library.name + cache.SIDECAR)
    assert library.exists() and sidecar.exists()
    marker = fresh / "planted-code-ran"
    content = _plant_library(fresh, library, marker)
    if attack != "wrong hash":   # the sidecar agrees with the planted file: owner, mode or absence must stop it
        sidecar.write_text(cache._digest(library) + "\n")
    if attack == "wrong mode":
        os.chmod(library, 0o666)
    if attack == "wrong owner":
        os.chown(library, 65534, 65534)
    if attack == "no sidecar":
        sidecar.unlink()
    with pytest.warns(SymilcWarning, match="not loading .*rebuilding"):
        result = _run(problem)
    assert not marker.exists(), "the planted library's code ran"
    np.testing.assert_allclose(result.x[:, 0], exact, rtol=1e-7)
    assert library.read_bytes() != content and cache.trusted(library)   # rebuilt in its place


@needs_gcc
def test_a_library_it_built_is_loaded_silently(fresh, recwarn):
    problem = decay_problem("warm cache")
    first = _run(problem).y
    library = simulation._library(problem, 6, 0.05, simulation._compiler())
    built = library.stat().st_mtime_ns
    np.testing.assert_array_equal(_run(problem).y, first)
    assert library.stat().st_mtime_ns == built   # loaded, not rebuilt
    assert not [w for w in recwarn if issubclass(w.category, SymilcWarning)]


@pytest.mark.parametrize("flaw", ["group-writable", "other-writable", "another owner"])
def test_an_unsafe_cache_folder_is_not_used(tmp_path, monkeypatch, flaw):
    """$SYMILC_CACHE naming a folder others can write (or own) is refused with its reason, and a library
    planted there is never trusted."""
    if flaw == "another owner" and os.geteuid() != 0:
        pytest.skip("giving a folder to another user needs root")
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, {"group-writable": 0o770, "other-writable": 0o777, "another owner": 0o755}[flaw])
    if flaw == "another owner":
        os.chown(shared, 65534, 65534)
    monkeypatch.setenv("SYMILC_CACHE", str(shared))
    with pytest.warns(SymilcWarning, match="not using \\$SYMILC_CACHE .*(writable|owned by uid 65534)"):
        chosen = cache.cache_dir()
    assert chosen != shared.resolve()
    assert cache.folder_problem(chosen) is None


def test_a_parent_others_can_write_makes_the_folder_unsafe(tmp_path):
    parent = tmp_path / "open"
    parent.mkdir()
    os.chmod(parent, 0o777)   # not sticky: anyone could rename the cache folder away and put another in its place
    (parent / "cache").mkdir(mode=0o700)
    assert "writable by others" in cache.folder_problem(parent / "cache")
    os.chmod(parent, 0o1777)  # sticky, as /tmp: only the owner can rename it
    assert cache.folder_problem(parent / "cache") is None


@needs_gcc
def test_a_killed_build_leaves_nothing_the_next_build_keeps(fresh):
    """A build folder of a process that is gone is removed by the next build, a live one stays; a partial file of a
    store cut short is removed by the next store of the same file."""
    from symilc.files import host_tag

    folder = cache.cache_dir()
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale_dir = folder / f".build.{host_tag()}-{dead.pid}.abcdefgh"
    stale_dir.mkdir()
    (stale_dir / "trial.c").write_text("half")
    target = folder / "lanes.c"
    stale_file = folder / f".{target.name}.{host_tag()}-{dead.pid}.abcdefgh.tmp"
    stale_file.write_text("half")
    live = folder / f".build.{host_tag()}-{os.getpid()}.abcdefgh"
    live.mkdir()
    np.testing.assert_allclose(_run(decay_problem("after a killed build")).x[-1, 0], np.exp(-1.0), rtol=1e-7)
    assert not stale_dir.exists() and live.exists()
    cache.store_text(target, "whole")
    assert not stale_file.exists() and cache.read_trusted_text(target) == "whole"


def test_stored_text_is_private_and_hashed_without_reading_it_back(fresh, monkeypatch):
    """store_text writes the file and its sidecar with mode 0600 and records the SHA-256 of the bytes it was given
    (hashlib's, computed here independently); it never opens the file it wrote to hash it."""
    import hashlib

    folder = cache.cache_dir()
    target = folder / "code.c"
    text = "int f(void) { return 1; }  /* é */\n"
    monkeypatch.setattr(cache, "_digest", lambda path: pytest.fail(f"store_text read {path} back"))
    cache.store_text(target, text)
    monkeypatch.undo()
    sidecar = folder / ("code.c" + cache.SIDECAR)
    assert sidecar.read_text().strip() == hashlib.sha256(text.encode("utf-8")).hexdigest()
    assert (target.stat().st_mode & 0o777) == 0o600 and (sidecar.stat().st_mode & 0o777) == 0o600
    assert cache.trusted(target) and cache.read_trusted_text(target) == text
    assert sorted(p.name for p in folder.iterdir()) == ["code.c", "code.c" + cache.SIDECAR]   # no temporary left
