"""Tests of the experiment harnesses (run by `make test`; pytest puts this folder on sys.path)."""

from __future__ import annotations

import csv
import re
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import train_random_start  # experiments/train_random_start.py
from energy_split import split_episode
from gear_ablation import cruise_gear_probabilities
from learning import (  # experiments/learning/
    after_upshift,
    auto_shift,
    critic_fit,
    gear_branch,
    return_terms,
    ship_multiseed,
)
from learning.gear_hunting import gear_excess, shift_stats

from safeacc import cli
from safeacc.controllers.pid import PIDController
from safeacc.envs import SCENARIOS, TruckACCEnv
from safeacc.rollout import run_episode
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


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> str:
    """A 40-step ECBF run on both training scenarios with tiny networks: its checkpoint."""
    run = tmp_path_factory.mktemp("tiny") / "run"
    sets = ["hidden_sizes=16", "num_samples=2", "batch_size=2", "retrace_steps=3",
            "num_envs=2", "replay_capacity=500", "min_replay=20", "max_episode_steps=40",
            "steps_per_iteration=10", "torch_threads=1"]
    assert cli.main(["train", "--safety", "ecbf", "--steps", "40", "--checkpoint-every", "40",
                     "--scenario", "urban-train,highway-train", "--out", str(run),
                     "--no-progress", *[f"--set={s}" for s in sets]]) == 0
    return str(run / "checkpoint_000000040.pt")


def test_gear_branch_pairs_are_finite_and_the_branches_differ(tiny_checkpoint, tmp_path,
                                                              capsys) -> None:
    capsys.readouterr()
    args = [tiny_checkpoint, "--rows-per-scenario", "4", "--samples", "2",
            "--horizon", "10", "--snapshots", "20", "40"]

    def pairs(*extra: str) -> tuple[str, list[dict[str, str]]]:
        path = tmp_path / f"pairs{len(list(tmp_path.glob('pairs*')))}.csv"
        assert gear_branch.main([*args, *extra, "--save", str(path)]) == 0
        with open(path, newline="") as fh:
            return capsys.readouterr().out, list(csv.DictReader(fh))

    out, rows = pairs()
    allowed = sum(int(n) for n in re.findall(r"down allowed in (\d+)", out))
    assert allowed > 0 and len(rows) == 2 * allowed  # --samples pairs per state
    assert list(rows[0]) == [f.name for f in fields(gear_branch.Pair)]
    assert {r["scenario"] for r in rows} <= {"urban-train", "highway-train"}
    assert all(int(r["gear"]) >= 2 and r["snapshot"] in ("20", "40") for r in rows)
    num = {k: np.array([float(r[k]) for r in rows])
           for k in ("v", "u", "d_ret", "d_boot", "d_r0", "q_online", "q_target")}
    assert all(np.isfinite(x).all() for x in num.values())
    assert num["d_r0"].max() < 0.0  # down pays the shift penalty on its first step, hold not
    assert re.search(rf"^  all +n= *{len(rows)} .*true dQ.*critic online", out, re.M)
    # fixed noise: a rerun is exact; the initial networks' online and target critics are one
    assert pairs()[1] == rows
    _, init = pairs("--init-seed", "0")
    assert len(init) > 0 and all(r["q_online"] == r["q_target"] for r in init)
    # up against hold, and down against hold one step after a forced upshift
    for extra, change in ((("--change", "up"), "up"), (("--after-change", "up"), "down")):
        out, rows = pairs(*extra)
        allowed = sum(int(n) for n in re.findall(rf"{change} allowed in (\d+)", out))
        assert allowed > 0 and len(rows) == 2 * allowed
        assert {r["rejoin"] for r in rows} <= {"undone", "followed", "other", "never"}
        assert all(0 <= int(r["apart"]) <= 10 for r in rows)
        assert all(np.isfinite(float(r["d_boot"])) for r in rows)


def test_critic_fit_warm_start_is_the_trained_critic_in_every_layout(tiny_checkpoint,
                                                                      capsys) -> None:
    """critic_fit.py: a dueling critic converted from the trained per-gear one is the same
    function, so both layouts score alike before the first update; then they fit apart."""
    import torch

    from safeacc.agents.checkpoint import load_checkpoint

    d = load_checkpoint(tiny_checkpoint)
    per_gear = critic_fit.learner_for(d, "per_gear", "warm", None, 0).critic
    dueling = critic_fit.learner_for(d, "dueling", "warm", None, 0).critic
    obs, u = torch.randn(7, per_gear.obs_dim), torch.randn(7)
    assert torch.allclose(per_gear.all_gears(obs, u), dueling.all_gears(obs, u), atol=1e-5)
    capsys.readouterr()
    assert critic_fit.main([tiny_checkpoint, "--updates", "3", "--eval-every", "3",
                            "--rows-per-scenario", "4", "--horizon", "5", "--snapshots", "20",
                            "--change", "down"]) == 0
    out = capsys.readouterr().out
    lines = {k: re.findall(rf"^{k} \(warm\) after 0 updates \[\d+ s\]: (.*)$", out, re.M)
             for k in ("per_gear", "dueling")}
    scores = {k: np.array([float(x) for x in re.findall(r"[-+]?\d+\.\d+", " ".join(v))])
              for k, v in lines.items()}
    assert len(scores["per_gear"]) >= 4  # true, critic, corr, rmse
    assert np.allclose(scores["per_gear"], scores["dueling"], atol=0.011)  # 2-3 decimals
    assert len(re.findall(r"^(per_gear|dueling) \(warm\) after 3 updates", out, re.M)) == 2


def test_auto_shift_picks_the_frugal_gear_and_keeps_the_pid_rules() -> None:
    """auto_shift.py: at a 25 m/s cruise in gear 7 the economy gearbox upshifts; it never
    shifts for a braking torque, nor back against the last shift within min_dwell_s; the
    agent is offered "hold" only and the patch is undone after the block."""
    from safeacc.controllers.pid import PIDGains
    from safeacc.envs import ACCBatch, get_scenario

    gains = PIDGains()
    core = ACCBatch(3, get_scenario("highway-train"))
    rng = [np.random.default_rng(i) for i in range(3)]
    for i in range(3):
        core.reset_row(i, rng[i])
    core.v[:], core.gear[:] = 25.0, 7
    never, fresh = np.full(3, np.inf), np.zeros(3, int)
    step, a1 = auto_shift.economy_gear(core, np.array([0.05, -0.5, 0.05]), never, fresh, gains)
    assert list(step) == [1, 0, 1]  # cruise: up; braking: hold
    want = core.torque_map.torque(np.array([0.05, -0.5, 0.05]), core.v, core.gear, core.mass,
                                  core.grade_at(core.x_host))
    got = core.torque_map.torque(a1, core.v, core.gear + step, core.mass,
                                 core.grade_at(core.x_host))
    assert np.allclose(got, want, rtol=1e-6, atol=1e-3)  # the same wheel torque in the new gear
    core.gear[:] = 10  # now the frugal gear is lower only if the torque needs it: full traction
    step, _ = auto_shift.economy_gear(core, np.ones(3), never, fresh, gains)
    assert (step == -1).all()  # kickdown
    just_up = np.zeros(3)  # an upshift 0 s ago forbids going back down, except by kickdown
    step, _ = auto_shift.economy_gear(core, np.full(3, 0.9), just_up, np.ones(3, int), gains)
    assert (step >= 0).all()
    original = ACCBatch.step
    with auto_shift.auto_shift():
        vec_core = ACCBatch(2, get_scenario("urban-train"))
        for i in range(2):
            vec_core.reset_row(i, rng[i])
        gears = [vec_core.gear.copy()]
        for k in range(200):
            a = np.stack([np.sin(np.full(2, k / 9.0)), np.full(2, -1.0)], -1)  # asks "down"
            _, _, info = vec_core.step(a, rng[:2])
            assert info["gear_mask"].tolist() == [[False, True, False]] * 2
            gears.append(vec_core.gear.copy())
        g = np.array(gears)
        assert (np.diff(g, axis=0) > 0).any()  # it upshifts though the agent asks "down"
    assert ACCBatch.step is original


def test_after_upshift_reports_probabilities_and_the_e_step(tiny_checkpoint, capsys) -> None:
    capsys.readouterr()
    assert after_upshift.main([tiny_checkpoint, "--rows-per-scenario", "4"]) == 0
    out = capsys.readouterr().out
    assert len(re.findall(r"^  on-policy (urban|highway)-train ", out, re.M)) == 2
    rows = re.findall(r"^  replay after (\w+) +rows +(\d+): p\(down, hold, up\) \[([^\]]+)\], "
                      r"E-step \[([^\]]+)\]", out, re.M)
    assert [r[0] for r in rows] == ["upshift", "hold", "downshift"]
    for _, n, p, w in rows:  # each group's probabilities sum to 1 (nan for an empty group)
        if int(n):
            assert np.isclose(sum(map(float, p.split())), 1.0, atol=2e-3)
            assert np.isclose(sum(map(float, w.split())), 1.0, atol=2e-3)


def test_curve_reads_every_snapshot_against_the_pid(tmp_path, write_cycle) -> None:
    pytest.importorskip("torch")
    import shutil

    from learning import curve  # experiments/learning/curve.py

    from safeacc.pretrained import default_checkpoint

    run = tmp_path / "run"
    (run / "policies").mkdir(parents=True)
    for step in (100, 200, 300):  # a run's snapshot layout, without a clock (older trainer)
        shutil.copyfile(default_checkpoint("rl-ecbf"), run / "policies" / f"policy_{step:09d}.pt")
    (run / "progress.csv").write_text("step,wall_time_s\n150,60.0\n250,120.0\n")
    short = {"cycle": str(write_cycle([0.0] * 3 + [10.0] * 40 + [5.0] * 20))}
    pid = curve.pid_reference(short)
    bound = {sc: pid[sc]["mpg"] + 1.0 for sc in pid}  # any headroom: the share is linear in it
    rows = curve.curve(run, pid, bound, every=2, overrides=short)
    assert [r["step"] for r in rows] == [100, 300]  # every 2nd, counted back from the newest
    assert [r["wall_time_s"] for r in rows] == [None, 120.0]
    for r in rows:
        for sc, ev in r["eval"].items():
            assert r["share"][sc] == pytest.approx(ev["mpg"] - pid[sc]["mpg"])
        assert r["beats_pid_return"] == all(
            ev["episode_return"] >= pid[sc]["episode_return"] for sc, ev in r["eval"].items())


def test_shift_stats_counts_round_trips_within_the_window_only() -> None:
    # 9 -> 10 at 2 s and back at 4 s (a round trip), 9 -> 8 at 30 s (no return)
    t = np.arange(40, dtype=float)
    gear = np.full(40, 9.0)
    gear[2:4] = 10.0
    gear[30:] = 8.0
    in_range = (t < 10).astype(float)
    st = shift_stats({"gear": gear, "time_s": t, "in_range": in_range}, within_s=10.0)
    assert (st["shifts"], st["in_range"], st["out_of_range"], st["round_trips"]) == (3, 2, 1, 1)
    assert st["top_pairs"].startswith("9-10: 2")
    assert shift_stats({"gear": gear, "time_s": t, "in_range": in_range},
                       within_s=1.0)["round_trips"] == 0


def test_gear_excess_is_zero_in_the_best_gear_and_positive_in_a_worse_one() -> None:
    truck = TruckACCEnv("highway-eval").truck
    n = 5  # a 25 m/s cruise at 2 kN m of wheel torque, held in one gear
    base = {"v_host": np.full(n, 25.0), "traction_torque_nm": np.full(n, 2000.0),
            "in_range": np.ones(n)}
    excess = {g: gear_excess({**base, "gear": np.full(n, float(g))}, truck, 9000.0)["in"]
              for g in (8, 9, 10)}
    assert min(excess.values()) == pytest.approx(0.0, abs=1e-9)
    assert max(excess.values()) > 1.0


@pytest.mark.parametrize("reward", ["paper", "eco", "shaping"])
def test_return_terms_add_up_to_the_return(write_cycle, reward) -> None:
    lead = [0.0] * 5 + [2.0 * k for k in range(7)] + [12.0] * 60 + [6.0, 0.0] + [0.0] * 30
    env = TruckACCEnv("urban-eval", cycle=str(write_cycle(lead)), initial_gap_m=12.0,
                      reward=reward)
    env.core.reward = rec = return_terms.TermRecorder(env.core.reward)
    s, _ = run_episode(env, PIDController(env), seed=0)
    assert sum(rec.sums.values()) == pytest.approx(s["episode_return"], rel=1e-9)
    assert all(rec.sums[k] > 0 for k in ("w_f", "w_T", "w_g", "w_z", "w_os"))
    assert (rec.sums["penalties"] < 0) == (reward == "shaping" and s["violations"] > 0)


def test_ship_selection_is_reused_only_for_the_same_snapshots(tiny_checkpoint, monkeypatch
                                                               ) -> None:
    run = Path(tiny_checkpoint).parent
    pick, rows = ship_multiseed.selection(run, 8, 1, "return")
    assert pick == "policy_000000040.pt" and [r["checkpoint"] for r in rows] == [pick]

    def no_select(*args, **kwargs):
        raise AssertionError("selected again")

    monkeypatch.setattr(ship_multiseed, "select", no_select)
    assert ship_multiseed.selection(run, 8, 1, "return") == (pick, rows)  # reused
    with pytest.raises(AssertionError, match="selected again"):  # other settings: not reused
        ship_multiseed.selection(run, 8, 2, "return")
