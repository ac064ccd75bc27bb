"""`safeacc reproduce`: the paper's Tables 2 and 3 and Fig. 3, from training runs or the
shipped policies."""

from __future__ import annotations

import argparse
import os

from safeacc.cli.types import positive_int
from safeacc.errors import ConfigError
from safeacc.io import check_output_dir

MAX_JOBS = 64  # evaluation processes


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="the paper's Tables 2 and 3 and Fig. 3, from "
                       "training runs or the shipped policies")
    p.add_argument("--profile", choices=("quick", "paper"), default="paper",
                   help="training profile (ignored with --pretrained; default paper)")
    p.add_argument("--seeds", type=positive_int, default=None, metavar="N",
                   help="seeds per RL controller (default: 3 when training, all shipped "
                   "with --pretrained)")
    p.add_argument("--steps", type=positive_int, default=None, metavar="N",
                   help="env steps per training run (default: the profile's)")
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
    show = not args.no_progress
    if args.jobs is not None and args.jobs > MAX_JOBS:  # before any training
        raise ConfigError(f"--jobs must be in 1..{MAX_JOBS}, got {args.jobs}")
    if args.pretrained:
        sources = pretrained_sources(args.seeds)
    else:
        sources = train_sources(out, args.profile, args.seeds or 3, args.steps, show)
    jobs = args.jobs or max(1, min(4, os.cpu_count() or 1))
    rep = Reproduction(out, sources, show_progress=show, jobs=jobs,
                       recompute_bound=args.recompute_bound)
    rep.run()
    text = (out / "README.md").read_text()
    print(text[text.index("## Table 2"):text.index("## Safety while training")].rstrip())
    print(f"wrote {out}/README.md, results.json, training.json and figures "
          f"({rep.stats['evaluated']} units evaluated, {rep.stats['reused']} reused)")
    return 0
