"""How long `safeacc reproduce --pretrained` takes, and where: per evaluation unit, and the
whole run with 1 process (the baseline) and with N processes, measured in the same run.

    python benchmarks/bench_reproduce.py [--jobs 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from safeacc.reproduce import Reproduction, evaluate_unit, pretrained_sources


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args()
    sources = pretrained_sources(None)
    units = Reproduction(Path("."), sources).units()

    table = Table(title="reproduce --pretrained: evaluation units (1 process)")
    for col in ("unit", "masses", "agent steps", "wall s", "agent steps/s"):
        table.add_column(col, justify="right")
    for u in units:
        t0 = time.perf_counter()
        summaries, _ = evaluate_unit(u)
        dt = time.perf_counter() - t0
        steps = sum(s["agent_steps"] for s in summaries)
        table.add_row(u.key, str(len(u.masses)), str(steps), f"{dt:.1f}", f"{steps / dt:,.0f}")
    Console().print(table)

    whole = Table(title="reproduce --pretrained: whole run, nothing cached")
    for col in ("processes", "wall s", "speed-up vs 1"):
        whole.add_column(col, justify="right")
    base = None
    for jobs in (1, args.jobs):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            Reproduction(Path(tmp), sources, show_progress=False, jobs=jobs).run()
            dt = time.perf_counter() - t0
        base = base or dt
        whole.add_row(str(jobs), f"{dt:.1f}", f"{base / dt:.2f}x")
    Console().print(whole)


if __name__ == "__main__":
    main()
