"""TruckACCEnv: env checkers, registration, observation, info, termination and truncation,
sensor range, rewards (17)/(18) and shaping, the torque-filter hook, errors, determinism."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import safeacc.envs  # noqa: F401  (registers safeacc/TruckACC-v0)
from safeacc.errors import ConfigError, UnknownNameError
from safeacc.safety import FollowState
from safeacc.truck import TruckModel

from safeacc.envs import SCENARIOS, TruckACCEnv  # isort: skip

INFO_KEYS = ("gap", "v_host", "v_lead", "a_host", "a_lead", "engine_speed_rpm",
             "engine_torque_nm", "fuel_rate_g_s", "gear", "gear_overridden", "in_range")
Z_SR = 350.0
FUEL_MAX = 20.0  # maximum of the g/s map in the preset
TE_MAX = 2267.8  # peak of the full-load curve in the preset


def act(torque: float = 0.0, gear: float = 0.0) -> np.ndarray:
    return np.array([torque, gear], dtype=np.float32)


@pytest.fixture
def cycle_env(write_cycle):
    """cycle_env(speeds, scenario="highway-eval", **overrides) -> env on a short CSV lead."""

    def make(speeds, scenario: str = "highway-eval", **kw) -> TruckACCEnv:
        path = write_cycle(speeds, name=f"lead{len(speeds)}_{abs(hash(tuple(speeds)))}.csv")
        return TruckACCEnv(scenario, cycle=str(path), **kw)

    return make


# ----------------------------------------------------------------------------- checkers
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_env_checkers_pass(scenario):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(TruckACCEnv(scenario))
        sb3_check_env(TruckACCEnv(scenario), warn=True)
        gym_check_env(gym.make("safeacc/TruckACC-v0", scenario=scenario).unwrapped)
    unexpected = [str(w.message) for w in caught if "render mode" not in str(w.message)]
    assert not unexpected, unexpected


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_gym_make(scenario):
    env = gym.make("safeacc/TruckACC-v0", scenario=scenario)
    assert isinstance(env.unwrapped, TruckACCEnv)
    assert env.unwrapped.scenario == SCENARIOS[scenario]
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    obs, reward, term, trunc, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs) and np.isfinite(reward)
    env.close()


def test_gym_make_unknown_scenario():
    with pytest.raises(UnknownNameError, match="nowhere"):
        gym.make("safeacc/TruckACC-v0", scenario="nowhere")


# ----------------------------------------------------------------------------- episodes
LEAD = [0, 2, 5, 8, 10, 12, 12, 11, 9, 6, 4, 2, 0, 0, 0, 3, 6, 9, 12, 15, 17, 18, 18, 18,
        17, 15, 12, 10, 8, 6, 4, 2, 0, 0, 0, 0, 1, 4, 8, 12]


@pytest.mark.parametrize("scenario,gap", [("highway-eval", 30.0), ("urban-train", None)])
def test_random_episode_observation_in_space(cycle_env, scenario, gap):
    kw = {"initial_gap_m": gap} if gap else {}
    env = cycle_env(LEAD, scenario, **kw)
    env.action_space.seed(5)
    obs, info = env.reset(seed=5)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    steps = 0
    while True:
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        steps += 1
        assert obs.dtype == np.float32 and obs.shape == (8,)
        assert env.observation_space.contains(obs), obs
        assert np.all(np.abs(obs[:7]) <= 1.5), obs  # "roughly [-1, 1]"
        assert obs[7] in (0.0, 1.0)
        assert isinstance(reward, float) and math.isfinite(reward)
        for k in INFO_KEYS:
            assert k in info, k
        assert 1 <= info["gear"] <= 10 and isinstance(info["gear_overridden"], bool)
        assert info["v_host"] >= 0.0 and info["fuel_rate_g_s"] >= 0.0
        assert 650.0 - 1e-6 <= info["engine_speed_rpm"] <= 2050.0 + 1e-6
        assert info["in_range"] == (info["gap"] <= Z_SR)
        if term or trunc:
            break
    assert steps <= 2 * (len(LEAD) - 1)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(act())


def test_step_before_reset_raises():
    with pytest.raises(gym.error.ResetNeeded):
        TruckACCEnv("urban-eval").step(act())


def test_collision_terminates(cycle_env):
    env = cycle_env([0.0] * 60, initial_gap_m=10.0)
    env.reset(seed=0)
    steps = 0
    while steps < 40:
        steps += 1
        obs, reward, term, trunc, info = env.step(act(1.0, 0.0))
        if term:
            break
    assert term, "full throttle at a stopped lead 10 m ahead must collide"
    assert steps < 20
    assert info["collision"] is True and not trunc
    assert info["gap"] <= 0.0 and info["min_gap_m"] <= 0.0
    assert info["violations"] >= 1
    with pytest.raises(gym.error.ResetNeeded):
        env.step(act())


def test_truncation_at_end_of_trace(cycle_env):
    env = cycle_env([5.0] * 11, initial_gap_m=1000.0)  # a 10 s trace
    env.reset(seed=0)
    flags = [env.step(act(0.2))[2:4] for _ in range(20)]
    assert flags[-1] == (False, True)
    assert all(f == (False, False) for f in flags[:-1])
    assert env.t == pytest.approx(10.0)


def test_a_long_trace_ends_at_its_last_agent_step(cycle_env):
    """The clock sums 0.1 s steps; past ~2300 s its rounding error exceeded the old 1e-9
    tolerance and the episode ran one agent step beyond the trace (the lead frozen)."""
    env = cycle_env([20.0] * 3129, initial_gap_m=100.0, v_set_mps=20.0)  # 3128 s
    env.reset(seed=0)
    steps, trunc = 0, False
    while not trunc:
        _, _, term, trunc, _ = env.step(act(0.0))
        steps += 1
        assert not term and steps <= 6256
    assert steps == 6256 and env.t == pytest.approx(3128.0)


def test_out_of_range_observation(cycle_env):
    env = cycle_env([10.0] * 30, initial_gap_m=1500.0, v_set_mps=25.0)
    obs, info = env.reset(seed=0)
    d = env.decode_observation(obs)
    assert not info["in_range"] and info["gap"] == pytest.approx(1500.0)
    assert obs[2] == pytest.approx(1.0) and d["gap"] == pytest.approx(Z_SR)
    assert obs[1] == 0.0 and d["v_rel"] == 0.0  # the lead moves at 10 m/s: not reported
    assert obs[7] == 0.0 and not d["in_range"]
    obs, _, _, _, info = env.step(act())
    assert not info["in_range"] and obs[2] == pytest.approx(1.0) and obs[1] == 0.0
    assert obs[7] == 0.0


def test_in_range_observation(cycle_env):
    env = cycle_env([10.0] * 30, initial_gap_m=100.0, v_set_mps=25.0, mass_kg=6000.0)
    obs, info = env.reset(seed=0)
    d = env.decode_observation(obs)
    assert info["in_range"] and obs[7] == 1.0
    assert d["gap"] == pytest.approx(100.0, rel=1e-6)
    assert d["v_rel"] == pytest.approx(10.0, rel=1e-6)
    assert d["v_host"] == 0.0 and d["gear"] == 1
    assert d["mass"] == pytest.approx(6000.0) and d["v_set"] == pytest.approx(25.0)
    assert d["grade"] == 0.0


# ----------------------------------------------------------------------------- rewards
def _simulate(env: TruckACCEnv, torque: float, gear: int) -> dict[str, float]:
    """Replay one agent step's 5 physics steps with the TruckModel (grade 0, no filter)."""
    tm = TruckModel()
    v, x, fuel, te = env.v, env.x_host, 0.0, []
    for _ in range(5):
        g = int(tm.resolve_gear(v, gear)[0])
        assert g == gear
        v_next, dx, op = tm.step(v, g, env.mass, 0.0, torque, 0.1)
        v, x = float(v_next), x + float(dx)
        fuel += float(op.fuel_rate_g_s) * 0.1
        te.append(float(op.engine_torque_nm))
    return {"v": v, "x": x, "fuel_rate": fuel / 0.5, "te": float(np.mean(te))}


def test_reward_out_of_range_equation_17(cycle_env):
    env = cycle_env([20.0] * 30, initial_gap_m=1500.0, v_set_mps=25.0, action_map="fixed")
    env.reset(seed=0)
    env.v, env.gear = 15.0, 6
    a1 = act(0.1, 0.0)
    s1 = _simulate(env, float(env.action_to_torque(a1[0])), 6)
    _, r1, _, _, i1 = env.step(a1)
    assert not i1["in_range"]
    assert i1["v_host"] == pytest.approx(s1["v"], rel=1e-9)
    assert i1["fuel_rate_g_s"] == pytest.approx(s1["fuel_rate"], rel=1e-9)
    assert i1["engine_torque_nm"] == pytest.approx(s1["te"], rel=1e-9)
    a2 = act(0.05, 1.0)  # upshift to 7
    s2 = _simulate(env, float(env.action_to_torque(a2[0])), 7)
    _, r2, _, _, i2 = env.step(a2)
    assert i2["gear"] == 7 and i2["v_host"] == pytest.approx(s2["v"], rel=1e-9)
    d_te = abs(s2["te"] - s1["te"])
    assert d_te > 10.0
    expected = (0.675 * 0.1 ** (abs(s2["v"] - 25.0) / 25.0)
                + 0.175 * 0.1 ** (s2["fuel_rate"] / FUEL_MAX)
                + 0.075 * 0.1 ** (d_te / TE_MAX)
                + 0.075 * 0.1 ** 1.0)
    assert r2 == pytest.approx(expected, rel=1e-9)
    # first step: no previous engine torque, no gear change
    expected1 = (0.675 * 0.1 ** (abs(s1["v"] - 25.0) / 25.0)
                 + 0.175 * 0.1 ** (s1["fuel_rate"] / FUEL_MAX) + 0.075 + 0.075)
    assert r1 == pytest.approx(expected1, rel=1e-9)


@pytest.mark.parametrize("v0,v_set", [(12.0, 10.0), (8.0, 10.0)])  # overspeed / not
def test_reward_in_range_equation_18(cycle_env, v0, v_set):
    env = cycle_env([10.0] * 30, initial_gap_m=60.0, v_set_mps=v_set, action_map="fixed")
    env.reset(seed=0)
    env.v, env.gear = v0, 6
    a1 = act(0.05, 0.0)
    s1 = _simulate(env, float(env.action_to_torque(a1[0])), 6)
    env.step(a1)
    a2 = act(-0.02, -1.0)  # downshift to 5
    s2 = _simulate(env, float(env.action_to_torque(a2[0])), 5)
    _, r2, _, _, info = env.step(a2)
    assert info["in_range"] and info["gear"] == 5
    z = 60.0 + 10.0 * 1.0 - s2["x"]  # lead at 10 m/s for 1 s
    assert info["gap"] == pytest.approx(z, rel=1e-9)
    over = max(s2["v"] - v_set, 0.0)
    r_os = 0.35 if s2["v"] <= v_set else 0.35 * 0.1 ** (over / v_set)
    expected = (0.325 * 0.1 ** (z / Z_SR)
                + 0.175 * 0.1 ** (s2["fuel_rate"] / FUEL_MAX)
                + 0.075 * 0.1 ** (abs(s2["te"] - s1["te"]) / TE_MAX)
                + 0.075 * 0.1 ** 1.0 + r_os)
    assert r2 == pytest.approx(expected, rel=1e-9)
    assert (r_os < 0.35) == (v0 > v_set)


def test_reward_shaping_adds_minus_1_and_minus_10(cycle_env):
    envs = {m: cycle_env([0.0] * 60, initial_gap_m=4.0, reward=m) for m in ("paper", "shaping")}
    for e in envs.values():
        e.reset(seed=0)
    # standing 4 m behind a stopped lead (z0 = 5 m): a violation every physics step
    out = {m: e.step(act(0.0)) for m, e in envs.items()}
    assert out["paper"][4]["violations"] == 5 and not out["paper"][4]["collision"]
    assert out["shaping"][1] - out["paper"][1] == pytest.approx(-1.0)
    for _ in range(20):
        out = {m: e.step(act(1.0)) for m, e in envs.items()}
        if out["paper"][2]:
            break
    assert out["paper"][2] and out["shaping"][2] and out["paper"][4]["collision"]
    assert out["shaping"][1] - out["paper"][1] == pytest.approx(-10.0)
    # no violation, no penalty
    far = {m: cycle_env([0.0] * 60, initial_gap_m=500.0, reward=m) for m in ("paper", "shaping")}
    rs = []
    for e in far.values():
        e.reset(seed=0)
        rs.append(e.step(act(0.3))[1])
    assert rs[0] == rs[1]


# ----------------------------------------------------------------------------- torque filter
def test_torque_filter_called_every_physics_step_and_applied(cycle_env):
    env = cycle_env(LEAD, initial_gap_m=80.0, action_map="fixed")
    ref = cycle_env(LEAD, initial_gap_m=80.0, action_map="fixed")
    env.reset(seed=0)
    ref.reset(seed=0)
    calls: list[tuple[FollowState, float]] = []
    applied = 1500.0

    def filt(state: FollowState, proposed: float) -> float:
        calls.append((state, proposed))
        return applied

    env.unwrapped.torque_filter = filt
    for n in range(1, 7):
        a = act(0.8 if n % 2 else -0.5, 0.0)
        _, _, _, _, info = env.step(a)
        _, _, _, _, info_ref = ref.step(act(float(ref.torque_to_action(applied)), 0.0))
        assert len(calls) == 5 * n
        for state, proposed in calls[-5:]:
            assert proposed == pytest.approx(float(env.action_to_torque(a[0])))
            assert state.dt_s == pytest.approx(0.1)
            assert state.mass_kg == env.mass and state.grade == 0.0
        assert info["traction_torque_nm"] == pytest.approx(applied)
        assert info["proposed_torque_nm"] == pytest.approx(float(env.action_to_torque(a[0])))
        assert info["v_host"] == pytest.approx(info_ref["v_host"], rel=1e-6)
        assert info["gap"] == pytest.approx(info_ref["gap"], rel=1e-6)
    # the state handed over is the one of that physics step
    s0 = calls[0][0]
    assert s0.gap_m == pytest.approx(80.0) and s0.v_host_mps == 0.0 and s0.v_lead_mps == 0.0
    assert s0.gear == 1 and s0.lead_accel_mps2 == pytest.approx(2.0)
    v_hosts = [c[0].v_host_mps for c in calls]
    assert v_hosts[1] > 0 and len(set(v_hosts)) > 20


def test_torque_filter_receives_non_finite_proposals(cycle_env):
    env = cycle_env(LEAD, initial_gap_m=80.0)
    env.reset(seed=0)
    seen = []
    env.torque_filter = lambda state, proposed: (seen.append(proposed), 0.0)[1]
    _, _, _, _, info = env.step(np.array([np.nan, 0.0], dtype=np.float32))
    assert len(seen) == 5 and all(math.isnan(p) for p in seen)
    assert info["traction_torque_nm"] == 0.0
    env.step(np.array([np.inf, np.nan], dtype=np.float32))
    env.torque_filter = lambda state, proposed: math.nan
    with pytest.raises(ConfigError, match="non-finite"):
        env.step(act())


def test_filter_sees_lead_acceleration_of_the_coming_physics_step(cycle_env):
    """FollowState.lead_accel_mps2 is "the lead's acceleration over the coming physics step":
    the slope of the cycle segment that contains [t, t + dt). The lead trace changes slope
    every second, so each physics step lies in exactly one segment."""
    env = cycle_env(LEAD, initial_gap_m=300.0)
    env.reset(seed=0)
    seen: list[float] = []
    env.torque_filter = lambda s, p: (seen.append(s.lead_accel_mps2), 0.0)[1]
    for _ in range(2 * (len(LEAD) - 1)):
        if any(env.step(act())[2:4]):
            break
    slopes = np.diff(np.asarray(LEAD, dtype=float))
    expected = [slopes[int(k * 0.1 + 1e-9)] for k in range(len(seen))]
    wrong = [(k, round(k * 0.1, 1), seen[k], expected[k]) for k in range(len(seen))
             if abs(seen[k] - expected[k]) > 1e-9]
    assert not wrong, ("(physics step, t, lead accel given to the filter, slope of the segment "
                       f"[t, t + dt) lies in): {wrong[:6]} ... {len(wrong)} of {len(seen)}")


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.nan], [np.inf, 0.0]])
def test_non_finite_action_without_filter_raises(bad):
    env = TruckACCEnv("urban-eval")
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="not finite"):
        env.step(np.array(bad, dtype=np.float32))


def test_wrong_action_shape_raises():
    env = TruckACCEnv("urban-eval")
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="2 entries"):
        env.step(np.zeros(3))


@pytest.mark.parametrize("mass", [0.0, -9000.0, (0.0, 5000.0), (-1.0, 5000.0), math.nan])
def test_non_positive_mass_raises(mass):
    with pytest.raises(ConfigError, match="mass"):
        TruckACCEnv("urban-eval", mass_kg=mass)


@pytest.mark.parametrize("kw,match", [
    ({"initial_gap_m": 0.0}, "initial_gap"), ({"v_set_mps": -1.0}, "v_set"),
    ({"reward": "nice"}, "reward"), ({"agent_period_s": 0.25}, "agent_period"),
    ({"mass_kg": (9000.0, 5000.0)}, "low <= high"), ({"grade": math.inf}, "grade")])
def test_bad_config_raises(kw, match):
    with pytest.raises(ConfigError, match=match):
        TruckACCEnv("urban-eval", **kw)


def test_unknown_scenario_and_cycle():
    with pytest.raises(UnknownNameError, match="moon-eval"):
        TruckACCEnv("moon-eval")
    with pytest.raises(UnknownNameError, match="nope"):
        TruckACCEnv("urban-eval", cycle="nope")


# ----------------------------------------------------------------------------- determinism
def _rollout(env: TruckACCEnv, seed: int, n: int = 60):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    traj = [(obs.copy(), 0.0, info["mass_kg"], info["gap"])]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        traj.append((obs.copy(), r, info["mass_kg"], info["gap"]))
        if term or trunc:
            break
    return traj


def test_same_seed_same_trajectory(cycle_env):
    # training scenario: random mass, random gap, lead noise, mass changes within the episode
    speeds = (LEAD + [6]) * 3  # 12 -> 6 -> 0 m/s at the joins (12 -> 0 is 12 m/s^2: implausible)
    a = _rollout(cycle_env(speeds, "highway-train", mass_change_interval_s=2.0), 11)
    b = _rollout(cycle_env(speeds, "highway-train", mass_change_interval_s=2.0), 11)
    c = _rollout(cycle_env(speeds, "highway-train", mass_change_interval_s=2.0), 12)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:] == y[1:]
    assert a[0][2:] != c[0][2:]  # another seed draws another mass and gap
    masses = [x[2] for x in a]
    assert len(set(masses)) > 1 and all(5000.0 <= m <= 10000.0 for m in masses)
    # reset with the same seed on the same env reproduces it too
    env = cycle_env(speeds, "highway-train")
    first = _rollout(env, 3, 20)
    again = _rollout(env, 3, 20)
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x[0], y[0])


# ----------------------------------------------------------------------------- action mapping
def test_action_mapping_fixed():
    env = TruckACCEnv("highway-eval", action_map="fixed")
    assert env.gear_change_from_action(-1.0) == -1 and env.gear_change_from_action(-0.34) == -1
    assert env.gear_change_from_action(-0.3) == 0 and env.gear_change_from_action(0.3) == 0
    assert env.gear_change_from_action(0.34) == 1 and env.gear_change_from_action(1.0) == 1
    assert float(env.action_to_torque(1.0)) == env.traction_range_nm
    assert float(env.action_to_torque(-1.0)) == -env.brake_range_nm
    assert float(env.action_to_torque(0.0)) == 0.0
    for t in (-8000.0, -10.0, 0.0, 123.0, 20000.0):
        assert float(env.action_to_torque(env.torque_to_action(t))) == pytest.approx(t)
    # the fixed range covers full braking and full traction of the heaviest truck
    tm = env.truck
    v = np.linspace(0.0, 45.0, 200)
    for g in range(1, 11):
        lo, hi = tm.valid_gear_range(v)
        ok = (g >= lo) & (g <= hi)
        t_min, t_max = tm.traction_limits(v[ok], g, 10000.0)
        assert np.all(t_max <= env.traction_range_nm) and np.all(-t_min <= env.brake_range_nm)


def _check_gear_anchored_map(env: TruckACCEnv, inverted: np.ndarray) -> tuple[float, float]:
    """+1 / -1 are the current gear's T_max / T_min, the torque is monotone in a on [-1, 1],
    and torque_to_action inverts it at the actions `inverted`; returns (T_min, T_max)."""
    t_min, t_max = (float(x) for x in env.truck.traction_limits(env.v, env.gear, env.mass))
    assert env.action_to_torque(1.0) == pytest.approx(t_max)
    assert env.action_to_torque(-1.0) == pytest.approx(t_min)
    torques = [env.action_to_torque(a) for a in np.linspace(-1, 1, 41)]
    assert all(b >= a for a, b in zip(torques, torques[1:], strict=False))
    for a in inverted:
        assert env.torque_to_action(env.action_to_torque(a)) == pytest.approx(a, abs=1e-9)
    return t_min, t_max


@pytest.mark.parametrize("v,gear,mass,grade", [(25.0, 10, 9000.0, 0.0), (15.0, 7, 5000.0, 0.02),
                                                (3.0, 2, 10000.0, -0.03), (0.0, 1, 9000.0, 0.0)])
def test_action_mapping_truck(v, gear, mass, grade):
    """The default map: a = 0 is the road load (the speed holds: zero acceleration where the
    gear can deliver it), +1 / -1 the gear's T_max / T_min, monotone, and torque_to_action
    inverts it; the PID, which computes torques, acts the same under either map."""
    env = TruckACCEnv("highway-eval", mass_kg=mass, grade=grade)
    env.reset(seed=0)
    env.v, env.gear = v, gear
    tm = env.truck
    t_min, t_max = _check_gear_anchored_map(env, np.linspace(-1, 1, 41))
    t0 = env.action_to_torque(0.0)
    if t_min < tm.r_w * float(tm.resistance(v, mass, grade)) < t_max:
        assert float(tm.acceleration(v, gear, mass, grade, t0)) == pytest.approx(0.0, abs=1e-12)
    assert env.torque_to_action(1e9) == 1.0 and env.torque_to_action(-1e9) == -1.0


def test_pid_is_the_same_under_either_action_map():
    from safeacc.controllers.pid import PIDController
    from safeacc.rollout import run_episode

    out = {}
    for kind in ("fixed", "truck", "headway"):
        env = TruckACCEnv("urban-eval", cycle="artemis_urban", action_map=kind)
        out[kind], _ = run_episode(env, PIDController(env), seed=0)
    for kind in ("truck", "headway"):
        assert out[kind]["mpg"] == pytest.approx(out["fixed"]["mpg"], rel=1e-7)
        assert out[kind]["episode_return"] == pytest.approx(out["fixed"]["episode_return"],
                                                            rel=1e-7)


@pytest.mark.parametrize("v,gear,mass,grade", [(25.0, 10, 9000.0, 0.0), (15.0, 7, 5000.0, 0.02),
                                                (3.0, 2, 10000.0, -0.03)])
def test_action_mapping_headway(v, gear, mass, grade):
    """"headway": a = 0 is the torque of the headway law's acceleration (the road load at
    v_set out of range, more below it), +1 / -1 the gear's T_max / T_min, monotone and
    inverted by torque_to_action."""
    from safeacc.envs.actions import headway_accel

    env = TruckACCEnv("highway-eval", mass_kg=mass, grade=grade, action_map="headway")
    env.reset(seed=0)
    env.v, env.gear = v, gear
    tm, core = env.truck, env.core
    assert core.gap()[0] > core.z_sr  # the lead starts out of range
    ref = float(core.map_state()[-1][0])
    v_set = core.scenario.v_set_mps
    assert ref == pytest.approx(min(max(0.4 * (v_set - v), -3.5), 1.0))
    assert ref == pytest.approx(float(headway_accel(v, 0.0, 1e4, False, v_set, core.z0)))
    t_min, t_max = _check_gear_anchored_map(env, np.linspace(-1, 1, 41)[1:-1])
    want = tm.r_w * float(tm.equivalent_mass(v, gear, mass) * ref + tm.resistance(v, mass, grade))
    assert env.action_to_torque(0.0) == pytest.approx(min(max(want, t_min), t_max))
    env.v = v_set  # at v_set out of range: the road load, as the truck map's a = 0
    truck = TruckACCEnv("highway-eval", mass_kg=mass, grade=grade)
    truck.reset(seed=0)
    truck.v, truck.gear = v_set, gear
    assert env.action_to_torque(0.0) == pytest.approx(truck.action_to_torque(0.0))


def test_headway_law_follows_and_cruises():
    """The law's acceleration: cruise out of range; in range never above the cruise demand,
    braking for a close or closing lead, holding behind a stopped one, and zero on the
    reference gap at the lead's speed."""
    from safeacc.envs.actions import HEADWAY_LAW, headway_accel

    k, z0 = HEADWAY_LAW, 5.0
    v = np.array([10.0, 20.0, 25.0])
    assert np.allclose(headway_accel(v, 0.0, 1e4, False, 25.0, z0),
                       np.clip(0.4 * (25.0 - v), -3.5, 1.0))
    ref_gap = z0 + k["margin_m"] + k["t_headway_s"] * v
    on_ref = headway_accel(v, 0.0, ref_gap, True, 30.0, z0)
    assert np.allclose(on_ref, 0.0)
    assert np.all(headway_accel(v, 0.0, ref_gap - 20.0, True, 30.0, z0) < 0)  # too close
    assert np.all(headway_accel(v, -3.0, ref_gap, True, 30.0, z0) < 0)  # closing in
    assert np.all(headway_accel(v, 0.0, ref_gap + 500.0, True, 25.0, z0)
                  == headway_accel(v, 0.0, 1e4, False, 25.0, z0))  # far: the cruise wins
    held = headway_accel(np.array([0.5]), np.array([-0.5]), np.array([z0 + 10.0]), True, 25.0, z0)
    assert float(held[0]) <= -k["hold_decel"]


def test_zero_action_of_the_headway_map_cruises_at_v_set():
    """A policy that outputs 0 under "headway" drives to v_set and holds it while the lead is
    out of range (with the truck map the same policy would hold its start speed)."""
    env = TruckACCEnv("highway-train", action_map="headway", shift="economy", mass_kg=9000.0,
                      initial_gap_m=3000.0, initial_speed_mps=15.0)
    env.reset(seed=0)
    errors = []
    for _ in range(240):
        _, _, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
        assert not (term or trunc)
        if not info["in_range"]:
            errors.append(info["v_set"] - info["v_host"])
    assert len(errors) > 100 and abs(np.mean(errors[-40:])) < 0.05


def test_gear_mask_says_which_changes_the_gearbox_takes():
    env = TruckACCEnv("highway-eval")
    _, info = env.reset(seed=0)
    assert info["gear_mask"].tolist() == [False, True, False]  # standstill: gear 1 only
    env.v, env.gear = 25.0, 10
    m = env.core.gear_mask()[0]
    lo, hi = env.truck.valid_gear_range(25.0)
    assert m.tolist() == [9 >= lo, True, False] and hi == 10
    env.gear = int(lo)
    assert env.core.gear_mask()[0].tolist() == [False, True, True]
    _, _, _, _, info = env.step(act(0.0, 0.0))
    assert info["gear_mask"].shape == (3,) and info["gear_mask"][1]


def _up_then_down_trace(**kw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gears, times and upper valid gears of a controller that upshifts whenever it may and
    asks for a downshift at every other step (highway-train, moderate torque)."""
    env = TruckACCEnv("highway-train", mass_kg=9000.0, **kw)
    _, info = env.reset(seed=0)
    gears, times, top = [], [], []
    for k in range(300):
        up = bool(info["gear_mask"][2])
        _, _, term, trunc, info = env.step(act(0.4, 1.0 if up and k % 2 else -1.0))
        gears.append(info["gear"])
        times.append(info["time_s"])
        top.append(env.truck.valid_gear_range(np.array([info["v_host"]]))[1][0])
        if term or trunc:
            break
    return np.array(gears), np.array(times), np.array(top)


def test_gear_dwell_refuses_the_agents_downshifts_after_an_upshift():
    def quick_reversals(gears: np.ndarray, times: np.ndarray, top: np.ndarray) -> int:
        n, last_up = 0, -np.inf  # downshifts within 10 s of the last upshift that the speed
        for i in range(1, len(gears)):  # did not force (the old gear still valid: <= top)
            if gears[i] > gears[i - 1]:
                last_up = times[i]
            elif gears[i] < gears[i - 1] and times[i] - last_up < 10.0 and gears[i - 1] <= top[i]:
                n += 1
        return n

    free, held = _up_then_down_trace(), _up_then_down_trace(gear_dwell_s=10.0)
    assert quick_reversals(*free) > 5  # without a dwell the controller hunts
    assert quick_reversals(*held) == 0
    assert held[0].max() > free[0].max()  # the upshifts stick, so it climbs higher
    zero = _up_then_down_trace(gear_dwell_s=0.0)  # a zero dwell is the plain gearbox
    assert all(np.array_equal(x, y) for x, y in zip(free, zero, strict=True))


def test_gear_dwell_masks_the_downshift_for_its_duration_and_holds_instead():
    env = TruckACCEnv("highway-eval", gear_dwell_s=2.0)
    env.reset(seed=0)
    env.v, env.gear = 20.0, 8
    lo, hi = env.truck.valid_gear_range(20.0)
    assert lo < 8 < hi
    _, _, _, _, info = env.step(act(0.05, 1.0))  # upshift to 9
    assert info["gear"] == 9 and info["gear_mask"].tolist() == [False, True, True]
    _, _, _, _, info = env.step(act(0.05, -1.0))  # refused: held, and reported as overridden
    assert info["gear"] == 9 and info["gear_overridden"] and not info["gear_mask"][0]
    for _ in range(2):  # 1.5 s after the upshift the mask still refuses, at 2 s it allows
        _, _, _, _, info = env.step(act(0.05, 0.0))
    assert not info["gear_mask"][0]
    _, _, _, _, info = env.step(act(0.05, 0.0))
    assert info["gear_mask"][0]
    _, _, _, _, info = env.step(act(0.05, -1.0))
    assert info["gear"] == 8 and not info["gear_overridden"]
    state = env.core.state_dict()  # the clock is state: a resumed run keeps counting
    assert state["since_upshift_s"][0] == pytest.approx(2.5)
    del state["since_upshift_s"]  # a state saved before the option: no upshift to wait on
    env.core.load_state_dict(state)
    assert env.core.since_upshift_s[0] == np.inf


@pytest.mark.parametrize("bad", [-1.0, float("nan"), 1e4, "x"])
def test_gear_dwell_rejects_bad_values(bad):
    with pytest.raises(ConfigError, match="gear_dwell_s"):
        TruckACCEnv("highway-eval", gear_dwell_s=bad)


def test_gear_dwell_is_recorded_only_when_set():
    assert "gear_dwell_s" not in TruckACCEnv("highway-eval").core.settings()
    assert TruckACCEnv("highway-eval", gear_dwell_s=10.0).core.settings()["gear_dwell_s"] == 10.0


def test_gear_override_reported(cycle_env):
    env = cycle_env([0.0] * 20, initial_gap_m=500.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(act(0.0, 1.0))  # upshift at standstill: only gear 1 is valid
    assert info["gear"] == 1 and info["gear_overridden"] is True
    _, _, _, _, info = env.step(act(0.0, 0.0))
    assert info["gear"] == 1 and info["gear_overridden"] is False


def test_paper_reward_pays_for_closer_following_at_a_fuel_cost() -> None:
    """The documented tension (docs/agent.md, scripts/reward_vs_headway.py): the PID with a
    shorter headway earns a higher paper return and a lower MPG on urban-eval."""
    from dataclasses import replace

    from safeacc.controllers.pid import PIDController, PIDGains
    from safeacc.rollout import run_episode

    out = {}
    for t_h in (3.7, 1.5):
        env = TruckACCEnv("urban-eval")
        s, _ = run_episode(env, PIDController(env, replace(PIDGains(), t_headway_s=t_h)), seed=0)
        out[t_h] = s
    assert out[1.5]["episode_return"] > out[3.7]["episode_return"] + 20
    assert out[1.5]["mpg"] < out[3.7]["mpg"] - 0.1


def _quantities(rng: np.random.Generator, n: int = 1):
    from safeacc.envs.reward import StepQuantities

    return StepQuantities(rng.uniform(0, 400, n), rng.random(n) < 0.5, rng.uniform(0, 30, n),
                          25.0, rng.uniform(0, 20, n), rng.uniform(0, 500, n),
                          rng.integers(0, 2, n), rng.random(n) < 0.2, rng.random(n) < 0.1,
                          Z_SR, FUEL_MAX, TE_MAX)


def test_reward_weights_are_env_configuration() -> None:
    """A reward variant is a constructor argument: w_z 0.1 instead of 0.325 changes only the
    in-range gap term of equation (18); "shaping" is the paper's plus its penalties; the
    built-in weights and scenarios cannot be patched."""
    from safeacc.envs.reward import VARIANTS, make_reward

    rng = np.random.default_rng(0)
    paper = TruckACCEnv("highway-train", reward="shaping").core.reward
    less_gap = TruckACCEnv("highway-train", reward="shaping",
                           reward_weights={"w_z": 0.1}).core.reward
    assert dict(paper.weights) == dict(make_reward("shaping").weights)
    assert less_gap.weights["w_z"] == 0.1 and paper.weights["w_z"] == 0.325
    for _ in range(50):
        q = _quantities(rng)
        expect = paper(q) - np.where(q.in_range, 0.225 * 0.1 ** (q.gap_m / Z_SR), 0.0)
        np.testing.assert_allclose(less_gap(q), expect, rtol=1e-9, atol=1e-12)
        pen = np.where(q.collision, -10.0, np.where(q.violated, -1.0, 0.0))
        np.testing.assert_allclose(paper(q), make_reward("paper")(q) + pen, rtol=1e-12)
    with pytest.raises(ConfigError, match="no weight 'w_q'"):
        TruckACCEnv("highway-train", reward_weights={"w_q": 1.0})
    with pytest.raises(ConfigError, match="unknown reward"):
        TruckACCEnv("highway-train", reward="frugal-ish")
    with pytest.raises(TypeError):
        SCENARIOS["highway-train"] = SCENARIOS["urban-train"]  # type: ignore[index]
    with pytest.raises(TypeError):
        VARIANTS["paper"][1]["w_z"] = 0.0  # type: ignore[index]


@pytest.mark.parametrize("scenario", ["urban-train", "highway-train"])
def test_moving_starts_are_drawn_valid_and_safe_for_the_filter(scenario):
    """`initial_speed_mps`: a speed within the range and the closing-time cap, a valid gear,
    and a start the paper's ECBF can hold: full throttle through the filter for 30 s from 40
    random starts gives no infeasible step and no violation."""
    from safeacc.envs.scenarios import INITIAL_CLOSING_TIME_S
    from safeacc.safety import SafetyFilter

    v_set = SCENARIOS[scenario].v_set_mps
    env = SafetyFilter(TruckACCEnv(scenario, initial_speed_mps=(0.0, v_set)))
    core = env.unwrapped.core
    speeds, gears = [], set()
    for seed in range(40):
        _, info = env.reset(seed=seed)
        v, gear = info["v_host"], info["gear"]
        assert 0.0 <= v <= min(v_set, (info["gap"] - 5.0) / INITIAL_CLOSING_TIME_S) + 1e-9
        lo, hi = core.truck.valid_gear_range(np.array([v]))
        assert lo[0] <= gear <= hi[0]
        speeds.append(v)
        gears.add(gear)
        for _ in range(60):
            _, _, term, trunc, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
            assert info["safety"]["infeasible"] == 0 and info["violations"] == 0
            if term or trunc:
                break
    assert max(speeds) > 0.5 * v_set and len(gears) >= 4  # the draws do spread


def test_standstill_scenarios_draw_nothing_for_the_initial_speed():
    """The paper's scenarios start at standstill in gear 1; gap and mass are drawn before the
    speed, so a seed gives the same ones with or without moving starts."""
    a = TruckACCEnv("urban-train")
    b = TruckACCEnv("urban-train", initial_speed_mps=(0.0, 15.0))
    _, ia = a.reset(seed=3)
    _, ib = b.reset(seed=3)
    assert (ia["v_host"], ia["gear"]) == (0.0, 1)
    assert ia["gap"] == ib["gap"] and ia["mass_kg"] == ib["mass_kg"]
    with pytest.raises(ConfigError, match="initial_speed_mps"):
        TruckACCEnv("urban-train", initial_speed_mps=-1.0)


def test_run_episode_on_step_sees_every_step_and_energy_adds_up(write_cycle):
    """`run_episode(on_step=...)` is called once per agent step with the full info; the wheel
    energies it sees sum to the episode's metrics."""
    from safeacc.controllers.pid import PIDController
    from safeacc.rollout import run_episode

    env = TruckACCEnv("urban-eval", cycle=str(write_cycle([0.0] * 5 + [8.0] * 40 + [0.0] * 20)))
    seen = []
    summary, trace = run_episode(env, PIDController(env), seed=0, on_step=seen.append)
    assert len(seen) == summary["agent_steps"] == len(trace["gap"])
    assert sum(i["traction_energy_j"] for i in seen) / 1e6 == pytest.approx(
        summary["traction_energy_mj"])
    assert summary["traction_energy_mj"] > 0.0


# ------------------------------------------------------------------ observation extras
EXTRAS = ("prev_engine_torque", "lead_accel")


def test_observation_extras_are_the_hidden_inputs_of_reward_and_filter() -> None:
    """obs_extras appends the previous step's mean engine torque (the reward's |dT_e| term
    reads it) and, in range, the lead's acceleration (the filter's a_l); off by default, the
    paper's eight features are unchanged by it, and the env checkers accept the wider space."""
    from safeacc.envs.observation import ACCEL_SCALE

    plain = TruckACCEnv("urban-eval", filter="ecbf", initial_gap_m=60.0)
    env = TruckACCEnv("urban-eval", filter="ecbf", initial_gap_m=60.0, obs_extras=EXTRAS)
    assert plain.observation_space.shape == (8,) and env.observation_space.shape == (10,)
    o0, _ = env.reset(seed=0)
    p0, _ = plain.reset(seed=0)
    assert np.array_equal(o0[:8], p0) and o0[8] == 0.0  # no previous torque at the start
    peak = env.truck.peak_engine_torque_nm
    seen_accel = False
    for _ in range(60):
        o, *_ = env.step(np.array([0.3, 0.0], dtype=np.float32))
        p, *_ = plain.step(np.array([0.3, 0.0], dtype=np.float32))
        assert np.array_equal(o[:8], p)
        assert o[8] == pytest.approx(env.core.prev_engine_torque[0] / peak, abs=1e-6)
        a_l = float(env.core.lead.acceleration(env.core.t)[0])
        in_range = env.core.gap()[0] <= env.z_sr
        assert o[9] == pytest.approx(a_l / ACCEL_SCALE if in_range else 0.0, abs=1e-6)
        seen_accel |= bool(in_range and a_l != 0.0)
    assert seen_accel  # the check above saw a moving lead in range
    decoded = env.core.decode_observation(o)
    assert decoded["prev_engine_torque"] == pytest.approx(env.core.prev_engine_torque[0],
                                                          rel=1e-5)
    assert env.core.settings()["obs_extras"] == list(EXTRAS)
    assert "obs_extras" not in plain.core.settings()  # older records stay as they were
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(TruckACCEnv("urban-eval", obs_extras=EXTRAS), skip_render_check=True)


@pytest.mark.parametrize("bad, msg", [(("fuel",), "unknown observation extra 'fuel'"),
                                      (("lead_accel", "lead_accel"), "repeat")])
def test_bad_observation_extras_are_refused(bad: tuple[str, ...], msg: str) -> None:
    with pytest.raises(ConfigError, match=msg):
        TruckACCEnv("urban-eval", obs_extras=bad)


def test_vector_env_and_a_policy_trained_with_extras_agree(tmp_path) -> None:
    """The batched env has the same wider space, and a checkpoint's env block carries the
    extras to evaluation (policy_env_kwargs), where a bad one names the file."""
    import torch

    from safeacc.envs.vector import TruckACCVecEnv
    from safeacc.errors import CheckpointError
    from safeacc.evaluate import policy_env_kwargs
    from safeacc.pretrained import default_checkpoint

    vec = TruckACCVecEnv(3, "urban-eval", obs_extras=EXTRAS)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (3, 10) and vec.single_observation_space.shape == (10,)
    data = torch.load(default_checkpoint("rl-ecbf"), weights_only=True)
    data["env"]["obs_extras"] = list(EXTRAS)
    torch.save(data, tmp_path / "x.pt")
    assert policy_env_kwargs(tmp_path / "x.pt")["obs_extras"] == EXTRAS
    data["env"]["obs_extras"] = ["fuel"]
    torch.save(data, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="bad.pt: env block obs_extras"):
        policy_env_kwargs(tmp_path / "bad.pt")


def test_constructor_and_reset_arguments_are_checked():
    """Strings are not numbers; a recorded scenario (ranges as JSON lists) rebuilds the env;
    no render modes; reset takes no options; numpy numbers are weights; extras as "a,b"."""
    for field in ("lead_noise_std_mps", "mass_change_interval_s", "grade"):
        with pytest.raises(ConfigError, match=f"{field}.* must be a number, got '0.1'"):
            TruckACCEnv("urban-train", **{field: "0.1"})
    recorded = TruckACCEnv("urban-train").core.settings()["scenario"]
    assert isinstance(recorded["mass_kg"], list)
    assert TruckACCEnv(**recorded).scenario == TruckACCEnv("urban-train").scenario
    with pytest.raises(ConfigError, match="no render modes"):
        TruckACCEnv(render_mode="human")
    with pytest.raises(ConfigError, match="takes no options"):
        TruckACCEnv().reset(seed=0, options={"mass_kg": 5000.0})
    env = TruckACCEnv(reward_weights={"w_z": np.float32(0.1)})
    assert env.reward.weights["w_z"] == pytest.approx(0.1)
    with pytest.raises(ConfigError, match="w_z must be a finite number"):
        TruckACCEnv(reward_weights={"w_z": True})
    assert TruckACCEnv(obs_extras="lead_accel,prev_engine_torque").observation_space.shape == (10,)
