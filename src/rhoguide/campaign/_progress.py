"""The campaign progress bar (rich, on stderr): cases done of the campaign and their rate."""

from __future__ import annotations

__all__ = ["Progress"]


class Progress:
    """A rich progress bar of ``total_cases`` (``done_cases`` already done), or nothing when
    not ``enabled``; ``advance(n)`` after each chunk."""

    def __init__(self, total_cases: int, done_cases: int, enabled: bool) -> None:
        self._p = None
        if enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as RichProgress

            self._p = RichProgress(
                TextColumn("[bold]campaign"), BarColumn(), MofNCompleteColumn(),
                TextColumn("cases"), TextColumn("{task.fields[rate]}"),
                TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                console=Console(stderr=True), transient=False,
            )
            self._task = self._p.add_task("cases", total=total_cases, completed=done_cases,
                                          rate="")
            self._start_done = done_cases
            import time

            self._t0 = time.perf_counter()

    def __enter__(self) -> Progress:
        if self._p is not None:
            self._p.start()
        return self

    def advance(self, n: int) -> None:
        if self._p is None:
            return
        import time

        self._p.advance(self._task, n)
        done = self._p.tasks[0].completed - self._start_done
        dt = time.perf_counter() - self._t0
        self._p.update(self._task, rate=f"{done / dt:.1f} cases/s" if dt > 0 else "")

    def __exit__(self, *exc: object) -> None:
        if self._p is not None:
            self._p.stop()
