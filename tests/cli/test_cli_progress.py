"""The CLI's Progress bar as a context manager: it clears its line when the block ends, also on an exception."""

from __future__ import annotations

import pytest

from mdpdsl.cli.common import Progress

CLEAR = "\r" + " " * 100 + "\r"


class _Stderr:
    """What the test wrote to stderr so far (pytest's capsys, accumulated)."""

    def __init__(self, capsys):
        self.capsys = capsys
        self.text = ""

    def getvalue(self) -> str:
        self.text += self.capsys.readouterr().err
        return self.text


@pytest.fixture()
def stderr(capsys):
    return _Stderr(capsys)


def test_draws_then_clears_at_the_end_of_the_block(stderr):
    with Progress("solving", enabled=True) as progress:
        progress(5, 10, "half")
        assert "solving [" in stderr.getvalue() and " 50.0% " in stderr.getvalue()
        assert not stderr.getvalue().endswith(CLEAR)
    assert stderr.getvalue().endswith(CLEAR)


def test_clears_when_the_block_raises_and_lets_the_exception_through(stderr):
    with pytest.raises(ValueError, match="bad state"):
        with Progress("compiling", enabled=True) as progress:
            progress(1, 4)
            raise ValueError("bad state")
    assert stderr.getvalue().endswith(CLEAR)
    assert not progress.drawn


def test_clears_on_keyboard_interrupt(stderr):
    with pytest.raises(KeyboardInterrupt):
        with Progress("study", enabled=True) as progress:
            progress(3)
            raise KeyboardInterrupt
    assert stderr.getvalue().endswith(CLEAR)


def test_close_is_idempotent_and_an_undrawn_bar_writes_nothing(stderr):
    with Progress("idle", enabled=True):
        pass
    assert stderr.getvalue() == ""  # nothing drawn, nothing to clear
    bar = Progress("once", enabled=True)
    bar(1, 2)
    bar.close()
    bar.close()
    assert stderr.getvalue().count(CLEAR) == 1


def test_disabled_bar_never_writes(stderr):
    with pytest.raises(RuntimeError):
        with Progress("quiet", enabled=False) as progress:
            progress(1, 2)
            raise RuntimeError("boom")
    assert stderr.getvalue() == ""


def test_not_a_terminal_means_disabled(stderr):
    assert Progress("pipe").enabled is False  # captured stderr is not a terminal
