"""Pick and ship the multi-seed runs of `multiseed.py` / `safeacc reproduce --seeds 3`: per
controller, once all its seeds have finished, `safeacc.selection.select` over the newest
`--last` policy snapshots on validation episodes of the training scenarios (never the eval
scenarios), by the run's own validation return (the objective it was trained for; collisions
first), then `tools/ship_policy.py` with the command and the pick in the provenance.

    python experiments/learning/ship_multiseed.py /work/runs/rep16 --started-at-commit 7a11d95
        [--controllers rl-ecbf] [--by return] [--last 8] [--dry-run]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import torch

from safeacc.io import atomic_write_json
from safeacc.pretrained import RL_CONTROLLERS
from safeacc.selection import run_candidates, select
from safeacc.training.progress import snapshot_step

ROOT = Path(__file__).resolve().parents[2]
COMMAND = ("safeacc reproduce --profile paper --seeds 3 --out {out} (trained through "
           "python experiments/learning/multiseed.py {out}, the same trials in the order "
           "rl-ecbf, rl-ecbf-eco, rl-reward-shaping, two at a time with one torch thread "
           "each; killed and resumed from checkpoints between sessions)")


def finished(run: Path) -> bool:
    done = run / "done.json"
    return done.is_file() and bool(json.loads(done.read_text()).get("finished"))


def selection(run: Path, last: int, episodes: int, by: str) -> tuple[str, list[dict[str, Any]]]:
    """The pick among the run's newest `last` snapshots and every candidate's validation, from
    RUN/selection.json when it was made with the same settings over the same snapshot files
    (names, sizes and modification times: a snapshot rewritten after a resume is re-scored)."""
    candidates = run_candidates(run, last)
    stamps = [[c.name, c.stat().st_size, c.stat().st_mtime_ns] for c in candidates]
    path = run / "selection.json"
    if path.is_file():
        old = json.loads(path.read_text())
        if ((old.get("by"), old.get("episodes")) == (by, episodes)
                and [r["checkpoint"] for r in old["candidates"]] == [c.name for c in candidates]
                and old.get("files", stamps) == stamps):  # older files: names only
            return str(old["pick"]), list(old["candidates"])
    best, results = select(candidates, episodes, by)
    rows = [r.to_dict() for r in results]
    atomic_write_json(path, {"pick": best.checkpoint.name, "by": by, "episodes": episodes,
                             "candidates": rows, "files": stamps})
    return best.checkpoint.name, rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="the reproduce / multiseed output directory")
    p.add_argument("--controllers", default=",".join(RL_CONTROLLERS))
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--by", choices=("return", "mpg"), default="return")
    p.add_argument("--last", type=int, default=8)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--started-at-commit", required=True, help="git commit the runs started at")
    p.add_argument("--command", default=COMMAND,
                   help="the training command for the provenance ({out} is OUT)")
    p.add_argument("--dry-run", action="store_true", help="select, but do not ship")
    p.add_argument("--only-seed", type=int, default=None, metavar="K",
                   help="only this seed's run (select the seeds in parallel processes with "
                        "--dry-run, then ship them in one process: the selections are reused)")
    a = p.parse_args()
    torch.set_num_threads(1)
    for controller in a.controllers.split(","):
        runs = [a.out / "runs" / f"{controller}_seed{s}" for s in range(a.seeds)]
        missing = [r.name for r in runs if not finished(r)]
        if missing:
            print(f"{controller}: not shipped, unfinished: {', '.join(missing)}")
            continue
        for run in runs if a.only_seed is None else [runs[a.only_seed]]:
            pick, results = selection(run, a.last, a.episodes, a.by)
            table = ", ".join(f"{snapshot_step(Path(r['checkpoint'])) // 1000} k "
                              f"{r['episode_return']:.0f}/{r['mpg']:.2f}/{r['collisions']}"
                              for r in results)
            note = (f"picked by safeacc.selection.select (fewest validation collisions, then "
                    f"the highest validation {a.by}; {a.episodes} episodes per training "
                    f"scenario, seeds 10000..) among the newest {len(results)} policy "
                    f"snapshots, return/MPG/collisions: {table}; not by the eval scenarios")
            print(f"{run.name}: {pick} ({note})", flush=True)
            if not a.dry_run:
                subprocess.run([sys.executable, str(ROOT / "tools" / "ship_policy.py"),
                                str(run), "--controller", controller,
                                "--checkpoint", pick,
                                "--command", a.command.format(out=a.out), "--note", note,
                                "--started-at-commit", a.started_at_commit],
                               check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
