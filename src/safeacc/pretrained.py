"""Shipped policies (`safeacc/data/checkpoints`): actor-only files made by `safeacc train`, each
with a manifest entry saying how it was made (command, seed, commit, date, training log).

They are the defaults of `safeacc evaluate --controller rl-ecbf | rl-ecbf-eco |
rl-reward-shaping` and what
`safeacc reproduce --pretrained` evaluates. The repository's `tools/ship_policy.py` adds one.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from safeacc.errors import CheckpointError, ConfigError

MANIFEST_FORMAT = "safeacc-shipped-policies"
# the RL controllers of Table 2 -> the training safety mode that makes them (the paper's two,
# and the ECBF agent trained on the eco reward)
RL_CONTROLLERS = {"rl-ecbf": "ecbf", "rl-reward-shaping": "reward-shaping", "rl-ecbf-eco": "ecbf"}
# ... and the reward variant it is trained on
RL_REWARDS = {"rl-ecbf": "paper", "rl-reward-shaping": "shaping", "rl-ecbf-eco": "eco"}
# ... and who shifts when it is not the agent (docs/reproduce.md: the eco row drives through the
# economy gearbox; the paper's two rows choose their gears themselves, as in the paper)
RL_SHIFTS = {"rl-ecbf-eco": "economy"}
# ... and its torque action map when not the truck map, and its gear dwell [s] when it has one
# (docs/reproduce.md: the paper's two rows drive a residual on the PID's headway law whose
# downshifts wait 10 s after an upshift, each recipe chosen on validation)
RL_ACTION_MAPS = {"rl-ecbf": "headway", "rl-reward-shaping": "headway"}
RL_GEAR_DWELL_S = {"rl-ecbf": 10.0, "rl-reward-shaping": 10.0}


def checkpoint_dir() -> Path:
    """Folder of the shipped policies inside the installed package."""
    return Path(str(resources.files("safeacc") / "data" / "checkpoints"))


@dataclass(frozen=True)
class ShippedPolicy:
    """One manifest entry: the policy file, its training log and provenance."""

    controller: str
    seed: int
    path: Path
    progress: Path | None
    sha256: str
    info: dict[str, Any]

    def verify(self) -> None:
        """Refuse a file whose content is not the one the manifest records."""
        if not self.path.is_file():
            raise CheckpointError(f"shipped policy {self.path.name} is missing from "
                                  f"{self.path.parent}")
        if sha256_of(self.path) != self.sha256:
            raise CheckpointError(f"shipped policy {self.path.name} does not match its "
                                  "manifest sha256 (modified or corrupted)")


def sha256_of(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest(folder: Path | None = None) -> list[ShippedPolicy]:
    """All shipped policies, ordered by controller then seed (empty if none are shipped)."""
    folder = folder or checkpoint_dir()
    path = folder / "manifest.json"
    if not path.is_file():
        return []
    try:
        data = json.loads(path.read_text())
        if data.get("format") != MANIFEST_FORMAT:
            raise ValueError("not a safeacc manifest")
        out = [ShippedPolicy(controller=str(e["controller"]), seed=int(e["seed"]),
                             path=folder / str(e["file"]),
                             progress=folder / e["progress"] if e.get("progress") else None,
                             sha256=str(e["sha256"]), info=dict(e))
               for e in data["policies"]]
    except (ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"{path}: unreadable manifest ({exc})") from None
    return sorted(out, key=lambda p: (p.controller, p.seed))


def shipped_policies(controller: str, folder: Path | None = None) -> list[ShippedPolicy]:
    """The shipped policies of one controller (`rl-ecbf` or `rl-reward-shaping`)."""
    if controller not in RL_CONTROLLERS:
        raise ConfigError(f"no shipped policies for '{controller}' (known: "
                          f"{', '.join(RL_CONTROLLERS)})")
    return [p for p in read_manifest(folder) if p.controller == controller]


def default_checkpoint(controller: str) -> Path:
    """The policy `evaluate --controller rl-ecbf|rl-reward-shaping` uses without --checkpoint:
    the shipped one with the lowest seed."""
    found = shipped_policies(controller)
    if not found:
        raise ConfigError(f"no shipped policy for '{controller}' in this install; give "
                          "--checkpoint PATH")
    found[0].verify()
    return found[0].path
