"""The `eco` reward (SPEC 4): on a sweep of controllers that follow inside its headway band,
more MPG means more return; the paper's reward, on the same sweep, prefers the closer
followers whatever their fuel."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from safeacc.constants import PAPER_REWARD_WEIGHTS
from safeacc.controllers.pid import PIDController, PIDGains
from safeacc.envs.reward import StepQuantities, make_reward
from safeacc.evaluate import make_env
from safeacc.rollout import run_episode

# two lead traces the truck can follow inside the band (the lead never outruns v_set): town
# from a close start, and HWFET with a set speed above the lead's top speed
SETUPS = {"urban": ("urban-eval", {"initial_gap_m": 15.0}),
          "hwfet": ("highway-eval", {"cycle": "hwfet", "v_set_mps": 30.0,
                                     "initial_gap_m": 40.0})}
GRID = [dict(t_headway_s=t, kp_gap=k, accel_max=a) for t in (1.5, 2.0, 2.5)
        for k in (0.02, 0.04, 0.08) for a in (1.0, 1.5)]


def _drive(env, ctrl, v_set: float | None = None) -> tuple[float, StepQuantities]:
    """One episode (seed 0): its MPG and its steps as a reward reads them (at `v_set`, by
    default the env's own)."""
    steps: list[dict] = []
    summary, _ = run_episode(env, ctrl, seed=0, on_step=steps.append)
    a = {k: np.array([s[k] for s in steps]) for k in (
        "gap", "in_range", "v_host", "fuel_rate_g_s", "engine_torque_nm", "gear",
        "violations", "collision")}
    te = a["engine_torque_nm"]
    q = StepQuantities(a["gap"], a["in_range"].astype(bool), a["v_host"],
                       env.scenario.v_set_mps if v_set is None else v_set,
                       a["fuel_rate_g_s"], np.abs(np.diff(te, prepend=te[0])),
                       np.abs(np.diff(a["gear"], prepend=1)), a["violations"] > 0,
                       a["collision"].astype(bool), env.z_sr, env.truck.fuel_max_g_s,
                       env.truck.peak_engine_torque_nm, env.z0)
    return summary["mpg"], q


def _episode(scenario: str, kw: dict, gains: PIDGains) -> tuple[float, StepQuantities]:
    env = make_env(scenario, reward="eco", **kw)
    return _drive(env, PIDController(env, gains))


@pytest.fixture(scope="module")
def sweeps() -> dict[str, list[tuple[float, StepQuantities]]]:
    eco = make_reward("eco")
    w = eco.weights
    out = {}
    for name, (scenario, kw) in SETUPS.items():
        inside = []
        for g in GRID:
            gains = replace(PIDGains(), standstill_margin_m=2.0, **g)
            mpg, q = _episode(scenario, kw, gains)
            band = q.z0_m + w["band_margin_m"] + w["t_h"] * q.v_host_mps
            beyond = float(np.mean((q.gap_m > band)[q.in_range]))
            if beyond <= 0.1 and not q.violated.any() and not q.collision.any():
                inside.append((mpg, q))
        assert len(inside) >= 5, (name, len(inside))
        out[name] = inside
    return out


def _discordant(episodes: list[tuple[float, StepQuantities]], reward_name: str) -> int:
    reward = make_reward(reward_name)
    ret = [float(reward(q).sum()) for _, q in episodes]
    mpg = [m for m, _ in episodes]
    return sum(1 for i in range(len(mpg)) for j in range(len(mpg))
               if mpg[i] > mpg[j] * 1.005 and ret[i] <= ret[j])


@pytest.mark.slow
@pytest.mark.parametrize("setup", sorted(SETUPS))
def test_inside_the_band_more_mpg_means_more_eco_return(sweeps, setup) -> None:
    episodes = sweeps[setup]
    spread = max(m for m, _ in episodes) / min(m for m, _ in episodes) - 1.0
    assert spread > 0.005  # the sweep really differs in MPG
    assert _discordant(episodes, "eco") == 0


@pytest.mark.slow
def test_the_paper_reward_does_not_rank_by_mpg(sweeps) -> None:
    """What makes the test above able to fail: on the same controllers the paper reward
    disagrees with MPG (it pays for the short gap)."""
    assert sum(_discordant(e, "paper") for e in sweeps.values()) > 0


class _Stand:
    """Full braking in the start gear: a truck that never leaves standstill."""

    def reset(self, obs, info) -> None:
        pass

    def act(self, obs, info) -> np.ndarray:
        return np.array([-1.0, 0.0], dtype=np.float32)


@pytest.fixture(scope="module")
def from_standstill() -> dict[float, StepQuantities]:
    """highway-train at 9 t, seed 0: a PID aimed at a fraction of v_set (0: standing still),
    its steps as eco reads them at the real v_set."""
    v_set = make_env("highway-train", mass_kg=9000.0).scenario.v_set_mps
    out = {}
    for fraction in (0.0, 0.25, 1.0):
        env = make_env("highway-train", mass_kg=9000.0, reward="eco",
                       v_set_mps=max(fraction, 0.01) * v_set)
        ctrl = _Stand() if fraction == 0.0 else PIDController(env)
        out[fraction] = _drive(env, ctrl, v_set)[1]
    return out


def _discounted(q: StepQuantities, weights: dict | None = None) -> float:
    """The eco return discounted at the agent's gamma 0.99, from the episode's start."""
    r = make_reward("eco", weights)(q)
    return float(np.sum(r * 0.99 ** np.arange(r.size)))


@pytest.mark.slow
def test_moving_pays_more_than_standing_still(from_standstill) -> None:
    """The standstill trap an RL run fell into (experiments/LOG.md, session 9): with the
    paper's speed weights a crawl at v_set / 4 beat standing by 0.15 % of discounted
    return and a v_set cruise by 3 %; eco's weights must make both clear."""
    stand, crawl, cruise = (_discounted(from_standstill[f]) for f in (0.0, 0.25, 1.0))
    assert crawl > 1.02 * stand
    assert cruise > 1.2 * stand
    # the check can fail: with the paper's speed weights it does
    paper = {k: PAPER_REWARD_WEIGHTS[k] for k in ("w_v", "w_os")}
    assert _discounted(from_standstill[0.25], paper) < 1.02 * _discounted(
        from_standstill[0.0], paper)
