"""Progress of a calibration on the terminal (rich): phase, segment k of N, samples, rig time left."""

from __future__ import annotations

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn


class ConsoleProgress:
    """Callable that takes the session's progress events; a no-op when disabled (--quiet, --json)."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self._progress: Progress | None = None
        self._task = None

    def __enter__(self) -> ConsoleProgress:
        if self.enabled:
            self._progress = Progress(
                TextColumn("[bold]{task.fields[phase]:<16}"),
                BarColumn(),
                TextColumn("segment {task.completed:.0f}/{task.total:.0f}"),
                TextColumn("{task.fields[samples]} samples"),
                TextColumn("rig time left {task.fields[left]:>6.1f} s"),
                TimeElapsedColumn(),
                transient=False,
            )
            self._progress.start()
            self._task = self._progress.add_task("calibrate", total=1, phase="connect", samples=0, left=0.0)
        return self

    def __exit__(self, *exc) -> None:
        if self._progress is not None:
            self._progress.stop()

    def __call__(self, event: dict) -> None:
        if self._progress is None:
            return
        self._progress.update(
            self._task,
            total=max(int(event.get("segments", 1)), 1),
            completed=int(event.get("segment", 0)),
            phase=str(event.get("phase", "")),
            samples=int(event.get("samples", 0)),
            left=float(event.get("rig_time_left", 0.0)),
        )
