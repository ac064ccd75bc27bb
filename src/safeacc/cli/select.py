"""`safeacc select`: pick a run's checkpoint on validation episodes of its training scenarios."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from safeacc.cli.types import positive_int
from safeacc.io import atomic_write_json, check_output_file


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("select", help="pick a training run's checkpoint on validation episodes "
                       "of its own training scenarios (seeds training never draws)")
    p.add_argument("run", type=Path, help="a safeacc train output directory")
    p.add_argument("--last", type=positive_int, default=8,
                   help="consider the newest N checkpoints (default 8; every checkpoint's "
                   "policy is kept in RUN/policies, older runs: the kept full checkpoints)")
    p.add_argument("--episodes", type=positive_int, default=3,
                   help="validation episodes per training scenario (default 3)")
    p.add_argument("--by", choices=("mpg", "return"), default="mpg",
                   help="after the fewest collisions, the highest mean MPG (default) or return")
    p.add_argument("--json", metavar="OUT.json", help="write every candidate's validation")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import torch

    from safeacc.selection import VALIDATION_SEED, run_candidates, select

    if args.json is not None:
        check_output_file(args.json, "--json")
    torch.set_num_threads(1)
    candidates = run_candidates(args.run, args.last)
    _warn_if_validated_on_eval(args.run)
    print(f"validation: {args.episodes} episodes per training scenario (seeds "
          f"{VALIDATION_SEED}..) of {args.run}")
    print(f"{'checkpoint':26s} {'MPG':>6s} {'return':>8s} {'gap m':>6s} {'violations':>10s} "
          f"{'collisions':>10s}")
    best, results = select(candidates, args.episodes, args.by, on_result=lambda r: print(
        f"{r.checkpoint.name:26s} {r.mpg:6.2f} {r.episode_return:8.1f} "
        f"{_gap(r.mean_inrange_gap_m)} {r.violations:10d} {r.collisions:10d}", flush=True),
        on_skip=lambda path, why: print(f"{path.name:26s} skipped: {why}", flush=True))
    print(f"pick: {best.checkpoint.name} ({best.checkpoint}: give it to evaluate --checkpoint)")
    if args.json is not None:
        atomic_write_json(args.json, {"pick": best.checkpoint.name,
                                      "pick_path": str(best.checkpoint), "by": args.by,
                                      "episodes": args.episodes,
                                      "candidates": [r.to_dict() for r in results]})
    return 0


def _gap(gap_m: float) -> str:
    """The mean in-range gap, or n/a when the lead was never in range (NaN)."""
    return f"{gap_m:6.1f}" if math.isfinite(gap_m) else f"{'n/a':>6s}"


def _warn_if_validated_on_eval(run: Path) -> None:
    """Validation drives the run's training scenarios: when a run was trained on an evaluation
    scenario (allowed, with a warning, by `safeacc train`), its pick is made on the episodes
    Tables 2-3 evaluate on, and says nothing about held-out performance; say so."""
    try:
        scenarios = json.loads((run / "config.json").read_text())["run"]["scenarios"]
    except (OSError, ValueError, KeyError, TypeError):
        return  # an older run or an unreadable record: nothing to say
    held = [s for s in scenarios if isinstance(s, str) and s.endswith("-eval")]
    if held:
        print(f"safeacc select: warning: {run} was trained on {', '.join(held)}, an evaluation "
              "scenario: this validation runs on the episodes Tables 2-3 evaluate on",
              file=sys.stderr)
