"""TruckACCVecEnv and batched evaluation: the same episodes as the scalar env, row by row."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safeacc.envs  # noqa: F401  (registers the env)
from safeacc.controllers.pid import PIDController
from safeacc.envs import TruckACCEnv, TruckACCVecEnv
from safeacc.errors import ConfigError
from safeacc.rollout import run_batch, run_episode


def test_rows_equal_scalar_envs_with_the_same_seeds():
    n, seed = 3, 7
    vec = TruckACCVecEnv(n, "urban-train")
    obs, _ = vec.reset(seed=seed)
    envs = [TruckACCEnv("urban-train") for _ in range(n)]
    ref = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    np.testing.assert_array_equal(obs, ref)
    rng = np.random.default_rng(0)
    for _ in range(400):
        a = rng.uniform([-0.05, -1.0], [0.06, 1.0], size=(n, 2)).astype(np.float32)
        obs, reward, term, trunc, info = vec.step(a)
        out = [e.step(a[i]) for i, e in enumerate(envs)]
        np.testing.assert_array_equal(obs, np.stack([o[0] for o in out]))
        np.testing.assert_array_equal(reward, [o[1] for o in out])
        np.testing.assert_array_equal(info["gap"], [o[4]["gap"] for o in out])
        np.testing.assert_array_equal(info["fuel_g"], [o[4]["fuel_g"] for o in out])
        assert not term.any() and not trunc.any()


def test_next_step_autoreset_after_collision(write_cycle):
    lead = write_cycle([0.0] * 60)  # a lead that never moves
    vec = TruckACCVecEnv(2, "highway-eval", cycle=str(lead), initial_gap_m=8.0)
    vec.reset(seed=0)
    full = np.array([[1.0, 0.0], [-1.0, 0.0]], dtype=np.float32)  # row 0 drives into it
    for _ in range(50):
        _, _, term, _, info = vec.step(full)
        if term[0]:
            break
    assert term[0] and info["collision"][0] and not term[1]
    obs, reward, term, trunc, info = vec.step(full)  # row 0 restarts, its step is discarded
    assert info["_reset"][0] and not info["_reset"][1]
    assert reward[0] == 0.0 and not term[0] and not trunc[0]
    assert obs[0, 0] == 0.0  # back at standstill


def test_pinned_masses_and_bad_pins():
    vec = TruckACCVecEnv(3, "highway-eval")
    obs, _ = vec.reset(seed=0, options={"mass_kg": [5000.0, 7500.0, 10000.0]})
    np.testing.assert_allclose(obs[:, 4], [-1.0, 0.0, 1.0])
    with pytest.raises(ConfigError, match="mass_kg"):
        vec.reset(seed=0, options={"mass_kg": [5000.0, -1.0, 9000.0]})
    with pytest.raises(ConfigError, match="not finite"):
        vec.step(np.full((3, 2), np.nan, dtype=np.float32))


def test_make_vec_entry_point():
    vec = gym.make_vec("safeacc/TruckACC-v0", num_envs=2, vectorization_mode="vector_entry_point",
                       scenario="urban-eval")
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (2, 8) and vec.single_action_space.shape == (2,)


def test_run_batch_equals_run_episode_for_pid(write_cycle):
    speeds = list(np.clip(np.concatenate([np.linspace(0, 20, 40), np.full(80, 20.0),
                                          np.linspace(20, 0, 40)]), 0, None))
    lead = str(write_cycle(speeds))
    masses = [6000.0, 9000.0]
    vec = TruckACCVecEnv(2, "highway-eval", cycle=lead, initial_gap_m=200.0)
    ctrls = [PIDController(vec.core) for _ in masses]
    summaries, traces = run_batch(
        vec, lambda obs, info: np.stack([c.act(o, {}) for c, o in zip(ctrls, obs, strict=True)]),
        options={"mass_kg": masses})
    for m, s, tr in zip(masses, summaries, traces, strict=True):
        env = TruckACCEnv("highway-eval", cycle=lead, initial_gap_m=200.0, mass_kg=m)
        ref, ref_trace = run_episode(env, PIDController(env), seed=0)
        assert s == pytest.approx(ref, nan_ok=True)
        np.testing.assert_array_equal(tr["gap"], ref_trace["gap"])
    assert summaries[0]["mpg"] > summaries[1]["mpg"]  # the lighter truck burns less
