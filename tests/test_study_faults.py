"""A scheduler address that is not Dask fails fast (exit 2); a failing cluster is reported as what it is (exit 1)."""

import contextlib
import os
import signal
import socket
import sys
import threading
import time

import dask
import distributed
import pytest

import symilc
from symilc import studies
from symilc.cli import main
from symilc.errors import SymilcRunError

ARGS = ["study", "uncertain_gain", "--samples", "4", "--chunk-size", "2", "--q-filter", "20"]


@contextlib.contextmanager
def tcp_server(reply: bytes | None):
    """A plain TCP server on 127.0.0.1 (never Dask): it sends ``reply`` and closes, or (None) says nothing."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    server.settimeout(0.2)
    stop, held = threading.Event(), []

    def serve():
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except (TimeoutError, OSError):
                continue
            if reply is None:
                held.append(conn)   # keep it open, silent
            else:
                with conn:
                    conn.sendall(reply)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    finally:
        stop.set()
        thread.join(5)
        for conn in held:
            conn.close()
        server.close()


HTTP = b"HTTP/1.0 200 OK\r\nContent-Type: text/html\r\nContent-Length: 5\r\n\r\nhello"


@pytest.mark.parametrize("reply", [None, HTTP, b"\xff" * 8], ids=["silent", "http", "huge length"])
def test_a_scheduler_that_is_not_dask_fails_fast(reply, capsys):
    with tcp_server(reply) as address:
        start = time.monotonic()
        code = main([*ARGS, "--scheduler", address, "--connect-timeout", "5"])
        elapsed = time.monotonic() - start
    err = capsys.readouterr().err.strip()
    assert code == 2 and elapsed < 30, (code, elapsed, err)
    assert len(err.splitlines()) == 1 and err.startswith("symilc study: scheduler: ") and address in err
    if reply is None:
        assert "within 5 s" in err


def test_the_default_connect_timeout_is_within_30_seconds():
    from symilc.cli import build_parser

    args = build_parser().parse_args(["study", "m", "--scheduler", "tcp://h:1"])
    assert 0 < args.connect_timeout <= 25


def test_nothing_listening_fails_at_once(capsys):
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]   # closed again: nothing listens there
    start = time.monotonic()
    assert main([*ARGS, "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    assert time.monotonic() - start < 10 and "refused" in capsys.readouterr().err


def test_lost_workers_are_reported_as_lost_workers(tmp_path):
    """Workers killed while they run a chunk: a SymilcRunError that says so (never an interrupt); the chunks
    finished before it stay in the folder and the same call resumes to the serial table. Twenty chunks of a few
    milliseconds each, so that the worker is still busy when the kill lands after the first one (with four, a
    warm compile cache let it finish them all first)."""
    problem = symilc.load_problem("uncertain_gain")
    settings = {"samples": 40, "chunk_size": 2, "q_filter": 20.0, "seed": 5}
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=50)
        with distributed.Client(cluster) as client:
            pid = next(iter(client.run(os.getpid).values()))

            def kill_worker(done, total):
                if done == 2:   # the first chunk is in; the next one is running on the only worker
                    os.kill(next(iter(client.run(os.getpid).values()), pid), signal.SIGKILL)

            with pytest.raises(SymilcRunError, match="Dask workers were lost: every worker that ran chunk"):
                symilc.study(problem, scheduler=client, out=tmp_path / "s", progress=kill_worker, **settings)
        cluster.close()
    assert len(list((tmp_path / "s").glob("part-*.parquet"))) >= 1
    resumed = symilc.study(problem, scheduler="serial", out=tmp_path / "s", **settings)
    serial = symilc.study(problem, scheduler="serial", **settings)
    assert resumed.resumed >= 1 and resumed.columns["radius"].tobytes() == serial.columns["radius"].tobytes()


def test_the_cli_says_what_failed_and_how_to_resume(tmp_path, monkeypatch, capsys):
    def lost(*args, **kwargs):
        raise SymilcRunError("Dask workers were lost: every worker that ran chunk 3 died while running it")

    monkeypatch.setattr(studies, "study", lost)
    out = tmp_path / "s"
    assert main([*ARGS, "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "interrupted" not in err
    assert "workers were lost" in err and f"resume with: symilc {' '.join(ARGS)} --out {out}" in err


def test_a_real_scheduler_address_passes_the_probe():
    problem = symilc.load_problem("uncertain_gain")
    settings = {"samples": 4, "chunk_size": 2, "q_filter": 20.0, "seed": 2}
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as cluster:
        result = symilc.study(problem, scheduler=cluster.scheduler_address, connect_timeout=10, **settings)
    serial = symilc.study(problem, scheduler="serial", **settings)
    assert result.columns["radius"].tobytes() == serial.columns["radius"].tobytes()


@pytest.mark.parametrize("script, hint", [(None, False), ("/home/someone/run_study.py", True)])
def test_a_local_cluster_that_does_not_start_is_said_as_such(monkeypatch, script, hint):
    """The main-guard advice only where it can apply: a study started from a script file."""
    import types

    def dies(*args, **kwargs):
        raise RuntimeError("Nanny failed to start: a worker process died during start-up")

    monkeypatch.setattr(distributed, "LocalCluster", dies)
    main_module = types.ModuleType("__main__")
    if script:
        main_module.__file__ = script
    monkeypatch.setitem(sys.modules, "__main__", main_module)
    with pytest.raises(symilc.SymilcValueError) as info:
        symilc.study(symilc.load_problem("uncertain_gain"), samples=2, chunk_size=2, q_filter=20.0)
    message = str(info.value)
    assert message.startswith("scheduler: the local Dask cluster did not start (RuntimeError: Nanny failed")
    assert ("__name__ == '__main__'" in message) == hint
