"""Malformed and hostile files: a clean one-line error (exit 2), no traceback, memory bounded; a BOM is accepted."""

import json
import tracemalloc

import numpy as np
import pytest

import symilc
from symilc.cli import main

MODEL = "uncertain_gain"   # n = m = r = 1, N = 20
PEAK = 64 << 20            # bytes a refusal may allocate (the hostile files claim terabytes)


@pytest.fixture(scope="module")
def problem():
    return symilc.load_problem(MODEL)


def refused(argv, capsys, *words):
    """``symilc argv`` exits 2 with one line on stderr naming ``words``, allocating less than PEAK on the way."""
    tracemalloc.start()
    try:
        code = main(argv)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "internal error" not in err, err
    assert peak < PEAK, f"{peak} bytes allocated"
    for word in words:
        assert word in err, err
    return err


def _gain_file(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return ["learn", MODEL, "--iterations", "1", "--gain", str(path)]


def _trial(tmp_path, problem, name, edit=None, suffix=".csv"):
    path = tmp_path / f"{name}{suffix}"
    symilc.write_trial(path, problem, problem.u0, problem.x0, y=np.zeros((problem.N + 1, 1)))
    if edit is not None:
        path.write_bytes(edit(path.read_bytes()))
    return ["learn", MODEL, "--measured", str(path), "--next", str(path.with_name(f"next_{name}.csv"))]


def test_a_gain_nested_100000_deep(tmp_path, capsys):
    refused(_gain_file(tmp_path, "deep.json", "[" * 100_000 + "]" * 100_000), capsys, "gain file", "nests 100000 levels")


def test_a_gain_whose_info_nests_5000_deep(tmp_path, capsys):
    info = '{"a":' * 5000 + "1" + "}" * 5000
    text = '{"structure": "constant", "coefficients": [[0.5]], "horizon": 1.0, "info": ' + info + "}"
    refused(_gain_file(tmp_path, "info.json", text), capsys, "nests 5001 levels")


def test_a_gain_info_nesting_is_bounded_in_python_too():
    info = current = {}
    for _ in range(5000):
        current["a"] = current = {}
    with pytest.raises(symilc.SymilcValueError, match="^gain info: nests deeper"):
        symilc.Gain("constant", [[0.5]], 1.0, info=info)


def test_a_huge_gain_file_is_refused_before_it_is_read(tmp_path, capsys):
    path = tmp_path / "huge.json"
    with open(path, "wb") as handle:
        handle.truncate(8 << 30)   # 8 GiB, sparse: nothing is written, nothing may be read
    refused(["learn", MODEL, "--iterations", "1", "--gain", str(path)], capsys, "bytes, more than")


@pytest.mark.parametrize("times, words", [([0.0, 0.6, 0.4, 1.0], "not strictly increasing: t[2] = 0.4"),
                                          ([0.0, float("nan"), 0.5, 1.0], "non-finite time at index 1"),
                                          ([0.0, 0.5, 0.5, 1.0], "not strictly increasing")])
def test_a_samples_gain_with_bad_times(tmp_path, capsys, times, words):
    data = {"structure": "samples", "coefficients": [[[0.5]]] * 4, "horizon": 1.0, "timepts": times}
    refused(_gain_file(tmp_path, "samples.json", json.dumps(data).replace("NaN", "NaN")), capsys, "gain timepts", words)


def test_an_npz_trial_claiming_32_terabytes(tmp_path, problem, capsys):
    import io
    import zipfile

    path = tmp_path / "claims.npz"
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (4 << 40,)})
    with zipfile.ZipFile(path, "w") as archive:   # t.npy's header claims 4 * 2^40 doubles: 32 TB
        archive.writestr("t.npy", header.getvalue() + b"\0" * 64)
        for name, value in (("u", np.zeros(problem.N + 1)), ("y", np.zeros(problem.N + 1)), ("x0", np.zeros(1))):
            archive.writestr(f"{name}.npy", _npy(value))
    refused(["learn", MODEL, "--measured", str(path), "--next", str(tmp_path / "n.csv")], capsys,
            "trial file", "declares shape (4398046511104,)")


def test_an_npz_trial_of_another_length(tmp_path, problem, capsys):
    path = tmp_path / "short.npz"
    np.savez(path, t=np.arange(5.0), u=np.zeros(5), y=np.zeros(5), x0=np.zeros(1))
    refused(["learn", MODEL, "--measured", str(path), "--next", str(tmp_path / "n.csv")], capsys,
            "trial t", "has shape (5,) (5 numbers); 21 are needed")


def test_a_trial_csv_with_a_duplicated_column(tmp_path, problem, capsys):
    argv = _trial(tmp_path, problem, "twice", lambda b: b.replace(b"t,u1,y1", b"t,u1,y1,y1").replace(b"\n0", b"\n0")
                  .replace(b",0.0\n", b",0.0,0.0\n"))
    refused(argv, capsys, "trial file", "['y1'] more than once")


@pytest.mark.parametrize("cell", [b"1_000", b"0x10", b"1,5e", b"--1", b"one"])
def test_a_trial_csv_with_a_number_python_would_take_but_a_csv_has_not(tmp_path, problem, capsys, cell):
    argv = _trial(tmp_path, problem, "syntax", lambda b: b.replace(b"\n0.05,0.0,", b"\n0.05," + cell + b",", 1))
    refused(argv, capsys, "trial file", "data row 2")


def test_a_trial_csv_with_a_byte_order_mark_is_read(tmp_path, problem, capsys):
    argv = _trial(tmp_path, problem, "bom", lambda b: b"\xef\xbb\xbf" + b)
    assert main(argv) == 0, capsys.readouterr().err
    assert symilc.read_trial(tmp_path / "next_bom.csv", problem, need_y=False).u.shape == (problem.N + 1, 1)


def test_a_huge_trial_csv_is_refused_before_it_is_read(tmp_path, problem, capsys):
    argv = _trial(tmp_path, problem, "huge")
    with open(tmp_path / "huge.csv", "ab") as handle:
        handle.truncate(8 << 30)
    refused(argv, capsys, "trial file", "bytes, more than")


def test_a_result_file_claiming_terabytes(tmp_path, capsys):
    import io
    import zipfile

    path = tmp_path / "run.npz"
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (1 << 40, 4)})
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("metadata.npy", _npy(np.array(json.dumps({"delay": 0.0, "success": True, "message": ""}))))
        for name in ("timepts", "u", "y", "x0"):
            archive.writestr(f"{name}.npy", _npy(np.zeros(3)))
        archive.writestr("e.npy", header.getvalue() + b"\0" * 64)
    with pytest.raises(symilc.SymilcValueError, match="^result file: array 'e' .* declares shape"):
        symilc.ILCResult.load(path)


def _npy(array) -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()
