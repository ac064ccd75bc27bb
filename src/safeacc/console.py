"""Progress bars on stderr (rich), the same look for every long command: stress, train, bound,
reproduce, sweep."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


def progress_bar(label: str, *, status: bool = True, console: Console | None = None,
                 disable: bool = False) -> Progress:
    """`label`, a bar, done / total, elapsed, remaining and (if `status`) the task's
    `status` field; on stderr unless another console is given."""
    columns: list[Any] = [TextColumn(f"[bold]{label}[/bold]"), BarColumn(), MofNCompleteColumn(),
                          TimeElapsedColumn(), TimeRemainingColumn()]
    if status:
        columns.append(TextColumn("{task.fields[status]}"))
    return Progress(*columns, console=console or Console(stderr=True), disable=disable)
