"""Tests of the experiment harnesses (run by `make test`; pytest puts this folder on sys.path)."""

from __future__ import annotations

import csv
import re
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import train_random_start  # experiments/train_random_start.py
from eco_gap_calibration import rescored_return
from energy_split import split_episode
from gear_ablation import cruise_gear_probabilities
from learning import (  # experiments/learning/
    after_upshift,
    auto_shift,
    critic_fit,
    cruise_offset,
    gear_branch,
    gear_lock,
    return_terms,
    ship_multiseed,
    snapshot_average,
    speed_shortfall,
    torque_branch,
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
                      initial_gap_m=380.0)  # out of range, then in
    sums = split_episode(env, PIDController(env))
    total = sum(part["traction_energy_j"] for part in sums.values())
    assert total > 0 and all(p["fuel_pulling_g"] <= p["fuel_g"] + 1e-9 for p in sums.values())
    # the two ranges add up to the episode's own totals (halving every sum passed before)
    s, _ = run_episode(env, PIDController(env), seed=0)
    assert sums["in"]["fuel_g"] > 0 and sums["out"]["fuel_g"] > 0  # both ranges visited
    assert sums["in"]["fuel_g"] + sums["out"]["fuel_g"] == pytest.approx(1000 * s["fuel_kg"])
    for key in ("traction_energy", "braking_energy"):
        assert sums["in"][f"{key}_j"] + sums["out"][f"{key}_j"] == pytest.approx(
            1e6 * s[f"{key}_mj"])
    assert s["braking_energy_mj"] > 0  # the PID brakes for the lead's stop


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


def test_torque_branch_pairs_are_finite_exact_and_the_branches_differ(tiny_checkpoint,
                                                                       tmp_path) -> None:
    args = [tiny_checkpoint, "--rows-per-scenario", "3", "--horizon", "10",
            "--snapshots", "20", "40", "--reference", "-0.3"]

    def rows(name: str) -> list[dict[str, str]]:
        assert torque_branch.main([*args, "--save", str(tmp_path / name)]) == 0
        with open(tmp_path / name, newline="") as fh:
            return list(csv.DictReader(fh))

    first = rows("a.csv")
    assert first == rows("b.csv")  # common random numbers from a fixed seed: a rerun is exact
    assert 0 < len(first) <= 2 * 2 * 3  # live rows of 2 scenarios x 2 snapshots x 3 rows
    assert list(first[0]) == [f.name for f in fields(torque_branch.TorquePair)]
    num = {k: np.array([float(r[k]) for r in first])
           for k in ("mu", "ref", "d_boot", "d_r0", "q_online", "q_target")}
    assert all(np.isfinite(x).all() for x in num.values())
    assert (num["ref"] == -0.3).all() and (np.abs(num["mu"]) <= 1).all()
    # --relative: each state's reference is its own mean torque + the offset
    assert torque_branch.main([*args[:-1], "-0.05", "--relative", "--save",
                               str(tmp_path / "rel.csv")]) == 0
    with open(tmp_path / "rel.csv", newline="") as fh:
        rel = list(csv.DictReader(fh))
    mu, ref = (np.array([float(r[k]) for r in rel]) for k in ("mu", "ref"))
    assert len(rel) == len(first) and np.allclose(ref, np.clip(mu - 0.05, -1, 1), atol=1e-6)
    assert (num["d_boot"] != 0).any() and (num["q_online"] != 0).any()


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


def test_critic_fit_scores_the_torque_with_torque_branchs_truth(tiny_checkpoint,
                                                                 capsys) -> None:
    """critic_fit.py --truth torque: before any update the warm critic's score is
    torque_branch.py's for the checkpoint's own critic (same states, same truth)."""
    args = ["--rows-per-scenario", "3", "--horizon", "5", "--snapshots", "20"]
    capsys.readouterr()
    assert critic_fit.main([tiny_checkpoint, "--layouts", "per_gear", "--updates", "2",
                            "--eval-every", "2", "--truth", "torque", "--reference", "0.2",
                            *args]) == 0
    out = capsys.readouterr().out
    first = re.findall(r"^per_gear \(warm\) after 0 updates \[\d+ s\]: (.*)$", out, re.M)
    assert len(first) == 1 and re.findall(r"^per_gear \(warm\) after 2 updates", out, re.M)
    setup = torque_branch.gb.load(tiny_checkpoint)
    pairs = torque_branch.run(setup, 3, [20], 5, 0.2)
    assert pairs and first[0] == critic_fit.score(pairs)


def test_critic_fit_mc_targets_fit_the_newest_rows_returns(tiny_checkpoint, capsys) -> None:
    """critic_fit.py --targets mc --recent: the kept rows are the newest ones, their targets
    the replay's discounted returns, and an MC step moves Q towards them."""
    import torch

    from safeacc.agents.checkpoint import load_checkpoint

    d = load_checkpoint(tiny_checkpoint)
    full = critic_fit.replay_of(d)
    half = critic_fit.recent(full, 0.5)
    assert half.size == round(full.size / 2)
    assert np.array_equal(half.rows()["obs"], full.rows()["obs"][:, -half.size:])
    cfg = critic_fit.HMPOConfig.from_dict(d["agent"])
    rows = critic_fit.mc_rows(half, cfg.gamma, 5)
    ret, ok = half.discounted_returns(cfg.gamma, 5)
    assert np.array_equal(rows["ret"], ret[ok]) and len(rows["ret"]) == ok.sum() > 0
    learner = critic_fit.learner_for(d, "per_gear", "fresh", 1e-3, 0)
    idx = np.arange(len(rows["ret"]))

    def mc_loss() -> float:
        with torch.no_grad():
            q = learner.critic(torch.as_tensor(rows["obs"]), torch.as_tensor(rows["torque"]),
                               torch.as_tensor(rows["gear"]))
        return float(((q - torch.as_tensor(rows["ret"])) ** 2).mean())

    before = mc_loss()
    for _ in range(20):
        critic_fit.mc_update(learner, rows, idx)
    assert mc_loss() < 0.9 * before
    capsys.readouterr()
    assert critic_fit.main([tiny_checkpoint, "--layouts", "per_gear", "--updates", "2",
                            "--eval-every", "2", "--truth", "torque", "--relative", "--start",
                            "fresh", "--reference", "-0.1", "0.1", "--targets", "mc", "--recent",
                            "0.5",
                            "--mc-horizon", "5", "--rows-per-scenario", "3", "--horizon", "5",
                            "--snapshots", "20"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^MC targets: \d+ of \d+ rows", out, re.M)
    assert len(re.findall(r"^per_gear \(fresh\) after \d updates .*ref -0\.10: .* \|\| "
                          r"ref \+0\.10: ", out, re.M)) == 2
    # --collect: the fit's rows are fresh steps of the frozen pi, stored as training does
    setup = torque_branch.gb.load(tiny_checkpoint)
    pi = critic_fit.learner_for(d, "per_gear", "fresh", None, 0)
    fresh = critic_fit.collect(setup, pi, 25, 2, cfg.retrace_steps, 0)
    got = fresh.rows()
    assert len(fresh) == 26 and got["obs"].shape == (2, 13, full.obs_dim)
    assert np.array_equal(got["obs"][:, 1:], got["next_obs"][:, :-1])  # one stream per env
    assert np.all(got["logmu"] < 5.0) and np.isfinite(got["logmu"]).all()
    assert critic_fit.main([tiny_checkpoint, "--layouts", "per_gear", "--updates", "1",
                            "--eval-every", "1", "--truth", "torque", "--start", "fresh",
                            "--targets", "mc", "--collect", "30", "--mc-horizon", "5",
                            "--uniform-prob", "0.5",
                            "--rows-per-scenario", "3", "--horizon", "5", "--snapshots",
                            "20"]) == 0
    assert re.search(r"^collected 30 rows of the frozen pi", capsys.readouterr().out, re.M)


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


def test_auto_shift_compares_the_own_gear_head_with_the_economy_gearbox(tiny_checkpoint,
                                                                      write_cycle) -> None:
    """auto_shift.py validates one policy both ways, deterministically (what the gearbox does
    is tested in tests/test_shifting.py)."""
    lead = [0.0] * 3 + [min(2.0 * k, 18.0) for k in range(120)] + [12.0, 8.0, 5.0]
    short = {"cycle": str(write_cycle(lead))}
    (own, auto), = auto_shift.compare([tiny_checkpoint], overrides=short)
    (own2, auto2), = auto_shift.compare([tiny_checkpoint], overrides=short)
    assert (own, auto) == (own2, auto2)
    assert np.isfinite([own.mpg, auto.mpg, own.episode_return, auto.episode_return]).all()


def test_headway_zero_drives_like_the_law(tiny_checkpoint, write_cycle) -> None:
    """headway_zero.py: the zero action under "headway" (economy gearbox) follows the lead
    from standstill near the law's reference gap (under the run's own "truck" map the same
    action holds the truck still), safely and the same every time; the law itself is tested
    in tests/test_env.py."""
    from learning import headway_zero

    from safeacc.agents.checkpoint import load_checkpoint
    from safeacc.selection import run_env_spec, validate_policy

    lead = [0.0] * 3 + [min(1.0 * k, 15.0) for k in range(150)] + [10.0, 5.0, 0.0, 0.0]
    short = {"cycle": str(write_cycle(lead)), "initial_gap_m": 30.0}
    r = headway_zero.headway_zero(Path(tiny_checkpoint), 2, "economy", short)
    assert r == headway_zero.headway_zero(Path(tiny_checkpoint), 2, "economy", short)
    assert r.violations == 0 and r.collisions == 0 and 0.5 < r.mpg < 50.0
    assert 10.0 < r.mean_inrange_gap_m < 80.0
    spec, scenarios = run_env_spec(load_checkpoint(tiny_checkpoint))
    still = validate_policy(headway_zero.zero_action, spec, scenarios, 2, overrides=short)
    assert not still.mpg > 0.5  # the truck map's a = 0 holds the standstill: no distance


def test_residual_actions_reads_the_policys_torque_action(tiny_checkpoint, write_cycle) -> None:
    """residual_actions.py: per scenario, the action statistics of each phase are consistent
    (|a| >= |mean a|, shares in [0, 1]) and the return and MPG are `validate`'s own."""
    from learning import residual_actions

    from safeacc.selection import validate

    lead = [0.0] * 3 + [min(1.0 * k, 15.0) for k in range(150)] + [10.0, 5.0, 0.0, 0.0]
    short = {"cycle": str(write_cycle(lead)), "initial_gap_m": 30.0}
    stats = residual_actions.action_stats(Path(tiny_checkpoint), 2, short)
    assert set(stats) == {"urban-train", "highway-train"}
    for r in stats.values():
        for phase in ("in", "out"):
            if np.isfinite(r[f"{phase}_mean"]):
                assert r[f"{phase}_abs"] >= abs(r[f"{phase}_mean"]) - 1e-12
                assert 0.0 <= r[f"{phase}_share"] <= 1.0
        assert np.isfinite(r["in_mean"])  # the lead starts 30 m ahead
    v = validate(Path(tiny_checkpoint), 2, overrides=short)
    assert np.mean([r["return"] for r in stats.values()]) == pytest.approx(v.episode_return)
    assert np.mean([r["mpg"] for r in stats.values()]) == pytest.approx(v.mpg)


def test_gear_lock_probes_each_gear_at_its_top_speed(tiny_checkpoint, capsys) -> None:
    rows = gear_lock.probes(tiny_checkpoint, [4, 5], [8000.0])
    env = TruckACCEnv("highway-eval")
    for r in rows:
        lo, hi = env.core.truck.valid_gear_range(np.array([r.v_mps, r.v_mps + 0.2]))
        assert lo[0] <= r.gear <= hi[0] and lo[1] > r.gear  # in the gear, 0.2 m/s from its top
        assert np.isclose(r.prob.sum(), 1.0, atol=1e-5) and r.mask[1]
        assert r.locked == (r.choice == 1 and bool(r.mask[2]))
    assert gear_lock.main([tiny_checkpoint, "--gears", "5", "--masses", "8000"]) == 0
    assert "8 t gear  5" in capsys.readouterr().out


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
    s, tr = run_episode(env, PIDController(env), seed=0)
    assert sum(rec.sums.values()) == pytest.approx(s["episode_return"], rel=1e-9)
    assert all(rec.sums[k] > 0 for k in ("w_f", "w_T", "w_g", "w_z", "w_os"))
    assert (rec.sums["penalties"] < 0) == (reward == "shaping" and s["violations"] > 0)
    short = rec.shortfalls()
    assert all(v >= -1e-9 for v in short.values()) and short["w_T"] > 0  # it accelerates
    n_in = int(np.sum(tr["in_range"] > 0.5))
    assert n_in > 0
    assert (rec.steps["w_z"], rec.steps["w_v"], rec.steps["w_f"]) == (
        n_in, tr["gap"].size - n_in, tr["gap"].size)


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


def test_eco_gap_rescoring_equals_running_with_the_other_decay(write_cycle) -> None:
    lead = [15.0] * 150  # the lead pulls away from a standing start: gap beyond the band
    runs = {}
    for z in (350.0, 75.0):
        env = TruckACCEnv("highway-eval", cycle=str(write_cycle(lead)), initial_gap_m=60.0,
                          reward="eco", reward_weights={"z_excess_m": z})
        runs[z] = run_episode(env, PIDController(env), seed=0)
    (s350, tr), (s75, _) = runs[350.0], runs[75.0]
    w = dict(env.core.reward.weights)
    w["z_excess_m"] = 350.0
    assert s75["episode_return"] < s350["episode_return"] - 1.0  # the swap has work to do
    got = rescored_return(s350["episode_return"], tr, w, env.core.z0, 75.0)
    assert got == pytest.approx(s75["episode_return"], rel=1e-9)


def test_speed_shortfall_splits_the_start_from_the_cruise() -> None:
    v = np.array([0.0, 10.0, 20.0, 24.6, 25.0, 24.0, 21.0, 25.0, 25.0])
    tr = {"v_host": v, "v_set": np.full(v.size, 25.0),
          "in_range": np.array([0, 0, 0, 0, 0, 0, 0, 1, 0], dtype=float)}
    r = speed_shortfall.split(tr, w_v=2.0)
    assert (r["start_steps"], r["rest_steps"]) == (3, 5)  # v_set - 0.5 first reached at step 3
    assert r["start_err"] == pytest.approx((25 + 15 + 5) / 3)
    assert r["rest_bias"] == pytest.approx((-0.4 + 0 - 1 - 4 + 0) / 5)
    assert (r["below_0.5"], r["below_2"]) == (1, 1)
    assert r["below_2_short"] == pytest.approx(2.0 * (1 - 0.1 ** (4 / 25)))
    assert r["rest_short"] == pytest.approx(sum(2.0 * (1 - 0.1 ** (e / 25))
                                                for e in (0.4, 0, 1, 4, 0)))


def test_cruise_offset_scans_the_speed_and_finds_the_equilibrium(tiny_checkpoint) -> None:
    setup = gear_branch.load(tiny_checkpoint)
    obs, mask = cruise_offset.cruise_state(setup.spec, "highway-train")
    assert obs[7] < 0.5 and abs(obs[0] - obs[6]) * 30.0 < 0.1  # out of range, at v_set
    rows = cruise_offset.table(setup, obs, mask)
    assert [r["delta"] for r in rows] == list(cruise_offset.DELTAS)
    assert all(np.isfinite(list(r.values())).all() and r["best"] in cruise_offset.GRID
               for r in rows)
    # a P-controller a = -0.1 (v - v_set - 0.3) settles 0.3 m/s above v_set
    eq = cruise_offset.equilibrium(lambda o: -0.1 * ((o[0] - o[6]) * 30.0 - 0.3), obs)
    assert eq == pytest.approx(0.3, abs=1e-6)
    assert np.isnan(cruise_offset.equilibrium(lambda o: 1.0, obs))
    seen = cruise_offset.centred(lambda o, info=None: o, -0.3)(
        np.array([obs, np.r_[obs[:7], 1.0]]), None)
    assert seen[0, 0] == pytest.approx(obs[0] - 0.01) and seen[1, 0] == obs[0]  # out of range only


def test_snapshot_average_means_the_torque_and_keeps_the_newest_gear() -> None:
    def const(u: float, g: float):
        return lambda obs, info=None: np.tile(np.float32([u, g]), (len(obs), 1))
    act = snapshot_average.averaged([const(0.1, -1.0), const(0.4, 0.0), const(-0.2, 1.0)])
    out = act(np.zeros((2, 8), np.float32), None)
    assert out.shape == (2, 2)
    assert np.allclose(out[:, 0], 0.1) and np.all(out[:, 1] == 1.0)


def test_eco_return_scores_four_controllers_in_one_eco_env(write_cycle) -> None:
    """eco_return.py: every row is an eco-reward episode of the same scenario; the PID row is
    Table 2's unfiltered PID, and the ECBF bound re-simulates safely and above the filtered
    PID's MPG."""
    from bound.eco_return import rows

    from safeacc.bound import Grid, make_scenario

    lead = [0.0] * 3 + [min(1.0 * k, 12.0) for k in range(60)] + [12.0] * 40 + [
        max(12.0 - 1.5 * k, 0.0) for k in range(12)] + [0.0] * 5
    sc, _ = make_scenario(cycle=str(write_cycle(lead)), v_set_mps=15.0, mass_kg=9000.0,
                          initial_gap_m=40.0)
    got = dict(rows(sc, 9000.0, (0.2, 5.0), Grid(dt_s=1.0, dv_mps=0.2, dd_m=1.0)))
    assert list(got) == ["PID (unfiltered)", "PID behind ECBF", "a = 0 (headway, economy)",
                         "ECBF bound, re-simulated"]
    env = TruckACCEnv(sc, reward="eco")
    assert got["PID (unfiltered)"] == pytest.approx(run_episode(env, PIDController(env))[0],
                                                    rel=0, abs=0, nan_ok=True)
    assert got["PID (unfiltered)"]["episode_return"] != run_episode(
        TruckACCEnv(sc), PIDController(TruckACCEnv(sc)))[0]["episode_return"]  # eco, not paper
    bound = got["ECBF bound, re-simulated"]
    assert bound["violations"] == 0 and bound["collisions"] == 0
    assert bound["mpg"] >= got["PID behind ECBF"]["mpg"] * (1 - 0.005)


def test_looser_corridor_runs_the_pid_further_back_behind_the_filter(write_cycle) -> None:
    """looser_corridor.py: a longer PID headway widens the ECBF bound's corridor (the
    reference follows further back) and the optimum still re-simulates behind the filter."""
    from bound.looser_corridor import looser_bound

    from safeacc.bound import Grid, make_scenario

    lead = [0.0] * 3 + [min(1.0 * k, 12.0) for k in range(60)] + [12.0] * 40 + [
        max(12.0 - 1.5 * k, 0.0) for k in range(12)] + [0.0] * 5
    sc, _ = make_scenario(cycle=str(write_cycle(lead)), v_set_mps=15.0, mass_kg=9000.0,
                          initial_gap_m=40.0)
    coarse = Grid(dt_s=1.0, dv_mps=0.2, dd_m=1.0)
    base, loose = (looser_bound(sc, s, grid=coarse) for s in (1.0, 1.3))
    assert loose["reference_mean_inrange_gap_m"] > base["reference_mean_inrange_gap_m"] + 1.0
    for out in (base, loose):
        assert out["filter"] == "ecbf" and out["resimulated_violations"] == 0
        assert out["mpg"] >= out["reference_mpg"] * (1 - 0.005)
