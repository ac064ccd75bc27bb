"""`safeacc reproduce`: the paper's Tables 2 and 3 and Fig. 3, from training runs or the
shipped policies."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from safeacc.cli.types import positive_int
from safeacc.errors import ConfigError
from safeacc.io import check_output_dir

MAX_JOBS = 64  # evaluation processes
MAX_SEEDS = 100  # training runs per RL controller
REPORT_HEADER = "# safeacc reproduce"  # the first line of the README.md it writes


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="the paper's Tables 2 and 3 and Fig. 3, from "
                       "training runs or the shipped policies")
    p.add_argument("--profile", choices=("quick", "paper"), default=None,
                   help="training profile (default paper; not with --pretrained)")
    p.add_argument("--seeds", type=positive_int, default=None, metavar="N",
                   help="seeds per RL controller (default: 3 when training, all shipped "
                   "with --pretrained)")
    p.add_argument("--steps", type=positive_int, default=None, metavar="N",
                   help="env steps per training run (default: the profile's; not with "
                   "--pretrained)")
    p.add_argument("--pretrained", action="store_true",
                   help="evaluate the shipped policies instead of training (about a minute)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="evaluation processes (default: the CPU count, at most 4)")
    p.add_argument("--recompute-bound", action="store_true",
                   help="compute the dp-bound rows again instead of using the shipped results "
                   "(minutes)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from safeacc.reproduce import Reproduction, pretrained_sources, train_sources

    out = check_output_dir(args.out, "--out")
    _check_not_foreign(out)
    show = not args.no_progress
    if args.jobs is not None and args.jobs > MAX_JOBS:  # before any training
        raise ConfigError(f"--jobs must be in 1..{MAX_JOBS}, got {args.jobs}")
    if args.seeds is not None and args.seeds > MAX_SEEDS:
        raise ConfigError(f"--seeds must be in 1..{MAX_SEEDS}, got {args.seeds}")
    if args.pretrained:
        for opt, value in (("--steps", args.steps), ("--profile", args.profile)):
            if value is not None:
                raise ConfigError(f"{opt} sets the training, and --pretrained trains nothing")
        sources = pretrained_sources(args.seeds)
    else:
        sources = train_sources(out, args.profile or "paper", args.seeds or 3, args.steps,
                                show)
    jobs = args.jobs or max(1, min(4, os.cpu_count() or 1))
    rep = Reproduction(out, sources, show_progress=show, jobs=jobs,
                       recompute_bound=args.recompute_bound)
    rep.run()
    text = (out / "README.md").read_text()
    print(text[text.index("## Table 2"):text.index("## Safety while training")].rstrip())
    print(f"wrote {out}/README.md, results.json, training.json and figures "
          f"({rep.stats['evaluated']} units evaluated, {rep.stats['reused']} reused)")
    return 0


def _check_not_foreign(out: Path) -> None:
    """reproduce rewrites README.md and results.json in DIR: refuse a directory whose
    README.md it did not write (`--out .` in a project would replace the project's)."""
    readme = out / "README.md"
    if readme.is_file():
        try:
            first = readme.read_text(errors="replace").split("\n", 1)[0]
        except OSError:
            first = ""
        if not first.startswith(REPORT_HEADER):
            raise ConfigError(f"--out {out}: holds a README.md that safeacc reproduce did not "
                              "write (it would be replaced); choose another directory")
