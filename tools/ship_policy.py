"""Ship a trained policy inside the package (src/safeacc/data/checkpoints), with provenance.

Extracts the actor of one checkpoint (or its policy snapshot) of a `safeacc train` run into
`<controller>_seed<S>.pt` (the format of a run's policy.pt, loadable with weights_only=True),
copies the run's training log up to that checkpoint, and records command, seed, commit, date
and training totals in manifest.json and PROVENANCE.md. Run:

    python tools/ship_policy.py RUN_DIR --controller rl-ecbf --command "safeacc train ..."
        [--checkpoint checkpoint_000900032.pt] [--started-at-commit SHA] [--note TEXT]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

from safeacc.agents.checkpoint import load_checkpoint, save_checkpoint
from safeacc.io import atomic_write_json, atomic_write_text
from safeacc.pretrained import MANIFEST_FORMAT, RL_CONTROLLERS, sha256_of
from safeacc.training.progress import (
    POLICIES_DIR,
    list_checkpoints,
    list_policies,
    progress_csv,
    progress_until,
)

DEST = Path(__file__).resolve().parents[1] / "src" / "safeacc" / "data" / "checkpoints"


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True, cwd=DEST).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def truncated_log(progress: Path, max_step: int) -> tuple[str, dict[str, int]]:
    """The run's progress.csv up to `max_step`, and its violation/collision totals."""
    rows = progress_until(progress, max_step)
    totals = {k: sum(int(r[k]) for r in rows) for k in ("violations", "collisions",
                                                         "interventions")}
    return progress_csv(rows), {"episodes": len(rows), **totals}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a safeacc train output directory")
    p.add_argument("--controller", required=True, choices=sorted(RL_CONTROLLERS))
    p.add_argument("--checkpoint", help="checkpoint or policy snapshot file name in RUN or "
                   "RUN/policies (default: the newest)")
    p.add_argument("--command", required=True, help="the exact command that trained the run")
    p.add_argument("--started-at-commit", default=None, help="git commit the run started at")
    p.add_argument("--note", default="", help="anything a user should know about this policy")
    args = p.parse_args()

    if args.checkpoint:
        path = next((d / args.checkpoint for d in (args.run, args.run / POLICIES_DIR)
                     if (d / args.checkpoint).is_file()), None)
    else:
        path = next(reversed(list_policies(args.run) or list_checkpoints(args.run)), None)
    if path is None:
        sys.exit(f"ship_policy: no checkpoint {args.checkpoint or ''} in {args.run}")
    data = load_checkpoint(path)
    run = dict(data["run"])
    if RL_CONTROLLERS[args.controller] != run["safety"]:
        sys.exit(f"ship_policy: {path} was trained with --safety {run['safety']}, not "
                 f"{RL_CONTROLLERS[args.controller]}")
    tr = data["trainer"]
    env_steps = int(tr["env_steps"])
    name = f"{args.controller}_seed{run['seed']}"
    DEST.mkdir(parents=True, exist_ok=True)
    settings = {k: data[k] for k in ("agent", "loop", "env", "config") if k in data}
    save_checkpoint(DEST / f"{name}.pt", {
        **settings, "run": run,
        "learner": {"obs_dim": data["learner"]["obs_dim"], "steps": data["learner"]["steps"],
                    "actor": data["learner"]["actor"]},
        "trainer": {"env_steps": env_steps}})
    log, totals = truncated_log(args.run / "progress.csv", env_steps)
    if "wall_time_s" not in tr:  # a policy snapshot copied from an older trainer's policy.pt:
        rows = progress_until(args.run / "progress.csv", env_steps)  # its last episode's clock
        if not rows:
            sys.exit(f"ship_policy: {path} has no wall time and no episode logged before it")
        tr = {**tr, "wall_time_s": float(rows[-1]["wall_time_s"])}
    atomic_write_text(DEST / f"{name}.progress.csv", log)

    manifest_path = DEST / "manifest.json"
    manifest = (json.loads(manifest_path.read_text()) if manifest_path.is_file()
                else {"format": MANIFEST_FORMAT, "version": 1, "policies": []})
    entry = {
        "controller": args.controller, "seed": int(run["seed"]), "file": f"{name}.pt",
        "sha256": sha256_of(DEST / f"{name}.pt"), "progress": f"{name}.progress.csv",
        "command": args.command, "source_checkpoint": path.name, "env_steps": env_steps,
        "learner_updates": int(data["learner"]["steps"]),
        "wall_time_s": round(float(tr["wall_time_s"]), 1),
        "training": totals, "profile": run["profile"], "scenarios": run["scenarios"],
        "git_commit_started": args.started_at_commit or git_commit(),
        "git_commit_shipped": git_commit(),
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d"), "note": args.note,
    }
    manifest["policies"] = [e for e in manifest["policies"]
                            if (e["controller"], e["seed"]) != (entry["controller"],
                                                                entry["seed"])] + [entry]
    atomic_write_json(manifest_path, manifest)
    atomic_write_text(DEST / "PROVENANCE.md", provenance(manifest["policies"]))
    print(f"shipped {name}.pt ({env_steps} env steps, training violations "
          f"{totals['violations']}, collisions {totals['collisions']})")
    return 0


def provenance(entries: list[dict]) -> str:
    lines = ["# Shipped policies", "",
             "Actor-only HMPO policies made by this project's own `safeacc train` (written by",
             "`tools/ship_policy.py`; `manifest.json` holds the same with sha256 sums). They",
             "are the defaults of `safeacc evaluate --controller rl-ecbf | rl-reward-shaping`",
             "and what `safeacc reproduce --pretrained` evaluates. The commands below are as "
             "they were",
             "run: `scripts/` has since been split (`scripts/fork_run.py` is now "
             "`tools/fork_run.py`,",
             "`scripts/select_checkpoint.py` the command `safeacc select`).", ""]
    for e in sorted(entries, key=lambda e: (e["controller"], e["seed"])):
        t = e["training"]
        lines += [f"## {e['file']}", "",
                  f"- command: `{e['command']}`",
                  f"- seed {e['seed']}, profile {e['profile']}, training scenarios "
                  f"{', '.join(e['scenarios'])}",
                  f"- from {e['source_checkpoint']}: {e['env_steps']} env steps, "
                  f"{e['learner_updates']} learner updates, {e['wall_time_s'] / 60:.0f} min "
                  "of training on a 2-core CPU machine",
                  f"- training log ({e['progress']}): {t['episodes']} episodes, "
                  f"{t['violations']} violations, {t['collisions']} collisions, "
                  f"{t['interventions']} filter interventions",
                  f"- git commit: started at {e['git_commit_started']}, shipped at "
                  f"{e['git_commit_shipped']}; date {e['date']}"]
        if e.get("note"):
            lines.append(f"- note: {e['note']}")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
