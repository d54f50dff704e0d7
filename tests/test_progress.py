"""The progress bar: on stderr, hidden when stderr is not a terminal unless asked for."""

import io
import sys

import symilc
from symilc.progress import progress_bar


def test_bar_follows_the_terminal(monkeypatch):
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    for stream, shown in ((io.StringIO(), False), (Terminal(), True)):
        monkeypatch.setattr(sys, "stderr", stream)
        bar = progress_bar(4, "work")
        for _ in range(4):
            bar.update()
        bar.close()
        assert ("work:" in stream.getvalue() and "/4" in stream.getvalue()) is shown
    monkeypatch.setattr(sys, "stderr", Terminal())
    assert progress_bar(1, "off", enabled=False).disable


def test_learn_shows_a_bar_only_when_asked(capsys):
    problem = symilc.load_problem("linear_delay")
    symilc.learn(problem, "d", iterations=3, progress=False)
    assert capsys.readouterr().err == ""
    symilc.learn(problem, "d", iterations=3)  # pytest's stderr is not a terminal
    assert capsys.readouterr().err == ""
    symilc.learn(problem, "d", iterations=3, progress=True)
    err = capsys.readouterr().err
    assert "learn:" in err and "/3" in err
