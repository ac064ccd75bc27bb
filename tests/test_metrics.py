"""EpisodeMetrics (SPEC section 8) on a short run, and the MPG formula."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safeacc.envs import TruckACCEnv
from safeacc.metrics import EpisodeMetrics
from safeacc.truck import TruckModel

LEAD = [0, 2, 5, 8, 10, 12, 12, 11, 9, 6, 4, 2, 0, 0, 0, 3, 6, 9, 12, 15, 17, 18, 18, 18,
        17, 15, 12, 10, 8, 6, 4, 2, 0, 0, 0, 0, 1, 4, 8, 12]


def mpg_by_hand(distance_m: float, fuel_g: float) -> float:
    miles = distance_m / 1609.344
    us_gallons = fuel_g / 1000.0 / 0.835 / 3.785411784  # kg -> L (0.835 kg/L) -> gal
    return miles / us_gallons


def test_mpg_formula():
    tm = TruckModel()
    assert float(tm.mpg(12345.0, 4321.0)) == pytest.approx(mpg_by_hand(12345.0, 4321.0),
                                                           rel=1e-12)
    # 1 US gallon of diesel is 3.785411784 L * 0.835 kg/L = 3160.8 g
    assert float(tm.mpg(1609.344 * 8.6, 3.785411784 * 835.0)) == pytest.approx(8.6, rel=1e-9)
    np.testing.assert_allclose(tm.mpg(np.array([1e4, 2e4]), np.array([1e3, 1e3])),
                               [mpg_by_hand(1e4, 1e3), mpg_by_hand(2e4, 1e3)])
    m = EpisodeMetrics()
    assert math.isnan(m.summary()["mpg"])  # nothing burnt yet


def record_gaps(env: TruckACCEnv) -> list[float]:
    """Replace the env's filter by a passthrough that records the gap each physics step sees
    (the gaps after every step but the last); the list it fills."""
    gaps_seen: list[float] = []

    def passthrough(state, proposed):
        gaps_seen.append(float(state.gap_m))
        return proposed

    env.torque_filter = passthrough
    return gaps_seen


def test_episode_metrics_on_short_run(write_cycle):
    path = write_cycle(LEAD)
    # starts out of range (370 m), closes in as the lead stops and goes; ends by truncation
    env = TruckACCEnv("urban-eval", cycle=str(path), initial_gap_m=370.0, v_set_mps=15.0)
    gaps_seen = record_gaps(env)
    env.reset(seed=0)
    metrics = EpisodeMetrics(truck=env.truck)
    rng = np.random.default_rng(0)
    infos, rewards = [], []
    while True:
        a = np.array([rng.uniform(0.0, 0.3), rng.uniform(-1, 1)], dtype=np.float32)
        _, r, term, trunc, info = env.step(a)
        metrics.update(info, r)
        infos.append(info)
        rewards.append(r)
        if term or trunc:
            break
    assert trunc and not term
    s = metrics.summary()

    # gaps after every physics step: what the filter sees at the next one, then the final gap
    after = np.array(gaps_seen[1:] + [infos[-1]["gap"]])
    assert len(after) == s["steps"] == 5 * len(infos) == 5 * s["agent_steps"]
    in_range = after <= 350.0
    assert 0 < in_range.sum() < len(after)  # both regimes visited
    assert s["mean_inrange_gap_m"] == pytest.approx(after[in_range].mean(), rel=1e-9)
    assert s["inrange_fraction"] == pytest.approx(in_range.mean())
    assert s["min_gap_m"] == pytest.approx(after.min())
    assert s["violations"] == int((after < 5.0).sum())
    assert s["collisions"] == 0

    distance = sum(i["distance_m"] for i in infos)
    fuel = sum(i["fuel_g"] for i in infos)
    assert s["distance_m"] == pytest.approx(distance) == pytest.approx(env.x_host)
    assert s["fuel_kg"] == pytest.approx(fuel / 1000.0)
    assert fuel == pytest.approx(sum(i["fuel_rate_g_s"] * 0.5 for i in infos))
    assert s["mpg"] == pytest.approx(mpg_by_hand(distance, fuel), rel=1e-9)
    assert s["shifts"] == sum(i["shifted"] for i in infos) > 0
    assert s["gear_overrides"] == sum(i["gear_overridden"] for i in infos)
    assert s["episode_return"] == pytest.approx(sum(rewards))
    out = [abs(i["v_host"] - 15.0) for i in infos if not i["in_range"]]
    assert out and s["mean_speed_error_out_of_range_mps"] == pytest.approx(np.mean(out))
    assert s["interventions"] == 0 and s["infeasible"] == 0
    # the split by sensor range (per agent step, by where the step ends) adds up
    oor = [(i, r) for i, r in zip(infos, rewards, strict=True) if not i["in_range"]]
    inr = [(i, r) for i, r in zip(infos, rewards, strict=True) if i["in_range"]]
    assert s["out_of_range_agent_steps"] == len(oor) and oor and inr
    for part, key in ((oor, "out_of_range"), (inr, "in_range")):
        d, f = sum(i["distance_m"] for i, _ in part), sum(i["fuel_g"] for i, _ in part)
        assert s[f"mpg_{key}"] == pytest.approx(mpg_by_hand(d, f), rel=1e-9)
        assert s[f"reward_per_step_{key}"] == pytest.approx(np.mean([r for _, r in part]))


def test_episode_metrics_collision_and_safety_counts(write_cycle):
    env = TruckACCEnv("urban-eval", cycle=str(write_cycle([0.0] * 30)), initial_gap_m=8.0)
    env.reset(seed=0)
    metrics = EpisodeMetrics()
    for _ in range(30):
        _, r, term, trunc, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        info["safety"] = {"interventions": 2, "infeasible": 1}  # what a filter wrapper adds
        metrics.update(info, r)
        if term:
            break
    s = metrics.summary()
    assert s["collisions"] == 1 and s["min_gap_m"] <= 0.0 and s["violations"] >= 1
    assert s["interventions"] == 2 * s["agent_steps"] and s["infeasible"] == s["agent_steps"]
    assert s["steps"] < 5 * s["agent_steps"] + 1  # the collision step stopped early


def test_violations_count_physics_steps_below_z0(write_cycle):
    """Violations are physics steps that end with the gap below z0 (SPEC 8); the short-run
    test above never got closer than 321 m, so it checked 0 == 0 (a review's mutation that
    counted agent steps, or gaps below 0 m, passed it)."""
    env = TruckACCEnv("urban-eval", cycle=str(write_cycle([0.0] * 40)), initial_gap_m=9.0,
                      v_set_mps=15.0)
    gaps_seen = record_gaps(env)
    env.reset(seed=0)
    metrics = EpisodeMetrics(truck=env.truck)
    infos = []
    for k in range(40):  # creep towards the stopped lead, then brake to a halt
        a = np.array([0.08 if k < 12 else -1.0, 0.0], dtype=np.float32)
        _, r, term, trunc, info = env.step(a)
        metrics.update(info, r)
        infos.append(info)
        if term or trunc:
            break
    s = metrics.summary()
    after = np.array(gaps_seen[1:] + [infos[-1]["gap"]])
    below = int((after < 5.0).sum())
    assert s["collisions"] == 0 and after.min() > 0.0  # no collision: only z0 is crossed
    assert 5 < below < len(after) - 5  # below z0 for some, not all, physics steps
    assert any(0 < i["violations"] < 5 for i in infos)  # an agent step only partly below z0
    assert s["violations"] == below == sum(i["violations"] for i in infos)
    assert s["min_gap_m"] == pytest.approx(after.min())


def test_batch_metrics_equal_episode_metrics_row_by_row():
    """BatchMetrics (the training loop's) sums what EpisodeMetrics sums, row by row, with rows
    that stop at different agent steps and a filter's safety counts."""
    from safeacc.metrics import BatchMetrics

    n, steps = 3, 60
    envs = [TruckACCEnv("urban-eval", filter="ecbf", initial_gap_m=g) for g in (8.0, 40.0,
                                                                                  380.0)]
    rng = np.random.default_rng(1)
    scalar = [EpisodeMetrics(truck=e.truck) for e in envs]
    batch = BatchMetrics(n, envs[0].truck)
    for i, e in enumerate(envs):
        e.reset(seed=i)
    last = [steps, 45, 30]  # row i takes part in agent steps < last[i]
    for t in range(steps):
        infos, rewards = [], []
        for i, e in enumerate(envs):
            if t < last[i]:
                _, r, _, _, info = e.step(np.array([rng.uniform(-0.5, 1.0), rng.uniform(-1, 1)],
                                                   dtype=np.float32))
                scalar[i].update(info, r)
            infos.append(info)  # a finished row gets the last info stepped (masked out)
            rewards.append(r)
        rows = np.array([t < last[i] for i in range(n)])
        stacked = {k: np.array([inf[k] for inf in infos]) for k in infos[0]
                   if k not in ("safety", "gear_mask")}
        stacked["safety"] = {k: np.array([inf["safety"][k] for inf in infos])
                             for k in ("interventions", "infeasible")}
        batch.update(stacked, np.array(rewards), rows)
    for i in range(n):
        want, got = scalar[i].summary(), batch.row(i).summary()
        assert want["interventions"] > 0 or i == 2
        assert set(got) == set(want)
        for k, v in want.items():
            assert got[k] == pytest.approx(v, nan_ok=True, rel=1e-12), k
