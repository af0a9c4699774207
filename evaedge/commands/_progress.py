"""The commands' progress bar: one transient rich bar on stderr, drawn only on a terminal."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


class ProgressBar:
    """What `progress_bar` yields: `set(done, note)` or `advance(step)` in the bar's own unit."""

    def __init__(self, bar, task, total: float | None):
        self._bar, self._task, self.total = bar, task, total

    def set(self, done: float, note: str = "") -> None:
        done = done if self.total is None else min(done, self.total)
        self._bar.update(self._task, completed=done, note=note)

    def set_total(self, total: float) -> None:
        """For a total known only once the work has started."""
        self.total = total
        self._bar.update(self._task, total=total)

    def advance(self, step: float) -> None:
        self._bar.advance(self._task, step)


@contextlib.contextmanager
def progress_bar(label: str, total: float | None, *, unit: str | None = None,
                 note: bool = False) -> Iterator[ProgressBar]:
    """A bar `label [####  ] 42% ETA`; with `unit`, counts `done/total unit` instead of a
    percentage; with `note`, a free text after the bar (e.g. the real-time factor); total None:
    a bar without an end (a live stream)."""
    # lazy: rich would slow every CLI start; only a command that draws a bar loads it
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TaskProgressColumn,
                               TextColumn, TimeRemainingColumn)

    columns = [TextColumn(label), BarColumn()]
    columns += [MofNCompleteColumn(), TextColumn(unit)] if unit else [TaskProgressColumn()]
    columns += [TextColumn("{task.fields[note]}")] if note else []
    console = Console(stderr=True)
    with Progress(*columns, TimeRemainingColumn(), console=console, transient=True,
                  disable=not console.is_terminal) as bar:
        yield ProgressBar(bar, bar.add_task(label, total=total, note=""), total)
