"""The gain is coerced once, where verify, learn and the report receive it, and passed down typed: a gain file is
read once per command, and an expression gain compiled once."""

import sys

import numpy as np
import pytest

import symilc
import symilc.gain as gain_module
from symilc.cli import main


@pytest.fixture
def coercions(monkeypatch):
    """Counts symilc.gain.as_gain calls, wherever symilc imported it from."""
    calls = []
    original = gain_module.as_gain

    def counted(value, problem, *args, **kwargs):
        calls.append(type(value).__name__)
        return original(value, problem, *args, **kwargs)

    for module in list(sys.modules.values()):
        if getattr(module, "__name__", "").startswith("symilc") and getattr(module, "as_gain", None) is original:
            monkeypatch.setattr(module, "as_gain", counted)
    return calls


def test_verify_coerces_the_gain_once(coercions):
    p = symilc.load_problem("linear_delay").replace(horizon=0.5)
    v = symilc.verify(p, delays=[p.delay], confirm=0, start=0, progress=False, q_filter=20.0)
    assert v.converges is not None and coercions == ["NoneType"]   # the model's gain, coerced at verify's edge


def test_a_gain_file_is_read_once_per_command(coercions, tmp_path, monkeypatch, capsys):
    p = symilc.load_problem("linear_delay")
    path = tmp_path / "gain.json"
    symilc.as_gain(None, p).save(path, p)
    coercions.clear()
    reads = []
    load = symilc.Gain.load.__func__

    def counted_load(cls, *args, **kwargs):
        reads.append(args[0])
        return load(cls, *args, **kwargs)

    monkeypatch.setattr(symilc.Gain, "load", classmethod(counted_load))
    assert main(["verify", "linear_delay", "--gain", str(path), "--delays", "0.05", "--confirm", "0", "-q"]) in (0, 1)
    assert len(reads) == 1 and coercions == ["str"]
    reads.clear()
    coercions.clear()
    assert main(["learn", "linear_delay", "--gain", str(path), "--iterations", "2", "-q"]) in (0, 1)
    assert len(reads) == 1 and coercions == ["str"]
    capsys.readouterr()


def test_a_typed_gain_is_still_checked_below_the_edge():
    p = symilc.load_problem("linear_delay")
    wrong = symilc.Gain.constant(np.zeros((p.plant.n + 1, p.plant.r)), p.horizon)
    with pytest.raises(symilc.SymilcValueError, match="^gain: L is"):
        symilc.PaperLaw(p, wrong)
