"""The public API (``symilc.__all__``): numpydoc sections on every function and on every class a user builds."""

import inspect

import pytest

import symilc

# records symilc returns (their fields are described in their class docstrings), never built by a user
RETURNED = {"SimulationResult", "TrialLinearization", "SynthesisResult", "ILCResult", "SweepResult", "Trial", "Check",
            "Verdict", "Analysis", "Analyses", "StudyResult", "MapVerdict", "Decision"}
PUBLIC = [name for name in symilc.__all__ if not inspect.ismodule(getattr(symilc, name))]


@pytest.mark.parametrize("name", PUBLIC)
def test_public_names_have_numpydoc_sections(name):
    obj = getattr(symilc, name)
    doc = inspect.getdoc(obj) or ""
    assert doc.strip(), name
    if inspect.isclass(obj):
        builder = next(c for c in obj.__mro__ if "__init__" in vars(c))   # the class whose __init__ takes them
        if name not in RETURNED and inspect.signature(obj).parameters:
            assert "Parameters\n----------\n" in inspect.getdoc(builder), name
        return
    if callable(obj):
        if inspect.signature(obj).parameters:
            assert "Parameters\n----------\n" in doc, name
        assert "Returns\n-------\n" in doc, name


def test_every_returned_record_is_public_and_a_class():
    assert RETURNED <= set(PUBLIC) and all(inspect.isclass(getattr(symilc, name)) for name in RETURNED)
