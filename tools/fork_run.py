"""Start a new training run from a checkpoint of another, with changed hyperparameters.

`safeacc train --resume` refuses config changes that alter what is learned; this is the
deliberate way to make one (e.g. a smaller actor lr to fine-tune a policy): it copies one
checkpoint of SRC_RUN, its config.json and progress.csv into a new DST_RUN with the given
agent or loop settings changed (the optimisers' learning rates follow actor_lr / critic_lr),
then `safeacc train --resume --out DST_RUN --steps N` continues it. Run:

    python tools/fork_run.py SRC_RUN/checkpoint_000900032.pt DST_RUN actor_lr=3e-5 [...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from safeacc.agents.checkpoint import load_checkpoint, save_checkpoint
from safeacc.agents.config import HMPOConfig
from safeacc.errors import CheckpointError, ConfigError
from safeacc.io import atomic_write_json, atomic_write_text
from safeacc.settings import parse_override
from safeacc.training.config import LoopConfig
from safeacc.training.progress import progress_csv, progress_until


def fork(src: Path, dst: Path, changes: list[str]) -> Path:
    """Write DST/<src name> (the checkpoint with the `key=value` changes applied),
    config.json and the progress log up to the checkpoint's step; return the new path."""
    if dst.exists() and any(dst.iterdir()):
        raise ConfigError(f"{dst} exists and is not empty")
    data = load_checkpoint(src)
    if "agent" not in data:
        raise CheckpointError(f"{src}: a checkpoint of an older layout (no agent block)")
    new = {"agent": dict(data["agent"]), "loop": dict(data["loop"])}
    for text in changes:
        cls, key, value = parse_override(text, (HMPOConfig, LoopConfig))
        new["agent" if cls is HMPOConfig else "loop"][key] = value
    agent = HMPOConfig.from_dict(new["agent"]).to_dict()
    loop = LoopConfig.from_dict(new["loop"]).to_dict()
    data["agent"], data["loop"] = agent, loop
    for opt, key in (("actor_opt", "actor_lr"), ("critic_opt", "critic_lr")):
        for group in data["learner"][opt]["param_groups"]:
            group["lr"] = agent[key]
    dst.mkdir(parents=True, exist_ok=True)
    saved = json.loads((src.parent / "config.json").read_text())
    saved["agent"], saved["loop"] = agent, loop
    atomic_write_json(dst / "config.json", saved, indent=2)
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
    p.add_argument("changes", nargs="*", metavar="KEY=VALUE", help="agent or loop changes")
    args = p.parse_args()
    try:
        path = fork(args.checkpoint, args.dst, args.changes)
    except (CheckpointError, ConfigError, OSError) as exc:
        sys.exit(f"fork_run: {exc}")
    print(f"forked {path} ({', '.join(args.changes) or 'no changes'}); continue with "
          f"safeacc train --resume --out {args.dst} --steps N")
    return 0


if __name__ == "__main__":
    sys.exit(main())
