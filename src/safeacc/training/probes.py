"""Fixed probe states whose gear-change probabilities and torque a training run logs to
TensorBoard: steady cruise at v_set, out of sensor range, 9 t, in each cruise gear (highway
25 m/s in gears 7-10, town 15 m/s in gears 6-9). A collapsing gear head shows here first: a head
that says "hold" with p ~ 1 in every gear never upshifts to the cheap gear. A probe's reading
is extrapolation unless the behaviour goes there, so each also logs its visits: the share of
the collected rows near it (same v_set and gear, out of range, within VISIT_DV_MPS)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from safeacc.agents.networks import Actor
from safeacc.constants import EVAL_MASS_KG
from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.core import V_SCALE
from safeacc.truck import load_truck

PROBES = (("highway-eval", 25.0, (7, 8, 9, 10)), ("urban-eval", 15.0, (6, 7, 8, 9)))
CHANGES = ("down", "hold", "up")
PROBE_MASS_KG = EVAL_MASS_KG  # Table 2's; a truck whose range leaves it out: its range's middle
VISIT_DV_MPS = 1.5  # a collected row within this speed of a probe (and in its state) visits it


class GearProbes:
    """The probe observations and gear masks, built once from the run's env (its truck,
    shifting, gear dwell, observation layout: `EnvSpec.env_kwargs()`); `gear_mask=False` reads
    the head unmasked, as a run without the mask acts."""

    def __init__(self, env_kwargs: Mapping[str, Any] | None = None,
                 gear_mask: bool = True) -> None:
        kw = dict(env_kwargs or {})
        truck = load_truck(kw.get("truck", "clemson_amt"))
        lo, hi = truck.mass_range_kg
        mass = PROBE_MASS_KG if lo <= PROBE_MASS_KG <= hi else 0.5 * (lo + hi)
        names, obs, masks = [], [], []
        for scenario, v, gears in PROBES:
            env = TruckACCEnv(scenario, mass_kg=mass, **kw)
            env.reset(seed=0)
            # a truck with fewer gears: its own top four instead
            top = [g for g in gears if g <= truck.n_gears] or list(
                range(max(1, truck.n_gears - 3), truck.n_gears + 1))
            for gear in top:
                env.core.v[:] = v
                env.core.gear[:] = gear
                names.append(f"{scenario.split('-')[0]}_{v:g}mps_g{gear}")
                obs.append(env.core.observe()[0])
                masks.append(env.core.gear_mask()[0])
        self.names = names
        self.obs = torch.as_tensor(np.stack(obs))
        self.masks = torch.as_tensor(np.stack(masks)) if gear_mask else None

    def visits(self, obs: np.ndarray) -> np.ndarray:
        """[P] how many rows of `obs` [n, D] are near each probe: the same v_set and gear, out
        of range, and a speed within VISIT_DV_MPS (observation layout: envs.core.OBS_KEYS)."""
        o, p = obs[None, :, :], self.obs.numpy()[:, None, :]
        near = ((np.abs(o[..., 0] - p[..., 0]) * V_SCALE <= VISIT_DV_MPS)
                & (np.abs(o[..., 3] - p[..., 3]) < 1e-3) & (np.abs(o[..., 6] - p[..., 6]) < 1e-4)
                & (o[..., 7] < 0.5))
        return near.sum(1)

    @torch.no_grad()
    def scalars(self, actor: Actor) -> dict[str, float]:
        """{"gear/<probe>/p_<change>": probability, "torque/<probe>": mean action}."""
        mean, _, logits = actor(self.obs, self.masks)
        p = torch.softmax(logits, -1)
        out = {}
        for i, name in enumerate(self.names):
            for j, change in enumerate(CHANGES):
                out[f"gear/{name}/p_{change}"] = float(p[i, j])
            out[f"torque/{name}"] = float(mean[i])
        return out
