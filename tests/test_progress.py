"""The commands' one progress bar (commands/_progress.py): drawn on a terminal, silent in a pipe."""

from evaedge.commands._progress import progress_bar


def _draw(monkeypatch, capsys, terminal: bool) -> str:
    for name in ("FORCE_COLOR", "TTY_COMPATIBLE", "NO_COLOR"):
        monkeypatch.delenv(name, raising=False)
    if terminal:
        monkeypatch.setenv("FORCE_COLOR", "1")  # rich then treats stderr as a terminal
    with progress_bar("synth", 10, unit="windows") as bar:
        bar.set(3)
    with progress_bar("run", 100, note=True) as bar:
        bar.set(250, "2.00x real time")  # past the end: capped at the total
    with progress_bar("convert", 200) as bar:
        bar.advance(60)
    captured = capsys.readouterr()
    assert captured.out == ""
    return captured.err


def test_bar_shows_counts_notes_and_percentages_on_a_terminal(monkeypatch, capsys):
    err = _draw(monkeypatch, capsys, terminal=True)
    assert "3/10" in err and "windows" in err
    assert "100%" in err and "2.00x real time" in err
    assert "30%" in err


def test_bar_is_silent_when_stderr_is_not_a_terminal(monkeypatch, capsys):
    assert _draw(monkeypatch, capsys, terminal=False) == ""
