"""Start a new training run from a checkpoint of another, with changed hyperparameters.

`safeacc train --resume` refuses config changes that alter what is learned; this is the
deliberate way to make one (e.g. a smaller actor lr to fine-tune a policy): it copies one
checkpoint of SRC_RUN, its config.json and progress.csv into a new DST_RUN with the given
HMPO config keys changed (the optimisers' learning rates follow actor_lr / critic_lr), then
`safeacc train --resume --out DST_RUN --steps N` continues it. Run:

    python scripts/fork_run.py SRC_RUN/checkpoint_000900032.pt DST_RUN actor_lr=3e-5 [...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from safeacc.agents.hmpo import HMPOConfig, load_checkpoint, parse_override, save_checkpoint
from safeacc.errors import CheckpointError, ConfigError
from safeacc.io import atomic_write_text
from safeacc.train import progress_csv, progress_until


def fork(src: Path, dst: Path, changes: dict[str, object]) -> Path:
    """Write DST/<src name> (the checkpoint with `changes` applied), config.json and the
    progress log up to the checkpoint's step; return the new checkpoint's path."""
    if dst.exists() and any(dst.iterdir()):
        raise ConfigError(f"{dst} exists and is not empty")
    data = load_checkpoint(src)
    config = HMPOConfig.from_dict(dict(data["config"])).replace(**changes).to_dict()
    data["config"] = config
    for opt, key in (("actor_opt", "actor_lr"), ("critic_opt", "critic_lr")):
        for group in data["learner"][opt]["param_groups"]:
            group["lr"] = config[key]
    dst.mkdir(parents=True, exist_ok=True)
    saved = json.loads((src.parent / "config.json").read_text())
    saved["agent"] = config
    atomic_write_text(dst / "config.json", json.dumps(saved, indent=2) + "\n")
    step = int(data["trainer"]["env_steps"])
    atomic_write_text(dst / "progress.csv",
                      progress_csv(progress_until(src.parent / "progress.csv", step)))
    save_checkpoint(dst / src.name, {k: v for k, v in data.items()
                                     if k not in ("format", "version")})
    return dst / src.name


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", type=Path, help="a checkpoint_<step>.pt of a safeacc train run")
    p.add_argument("dst", type=Path, help="the new run directory")
    p.add_argument("changes", nargs="*", metavar="KEY=VALUE", help="HMPO config changes")
    args = p.parse_args()
    try:
        path = fork(args.checkpoint, args.dst, dict(parse_override(t) for t in args.changes))
    except (CheckpointError, ConfigError, OSError) as exc:
        sys.exit(f"fork_run: {exc}")
    print(f"forked {path} ({', '.join(args.changes) or 'no changes'}); continue with "
          f"safeacc train --resume --out {args.dst} --steps N")
    return 0


if __name__ == "__main__":
    sys.exit(main())
