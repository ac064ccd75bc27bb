"""Checkpoint contents are validated on load (issue 15, item 4): a wrong-shape actor, an obs_dim
that does not match the env, a non-integer obs_dim, a tensor where a dict belongs, non-finite
weights: each is one CheckpointError line naming the file, before any action is taken."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.policy import load_controller
from safeacc.errors import CheckpointError
from safeacc.evaluate import make_controller, make_env
from safeacc.pretrained import default_checkpoint

SHIPPED = default_checkpoint("rl-ecbf")


def _set(*keys: str, value: Any) -> Callable[[dict], None]:
    def edit(d: dict) -> None:
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value
    return edit


def _resize_actor(d: dict) -> None:
    actor = d["learner"]["actor"]
    name = next(k for k, v in actor.items() if v.ndim == 2)
    actor[name] = torch.zeros(actor[name].shape[0], actor[name].shape[1] + 2)


def _nan_weight(d: dict) -> None:
    actor = d["learner"]["actor"]
    name = next(iter(actor))
    actor[name] = torch.full_like(actor[name], float("nan"))


def _wider_obs(d: dict) -> None:
    """A consistent actor for 10 observations (the env gives 8)."""
    actor = d["learner"]["actor"]
    first = next(k for k, v in actor.items() if v.ndim == 2)
    actor[first] = torch.zeros(actor[first].shape[0], 10)
    d["learner"]["obs_dim"] = 10


CASES = {
    "wrong-shape actor": (_resize_actor, "does not fit"),
    "obs_dim 8.5": (_set("learner", "obs_dim", value=8.5), "obs_dim must be an integer"),
    "obs_dim '8'": (_set("learner", "obs_dim", value="8"), "obs_dim must be an integer"),
    "obs_dim 0": (_set("learner", "obs_dim", value=0), "obs_dim must be an integer"),
    "obs_dim True": (_set("learner", "obs_dim", value=True), "obs_dim must be an integer"),
    "obs_dim tensor": (_set("learner", "obs_dim", value=torch.tensor(8)), "obs_dim"),
    "obs_dim missing": (lambda d: d["learner"].pop("obs_dim"), "obs_dim"),
    "learner a tensor": (_set("learner", value=torch.zeros(3)), "'learner' is a Tensor"),
    "agent a tensor": (_set("agent", value=torch.zeros(3)), "'agent' is a Tensor"),
    "actor a tensor": (_set("learner", "actor", value=torch.zeros(3)), "no actor state dict"),
    "actor entry a list": (_set("learner", "actor", "x", value=[1, 2]), "not tensors"),
    "actor missing": (lambda d: d["learner"].pop("actor"), "no actor state dict"),
    "hidden sizes text": (lambda d: d["agent" if "agent" in d else "config"].update(
        hidden_sizes="big"), "agent config"),
    "non-finite weights": (_nan_weight, "non-finite weights"),
    "policy for 10 observations": (_wider_obs, "takes 10 observations, the env gives 8"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_checkpoint_is_one_line(case: str, tmp_path: Path) -> None:
    edit, match = CASES[case]
    data = torch.load(SHIPPED, weights_only=True)
    edit(data)
    path = tmp_path / "bad.pt"
    torch.save(data, path)
    env = make_env("urban-eval")
    with pytest.raises(CheckpointError, match=match) as exc:
        make_controller("rl", env, path)
    assert "\n" not in str(exc.value) and "bad.pt" in str(exc.value)


def test_shipped_checkpoint_still_loads() -> None:
    data = load_checkpoint(SHIPPED)
    ctrl = load_controller(SHIPPED, obs_dim=data["learner"]["obs_dim"])
    assert ctrl.act_batch(torch.zeros(3, 8).numpy()).shape == (3, 2)


ENV_CASES = {
    "dwell text": ("gear_dwell_s", "abc", "gear_dwell_s must be a number >= 0 s"),
    "dwell list": ("gear_dwell_s", [1, 2], "gear_dwell_s must be a number >= 0 s"),
    "dwell negative": ("gear_dwell_s", -3.0, "gear_dwell_s must be a number >= 0 s"),
    "unknown map": ("action_map", "warp", "action_map 'warp' is not one of"),
    "unknown shift": ("shift", "cvt", "shift 'cvt' is not one of"),
}


@pytest.mark.parametrize("case", sorted(ENV_CASES))
def test_bad_env_block_is_one_line(case: str, tmp_path: Path) -> None:
    """The env block a policy is evaluated with (action map, dwell, shift) is checked too: a
    value no env accepts names the file, where it was a ValueError traceback."""
    from safeacc.evaluate import policy_env_kwargs

    key, value, match = ENV_CASES[case]
    data = torch.load(SHIPPED, weights_only=True)
    data["env"][key] = value
    path = tmp_path / "bad.pt"
    torch.save(data, path)
    with pytest.raises(CheckpointError, match=match) as exc:
        policy_env_kwargs(path)
    assert "\n" not in str(exc.value) and "bad.pt" in str(exc.value)
    assert policy_env_kwargs(SHIPPED) == {"action_map": "headway", "gear_dwell_s": 10.0}
