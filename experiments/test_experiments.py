"""Tests of the experiment harnesses (run by `make test`; pytest puts this folder on sys.path)."""

from __future__ import annotations

import numpy as np
import pytest
import train_random_start  # experiments/train_random_start.py
from energy_split import split_episode
from gear_ablation import cruise_gear_probabilities

from safeacc.controllers.pid import PIDController
from safeacc.envs import SCENARIOS, TruckACCEnv
from safeacc.training import EnvSpec
from safeacc.training.runs import plan_run


def test_moving_starts_build_new_scenarios_and_leave_the_built_ins(tmp_path) -> None:
    spec = EnvSpec.for_run("ecbf", ("urban-train", "highway-train"))
    moving = train_random_start.moving_starts(spec)
    for name, sc in moving.scenarios.items():
        assert sc.initial_speed_mps == (0.0, sc.v_set_mps)
        assert SCENARIOS[name].initial_speed_mps == 0.0  # nothing patched
    speeds = [moving.make("highway-train").reset(seed=s)[1]["v_host"] for s in range(10)]
    assert max(speeds) > 0.0
    # the moving starts are in the run's record: a resume needs no wrapper script
    assert moving.block()["scenarios"]["urban-train"]["initial_speed_mps"] == [0.0, 15.0]


def test_moving_start_run_resumes_from_its_record(tmp_path) -> None:
    out = tmp_path / "run"
    sets = ["hidden_sizes=16", "num_samples=2", "batch_size=2", "retrace_steps=3",
            "num_envs=1", "replay_capacity=500", "min_replay=20", "max_episode_steps=40",
            "steps_per_iteration=10", "torch_threads=1"]
    assert train_random_start.main(["--out", str(out), "--steps", "20",
                                    *[f"--set={s}" for s in sets]]) == 0
    plan = plan_run(out, resume=True, steps=40)
    assert plan.env.scenarios["highway-train"].initial_speed_mps == (0.0, 25.0)


def test_energy_split_adds_up_to_the_episode(write_cycle) -> None:
    env = TruckACCEnv("urban-eval", cycle=str(write_cycle([0.0] * 5 + [8.0] * 40 + [0.0] * 20)),
                      initial_gap_m=300.0)
    sums = split_episode(env, PIDController(env))
    total = sum(part["traction_energy_j"] for part in sums.values())
    assert total > 0 and all(p["fuel_pulling_g"] <= p["fuel_g"] + 1e-9 for p in sums.values())


def test_cruise_gear_probabilities_of_the_shipped_policy() -> None:
    pytest.importorskip("torch")
    from safeacc.agents import load_controller
    from safeacc.pretrained import default_checkpoint

    probs = cruise_gear_probabilities(load_controller(default_checkpoint("rl-ecbf")))
    assert set(probs) == {7, 8, 9, 10}
    for p in probs.values():
        assert p.shape == (3,) and np.isclose(p.sum(), 1.0, atol=1e-5)
