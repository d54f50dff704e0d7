"""The trial-by-trial interface: files in, the law's u_{k+1}, x_{k+1}(0) out; wrong data is refused clearly."""

import numpy as np
import pytest

import symilc
from symilc import SymilcValueError


@pytest.fixture(scope="module")
def problem():
    return symilc.load_problem("wellposed_example")


@pytest.fixture(scope="module")
def law(problem):
    return symilc.PaperLaw(problem, np.array([[0.3, -0.1], [0.05, 0.4]]), q_filter=10.0)


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip_and_next_trial_equals_update(tmp_path, problem, law, suffix):
    rng = np.random.default_rng(0)
    u, y = rng.normal(size=(2, problem.N + 1, 2))
    x0 = np.array([1.0, 0.0])
    first = symilc.write_trial(tmp_path / f"trial_1{suffix}", problem, u, x0)
    planned = symilc.read_trial(first, problem, need_y=False)
    np.testing.assert_array_equal(planned.u, u)
    assert planned.y is None
    measured = symilc.write_trial(tmp_path / f"trial_1m{suffix}", problem, u, x0, y=y)
    nxt = symilc.next_trial(law, measured, tmp_path / f"trial_2{suffix}")
    u_want, x0_want = law.update(u, y, x0)
    np.testing.assert_array_equal(nxt.u, u_want)
    np.testing.assert_array_equal(nxt.x0, x0_want)
    again = symilc.read_trial(tmp_path / f"trial_2{suffix}", problem, need_y=False)
    np.testing.assert_array_equal(again.u, u_want)  # repr() round-trips floats exactly
    np.testing.assert_array_equal(again.x0, x0_want)


def test_wrong_length_is_refused(tmp_path, problem, law):
    path = symilc.write_trial(tmp_path / "t.csv", problem, problem.u0, problem.x0, y=np.zeros((problem.N + 1, 2)))
    lines = path.read_text().splitlines()
    (tmp_path / "short.csv").write_text("\n".join(lines[:-10]) + "\n")
    with pytest.raises(SymilcValueError, match=r"^trial t: has 191 samples .*N\+1 = 201 samples"):
        symilc.next_trial(law, tmp_path / "short.csv")
    np.savez(tmp_path / "short.npz", t=problem.timepts, u=problem.u0, x0=problem.x0, y=np.zeros((150, 2)))
    with pytest.raises(SymilcValueError, match="^trial y: .* has shape \\(150, 2\\) \\(300 numbers\\); 402 are needed"):
        symilc.next_trial(law, tmp_path / "short.npz")


def test_missing_measurements_and_x0_are_refused(tmp_path, problem, law):
    planned = symilc.write_trial(tmp_path / "p.csv", problem, problem.u0, problem.x0)
    with pytest.raises(SymilcValueError, match="^trial y: "):
        symilc.next_trial(law, planned)
    text = planned.read_text().splitlines()
    (tmp_path / "nox0.csv").write_text("\n".join(text[1:]) + "\n")
    with pytest.raises(SymilcValueError, match="^trial x0: "):
        symilc.read_trial(tmp_path / "nox0.csv", problem, need_y=False)
    with pytest.raises(SymilcValueError, match="^trial file: "):
        symilc.read_trial(tmp_path / "p.txt", problem)


def test_cli_next_trial(tmp_path, problem, capsys):
    from symilc.cli import main
    gain = symilc.Gain.constant([[0.3, -0.1], [0.05, 0.4]], problem.horizon)
    gain.save(tmp_path / "L.json")
    y = np.ones((problem.N + 1, 2))
    symilc.write_trial(tmp_path / "t1.csv", problem, problem.u0, problem.x0, y=y)
    args = ["learn", "wellposed_example", "--gain", str(tmp_path / "L.json"), "--q-filter", "10",
            "--measured", str(tmp_path / "t1.csv")]
    assert main(args) == 2
    assert "--next: " in capsys.readouterr().err
    assert main(args + ["--next", str(tmp_path / "t2.npz")]) == 0
    want = symilc.PaperLaw(problem, gain, q_filter=10.0).update(problem.u0, y, problem.x0)
    got = symilc.read_trial(tmp_path / "t2.npz", problem, need_y=False)
    np.testing.assert_array_equal(got.u, want[0])
    np.testing.assert_array_equal(got.x0, want[1])


def test_files_of_the_wrong_kind_are_refused(tmp_path, problem):
    (tmp_path / "list.csv").write_text("[1, 2, 3]\n")
    (tmp_path / "binary.csv").write_bytes(b"\xff\xfe\x00garbage")
    (tmp_path / "list.npz").write_text("[1, 2, 3]\n")
    np.save(tmp_path / "array.npy", np.arange(3.0))
    (tmp_path / "array.npy").rename(tmp_path / "array.npz")
    np.savez(tmp_path / "empty.npz", t=np.zeros(0), u=np.zeros(0), x0=np.zeros(2), y=np.array(1.0))
    np.savez(tmp_path / "text.npz", t=problem.timepts, u=np.array(["a"] * (problem.N + 1)), x0=np.zeros(2))
    for name, field in [("list.csv", "trial x0"), ("binary.csv", "trial file"), ("list.npz", "trial file"),
                        ("array.npz", "trial file"), ("empty.npz", "trial t"), ("text.npz", "trial file")]:
        with pytest.raises(SymilcValueError, match=f"^{field}: "):
            symilc.read_trial(tmp_path / name, problem)
    with pytest.raises(symilc.SymilcTypeError, match="^trial file: is a NoneType"):
        symilc.read_trial(None, problem)
    with pytest.raises(symilc.SymilcTypeError, match="^problem: "):
        symilc.read_trial(tmp_path / "list.csv", None)
