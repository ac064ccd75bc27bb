"""The sweep's progress table, read from the trials' files (so it works the same for trials on
other machines of a cluster sharing DIR): state, attempts, env steps, latest episode and
validation MPG, violations and collisions while training."""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

from safeacc.sweep.grid import TrialSpec
from safeacc.sweep.trial import DONE_FILE, EVAL_FILE, read_json, target_steps
from safeacc.training.progress import CSV_COLUMNS

COLUMNS = ("trial", "state", "attempts", "env steps", "last ep MPG", "val MPG", "violations",
           "collisions")


def attempts(run: Path) -> int:
    """How many times a process has started the trial (lines of its lock file)."""
    try:
        return len(run.with_name(f".{run.name}.lock").read_text().splitlines())
    except OSError:
        return 0


def last_row(path: Path) -> dict[str, str] | None:
    """The last complete row of a progress.csv, read from its tail only."""
    try:
        with open(path, newline="") as fh:
            lines = deque(fh, maxlen=3)
    except OSError:
        return None
    for line in reversed(lines):
        cells = line.rstrip("\n").split(",")
        if len(cells) == len(CSV_COLUMNS) and line.endswith("\n") and cells[0] != "step":
            return dict(zip(CSV_COLUMNS, cells, strict=True))
    return None


def trial_status(spec: TrialSpec, run: Path, failed: str | None = None) -> dict[str, Any]:
    """One row of the table, from the trial's files (and `failed`: the driver's error)."""
    row = last_row(run / "progress.csv")
    done, ev = read_json(run / DONE_FILE), read_json(run / EVAL_FILE)
    if failed:
        state = "failed"
    elif ev is not None and done is not None and ev.get("env_steps") == done.get("env_steps"):
        state = "done"
    elif done is not None and int(done.get("env_steps") or 0) >= target_steps(spec):
        state = "evaluating"
    elif row is not None or (run / "config.json").exists():
        state = "training"
    else:
        state = "pending"
    steps: Any = done.get("env_steps") if done else (row["step"] if row else 0)
    val = ev["final"]["mpg"] if ev and "final" in ev else None
    return {"trial": spec.name, "state": state, "attempts": attempts(run),
            "env steps": f"{int(steps):,}/{target_steps(spec):,}",
            "last ep MPG": f"{float(row['mpg']):.2f}" if row else "-",
            "val MPG": f"{val:.2f}" if val is not None else "-",
            "violations": row["total_violations"] if row else "-",
            "collisions": row["total_collisions"] if row else "-"}


def render_text(rows: list[dict[str, Any]]) -> str:
    """The table as plain text (logs, non-terminals)."""
    widths = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in COLUMNS}
    lines = ["  ".join(c.ljust(widths[c]) for c in COLUMNS)]
    lines += ["  ".join(str(r[c]).ljust(widths[c]) for c in COLUMNS) for r in rows]
    return "\n".join(lines)


def render_rich(rows: list[dict[str, Any]]) -> Any:
    """The table as a rich Table (a live display on a terminal)."""
    from rich.table import Table

    table = Table(title="safeacc sweep")
    for c in COLUMNS:
        table.add_column(c, justify="left" if c in ("trial", "state") else "right")
    for r in rows:
        table.add_row(*(str(r[c]) for c in COLUMNS))
    return table
