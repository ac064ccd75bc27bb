"""`safeacc train`: ECBF smoke run, checkpoints (weights_only, atomic, corrupted files), exact
resume after a kill, progress.csv and TensorBoard output, CLI errors."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest
import torch

from safeacc import cli
from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.config import HMPOConfig
from safeacc.agents.policy import load_controller
from safeacc.errors import CheckpointError, ConfigError
from safeacc.selection import run_candidates
from safeacc.training import CSV_COLUMNS, EnvSpec, LoopConfig, RunSettings, Trainer, warmstart
from safeacc.training.progress import list_checkpoints, list_policies

TINY = dict(hidden_sizes=(32, 32), num_samples=4, batch_size=4, retrace_steps=5, num_envs=2,
            replay_capacity=2_000, min_replay=40, steps_per_iteration=10,
            updates_per_iteration=2, max_episode_steps=70, log_every=5, torch_threads=1,
            target_update_period=10)
TINY_SET = [f"--set={k}={','.join(map(str, v)) if isinstance(v, tuple) else v}"
            for k, v in TINY.items()]
SCENARIOS = ("urban-train", "highway-train")


def configs(**over: object) -> tuple[HMPOConfig, LoopConfig]:
    """TINY (and `over`) split into the agent's and the loop's settings."""
    d = {**TINY, **over}
    return (HMPOConfig.from_dict({k: v for k, v in d.items() if k in HMPOConfig.field_names()}),
            LoopConfig.from_dict({k: v for k, v in d.items() if k in LoopConfig.field_names()}))


def close_spec(safety: str, scenarios: tuple[str, ...] = SCENARIOS) -> EnvSpec:
    """Close, slow start behind a stationary lead: an unfiltered random policy runs into it."""
    spec = EnvSpec.for_run(safety, scenarios)
    return dataclasses.replace(spec, scenarios=MappingProxyType({
        n: dataclasses.replace(sc, initial_gap_m=(8.0, 15.0)) for n, sc in spec.scenarios.items()}))


def _train(out: Path, steps: int, safety: str = "ecbf", resume: bool = False,
           checkpoint_every: int = 100, seed: int = 0, **over: object) -> Trainer:
    settings = RunSettings(safety=safety, scenarios=SCENARIOS, profile="test", steps=steps,
                           seed=seed, checkpoint_every=checkpoint_every)
    trainer = Trainer(out, settings, *configs(**over), close_spec(safety), resume=resume,
                      show_progress=False)
    trainer.run()
    return trainer


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "progress.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_ecbf_smoke_run_has_zero_violations(tmp_path: Path) -> None:
    trainer = _train(tmp_path, steps=400)
    rows = _rows(tmp_path)
    assert len(rows) >= 4 and list(rows[0]) == list(CSV_COLUMNS)
    assert trainer.learner.steps > 0
    assert all(int(r["violations"]) == 0 and int(r["collisions"]) == 0 for r in rows)
    assert trainer.totals["violations"] == 0 and trainer.totals["collisions"] == 0
    assert trainer.totals["interventions"] > 0  # the filter had work to do
    assert {r["scenario"] for r in rows} == {"urban-train", "highway-train"}


def test_without_filter_the_same_setting_violates(tmp_path: Path) -> None:
    trainer = _train(tmp_path, steps=400, safety="reward-shaping")
    assert trainer.totals["violations"] > 0  # so the ECBF test above is not vacuous
    rows = _rows(tmp_path)
    assert min(float(r["episode_return"]) for r in rows) < 0  # shaping penalties


def test_checkpoints_load_weights_only_and_reject_bad_files(tmp_path: Path) -> None:
    _train(tmp_path / "run", steps=200)
    ckpts = sorted((tmp_path / "run").glob("checkpoint_*.pt"))
    assert [p.name for p in ckpts] == ["checkpoint_000000100.pt", "checkpoint_000000200.pt"]
    assert not list((tmp_path / "run").glob(".*.tmp"))  # atomic writes leave no temp files
    raw = torch.load(ckpts[-1], weights_only=True)
    assert raw["trainer"]["env_steps"] == 200 and raw["learner"]["steps"] > 0
    assert isinstance(raw["replay"]["data"]["obs"], torch.Tensor)
    policies = list_policies(tmp_path / "run")  # one actor per checkpoint, all kept
    assert [p.name for p in policies] == ["policy_000000100.pt", "policy_000000200.pt"]
    assert run_candidates(tmp_path / "run", 8) == policies
    assert load_checkpoint(policies[-1])["trainer"]["env_steps"] == 200
    for path in (ckpts[-1], tmp_path / "run" / "policy.pt", policies[0]):
        ctrl = load_controller(path)
        obs = np.zeros(8, np.float32)
        ctrl.reset(obs, {})
        a = ctrl.act(obs, {})
        assert a.shape == (2,) and a[1] in (-1.0, 0.0, 1.0) and np.array_equal(a, ctrl.act(
            obs, {}))

    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(ckpts[-1].read_bytes()[:5000])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(os.urandom(3000))
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, foreign)
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": "safeacc-hmpo", "obj": HMPOConfig()}, pickled)  # not weights_only
    for bad in (truncated, garbage, foreign, pickled, tmp_path / "missing.pt"):
        with pytest.raises(CheckpointError) as exc:
            load_controller(bad)
        assert "\n" not in str(exc.value) and str(bad.name) in str(exc.value)


def test_a_kill_between_checkpoint_and_policy_snapshot_is_mended_on_resume(tmp_path: Path
                                                                           ) -> None:
    _train(tmp_path, steps=200)
    snapshot = list_policies(tmp_path)[-1]
    snapshot.unlink()  # the full checkpoint at 200 was written, its policy never
    _train(tmp_path, steps=300, resume=True)
    assert [p.name for p in list_policies(tmp_path)] == [
        "policy_000000100.pt", "policy_000000200.pt", "policy_000000300.pt"]
    actor = load_checkpoint(snapshot)["learner"]["actor"]
    full = load_checkpoint(tmp_path / "checkpoint_000000200.pt")["learner"]["actor"]
    assert all(torch.equal(actor[k], full[k]) for k in full)


def _comparable(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]


def test_resume_after_a_kill_continues_exactly(tmp_path: Path) -> None:
    full = _train(tmp_path / "full", steps=400)
    # run B reached step 300, but its last checkpoint never made it to disk (killed while
    # writing it), and a row was half written
    _train(tmp_path / "b", steps=300)
    (tmp_path / "b" / "checkpoint_000000300.pt").unlink()
    rows_before = _rows(tmp_path / "b")
    assert any(int(r["step"]) > 200 for r in rows_before)
    with open(tmp_path / "b" / "progress.csv", "a") as fh:
        fh.write("300,99,0,urban-tr")
    stale = list_policies(tmp_path / "b")[-1]
    stale.write_bytes(b"the policy of a checkpoint that never made it")
    resumed = _train(tmp_path / "b", steps=400, resume=True)
    assert resumed.env_steps == full.env_steps == 400
    # the snapshot from after the checkpoint resumed from is replaced, the same as never killed
    for p, q in zip(list_policies(tmp_path / "b"), list_policies(tmp_path / "full"), strict=True):
        mine, theirs = (load_checkpoint(x)["learner"]["actor"] for x in (p, q))
        assert p.name == q.name and mine.keys() == theirs.keys()
        assert all(torch.equal(mine[k], theirs[k]) for k in mine)
    assert resumed.learner.steps == full.learner.steps
    assert _comparable(_rows(tmp_path / "b")) == _comparable(_rows(tmp_path / "full"))
    for p, q in zip(resumed.learner.actor.parameters(), full.learner.actor.parameters(),
                    strict=True):
        assert torch.equal(p, q)
    for p, q in zip(resumed.learner.critic.parameters(), full.learner.critic.parameters(),
                    strict=True):
        assert torch.equal(p, q)


def test_tensorboard_scalars_are_written(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _train(tmp_path, steps=200)
    acc = EventAccumulator(str(tmp_path / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in ("loss/critic", "loss/policy", "dual/eta", "dual/alpha_mean", "dual/alpha_std",
                "dual/alpha_gear", "kl/mean", "kl/std", "kl/gear", "kl/q_pi", "q/replayed",
                "episode/mpg", "episode/violations", "gear/highway_25mps_g10/p_down",
                "gear/highway_25mps_g10/visits", "torque/urban_15mps_g7"):
        assert tag in tags, tag


def test_probe_visits_count_only_rows_in_the_probe_state() -> None:
    from safeacc.envs.core import V_SCALE
    from safeacc.training.probes import VISIT_DV_MPS, GearProbes

    probes = GearProbes()
    own = probes.obs.numpy().copy()
    assert probes.visits(own).tolist() == [1] * len(probes.names)  # each probe visits itself
    near = own.copy()
    near[:, 0] += 0.9 * VISIT_DV_MPS / V_SCALE
    far = own.copy()
    far[:, 0] += 1.1 * VISIT_DV_MPS / V_SCALE
    in_range = own.copy()
    in_range[:, 7] = 1.0
    assert probes.visits(near).tolist() == [1] * len(probes.names)
    assert probes.visits(far).sum() == 0
    assert probes.visits(in_range).sum() == 0
    i = probes.names.index("highway_25mps_g10")
    assert probes.visits(np.repeat(own[i:i + 1], 5, 0))[i] == 5


def test_cli_kill_minus_9_and_resume(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["train", "--safety", "ecbf", "--steps", "600", "--checkpoint-every", "100",
            "--out", str(out), "--no-progress", *TINY_SET]
    proc = subprocess.Popen([sys.executable, "-m", "safeacc.cli", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(out.glob("checkpoint_00000020*.pt")):
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = max(int(p.stem.split("_")[1]) for p in out.glob("checkpoint_*.pt"))
    assert 200 <= killed_at < 600
    # a runtime key (here log_every) may change on resume; what is learned may not
    assert cli.main([*args, "--resume", "--set", "log_every=3"]) == 0
    assert json.loads((out / "config.json").read_text())["loop"]["log_every"] == 3
    rows = _rows(out)
    steps = [int(r["step"]) for r in rows]
    episodes = [int(r["episode"]) for r in rows]
    assert steps == sorted(steps) and episodes == list(range(len(rows)))
    assert torch.load(out / "policy.pt", weights_only=True)["trainer"]["env_steps"] == 600
    assert load_checkpoint(sorted(out.glob("checkpoint_*.pt"))[-1])["trainer"][
        "env_steps"] == 600


def test_training_on_an_eval_scenario_warns(tmp_path: Path, capsys: pytest.CaptureFixture
                                            ) -> None:
    """Allowed (a user's choice), but said: Tables 2-3 evaluate on those scenarios."""
    base = ["train", "--no-progress", "--steps", "30", *TINY_SET]
    assert cli.main([*base, "--out", str(tmp_path / "a"), "--scenario", "urban-eval"]) == 0
    assert "warning: urban-eval is an evaluation scenario" in capsys.readouterr().err
    assert cli.main([*base, "--out", str(tmp_path / "b"), "--scenario", "urban-train"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_a_run_with_observation_extras_records_and_reloads_them(tmp_path: Path) -> None:
    """--obs-extras widens the learner's input, is recorded in the run's env block, and its
    policies load against the env rebuilt from that block (as select and evaluate do)."""
    from safeacc.envs.observation import observation_space
    from safeacc.selection import run_env_spec

    out = tmp_path / "x"
    assert cli.main(["train", "--no-progress", "--steps", "30", *TINY_SET, "--out", str(out),
                     "--obs-extras", "prev_engine_torque,lead_accel"]) == 0
    ckpt = sorted(out.glob("checkpoint_*.pt"))[-1]
    data = load_checkpoint(ckpt)
    assert data["learner"]["obs_dim"] == 10
    spec, _ = run_env_spec(data)
    assert spec.obs_extras == ("prev_engine_torque", "lead_accel")
    ctrl = load_controller(ckpt, observation_space(spec.obs_extras).shape[0])
    assert ctrl.act_batch(np.zeros((2, 10), np.float32)).shape == (2, 2)
    assert cli.main(["train", "--no-progress", "--steps", "30", *TINY_SET, "--out", str(out),
                     "--resume", "--obs-extras", "lead_accel"]) == 2  # differs from the run


def test_cli_errors_are_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    base = ["train", "--out", str(out), "--no-progress"]
    assert cli.main([*base, "--resume"]) == 2  # nothing to resume
    assert cli.main([*base, "--set", "no_such_field=1"]) == 2
    assert cli.main([*base, "--set", "batch_size=abc"]) == 2
    assert cli.main([*base, "--scenario", "moon-train"]) == 2
    assert cli.main([*base, "--set", "gamma=2"]) == 2
    assert cli.main([*base, "--steps", "30", *TINY_SET]) == 0
    assert cli.main([*base, "--steps", "30"]) == 2  # exists already, no --resume
    assert cli.main([*base, "--resume", "--safety", "none"]) == 2  # differs from the run
    assert cli.main([*base, "--resume", "--set", "gamma=0.9"]) == 2  # changes what is learned
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.startswith("safeacc: error:")]
    assert len(lines) == 8
    assert any("can change only keep_checkpoints, log_every, torch_threads" in x for x in lines)
    assert any("already holds a training run" in x for x in lines)
    assert any("moon-train" in x for x in lines)


def test_pid_warm_start_clones_the_demonstrator(tmp_path: Path, monkeypatch) -> None:
    """demo_steps / bc_updates: the PID drives first (rows marked 'pid', no violations), its
    steps are in the replay with the demonstrator's log mu, and the cloned actor's mean torque is
    close to the PID's on those states (much closer than the untrained actor's)."""
    agent, loop = configs(max_episode_steps=0, demo_steps=300, bc_updates=300, bc_batch_size=16,
                          critic_pretrain_updates=50, replay_capacity=4_000)
    settings = RunSettings(safety="ecbf", scenarios=("highway-train",), profile="test",
                           steps=640, seed=0, checkpoint_every=10_000)
    trainer = Trainer(tmp_path, settings, agent, loop, show_progress=False)
    batch = None

    def untrained_error() -> float:
        nonlocal batch
        batch = trainer.replay.sample(64)
        with torch.no_grad():
            mean, _, _ = trainer.learner.actor(torch.as_tensor(batch["obs"][:, :-1]))
        target = np.clip(batch["torque"], -1, 1)
        return float(np.sqrt(np.mean((mean.numpy() - target)[batch["valid"]] ** 2)))

    orig = warmstart.clone_step
    errors: list[float] = []

    def spy(learner: object, b: dict, opt: torch.optim.Optimizer, lp: LoopConfig) -> dict:
        if not errors:
            errors.append(untrained_error())
        return orig(learner, b, opt, lp)

    monkeypatch.setattr(warmstart, "clone_step", spy)
    trainer.run()
    rows = _rows(tmp_path)
    demo = [r for r in rows if r["behaviour"] == "pid"]
    assert len(demo) == 2 and all(int(r["violations"]) == 0 for r in demo)
    assert int(demo[0]["step"]) == 600
    assert np.all(trainer.replay.data["logmu"][:, :300] == warmstart.demo_log_prob(loop))
    with torch.no_grad():
        mean, std, _ = trainer.learner.target_actor(torch.as_tensor(batch["obs"][:, :-1]))
    target = np.clip(batch["torque"], -1, 1)
    cloned = float(np.sqrt(np.mean((mean.numpy() - target)[batch["valid"]] ** 2)))
    assert cloned < 0.5 * errors[0], (cloned, errors[0])
    assert abs(float(std.mean()) - loop.bc_std) < 0.5 * loop.bc_std


def test_critic_warm_start_targets_are_in_the_critics_unit(tmp_path: Path, monkeypatch) -> None:
    """The Monte-Carlo warm start regresses Q on returns of reward x reward_scale, the unit the
    learner's Retrace targets use (it used the raw reward: wrong by the scale)."""
    seen: dict[float, float] = {}
    for scale in (1.0, 0.1):
        agent, loop = configs(max_episode_steps=0, demo_steps=300, critic_pretrain_updates=1,
                              replay_capacity=4_000, reward_scale=scale)
        settings = RunSettings(safety="ecbf", scenarios=("highway-train",), profile="test",
                               steps=640, seed=0, checkpoint_every=10_000)
        trainer = Trainer(tmp_path / str(scale), settings, agent, loop, show_progress=False)
        monkeypatch.setattr(warmstart, "fit_critic_step",
                            lambda lrn, o, u, g, target, opt, s=scale: seen.__setitem__(
                                s, float(np.mean(target))) or 0.0)
        trainer.warm.run(lambda: None)
    assert seen[0.1] == pytest.approx(0.1 * seen[1.0], rel=1e-6)


@pytest.mark.parametrize("over, message", [
    ({"demo_steps": 50, "critic_pretrain_updates": 10},
     "critic_pretrain_updates needs demo_steps > 299"),
    ({"bc_updates": 10}, "bc_updates needs demonstrations"),
    ({"demo_steps": 400, "critic_pretrain_updates": 5},
     "critic_pretrain_updates needs max_episode_steps > 299"),
])
def test_warm_start_without_enough_demonstrations_is_refused(tmp_path: Path, over: dict,
                                                             message: str) -> None:
    """A warm start that has nothing to learn from (too few demonstration steps for a known
    return, or cloning without demonstrations) is a ConfigError before any env step, not a
    numpy error mid-run or a silently skipped option."""
    agent, loop = configs(**over)
    settings = RunSettings(safety="ecbf", scenarios=("highway-train",), profile="test",
                           steps=640, seed=0, checkpoint_every=10_000)
    with pytest.raises(ConfigError, match=message):
        Trainer(tmp_path, settings, agent, loop, show_progress=False)


def test_resume_accepts_a_checkpoint_from_before_a_new_config_field(tmp_path: Path) -> None:
    """A run started by an older safeacc (its saved config lacks a field added since, which
    defaults to the old behaviour) still resumes; a really different config is refused."""
    from safeacc.agents.checkpoint import save_checkpoint

    _train(tmp_path, steps=200)
    path = tmp_path / "checkpoint_000000200.pt"
    data = load_checkpoint(path)
    data["loop"] = {k: v for k, v in data["loop"].items() if k != "critic_pretrain_updates"}
    save_checkpoint(path, {k: v for k, v in data.items() if k not in ("format", "version")})
    assert _train(tmp_path, steps=300, resume=True).env_steps == 300
    data = load_checkpoint(tmp_path / "checkpoint_000000300.pt")
    data["agent"]["batch_size"] = 5
    save_checkpoint(tmp_path / "checkpoint_000000300.pt",
                    {k: v for k, v in data.items() if k not in ("format", "version")})
    with pytest.raises(CheckpointError, match="agent settings differ"):
        _train(tmp_path, steps=400, resume=True)


def test_fork_run_changes_what_is_learned_and_resumes(tmp_path: Path) -> None:
    """tools/fork_run.py: a new run from a checkpoint with a smaller actor lr continues with
    it (optimiser included), keeps the log up to the checkpoint, refuses a non-empty target."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "fork_run", Path(__file__).resolve().parents[1] / "tools" / "fork_run.py")
    fork_run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fork_run)

    _train(tmp_path / "a", steps=300)
    src = tmp_path / "a" / "checkpoint_000000200.pt"
    new = fork_run.fork(src, tmp_path / "b", ["actor_lr=1e-5"])
    assert json.loads((tmp_path / "b" / "config.json").read_text())["agent"]["actor_lr"] == 1e-5
    assert max(int(r["step"]) for r in _rows(tmp_path / "b")) <= 200
    data = load_checkpoint(new)
    assert data["learner"]["actor_opt"]["param_groups"][0]["lr"] == 1e-5
    settings = RunSettings(safety="ecbf", scenarios=("urban-train", "highway-train"),
                           profile="test", steps=300, checkpoint_every=100)
    trainer = Trainer(tmp_path / "b", settings, *configs(actor_lr=1e-5), close_spec("ecbf"),
                      resume=True, show_progress=False)
    assert trainer.env_steps == 200
    assert trainer.learner.actor_opt.param_groups[0]["lr"] == 1e-5
    assert trainer.run()["env_steps"] == 300
    with pytest.raises(ConfigError, match="not empty"):
        fork_run.fork(src, tmp_path / "b", [])


def test_reward_variant_is_recorded_and_resume_refuses_other_envs(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """`--reward` / `--reward-set` write the env block (reward and every weight, scenarios,
    filter, truck and its sha256) into config.json and the checkpoints; `--resume` without
    them continues under the recorded weights; another reward, weight, scenario or filter
    setting is refused with one line and exit 2, and so is a run whose recorded envs the code
    would now build differently."""
    import hashlib
    from importlib import resources

    out = tmp_path / "rv"
    base = ["train", "--out", str(out), "--no-progress", *TINY_SET]
    assert cli.main([*base, "--steps", "30", "--reward", "paper", "--reward-set", "w_z=0.1",
                     "--reward-set", "w_f=0.5"]) == 0
    env = json.loads((out / "config.json").read_text())["env"]
    assert env["reward"]["name"] == "paper"
    assert env["reward"]["weights"] == {"w_v": 0.675, "w_f": 0.5, "w_T": 0.075, "w_g": 0.075,
                                        "w_z": 0.1, "w_os": 0.35, "r_violation": 0.0,
                                        "r_collision": 0.0}
    assert env["filter"]["barrier"] == "ecbf" and env["filter"]["k1"] == 0.2
    assert env["scenarios"]["highway-train"]["initial_gap_m"] == [10.0, 1500.0]
    preset = resources.files("safeacc").joinpath("data", "trucks", "clemson_amt.json")
    assert env["truck"] == {"name": "clemson_amt",
                            "sha256": hashlib.sha256(preset.read_text().encode()).hexdigest()}
    ckpts = sorted(out.glob("checkpoint_*.pt"))
    assert load_checkpoint(ckpts[-1])["env"] == env
    assert load_checkpoint(out / "policy.pt")["env"] == env

    resume = ["train", "--out", str(out), "--no-progress", "--resume"]
    assert cli.main([*resume, "--steps", "60"]) == 0
    assert json.loads((out / "config.json").read_text())["env"] == env
    capsys.readouterr()
    for extra in (["--reward", "shaping"], ["--reward-set", "w_z=0.2"],
                  ["--scenario", "urban-train"], ["--filter-set", "k1=0.3"],
                  ["--safety", "reward-shaping"]):
        assert cli.main([*resume, "--steps", "90", *extra]) == 2, extra
    saved = json.loads((out / "config.json").read_text())
    saved["env"]["truck"]["sha256"] = "0" * 64  # as if the preset had changed since
    (out / "config.json").write_text(json.dumps(saved))
    assert cli.main([*resume, "--steps", "90"]) == 2
    lines = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert len(lines) == 6 and all(x.startswith("safeacc: error: --resume") for x in lines)
    assert "truck" in lines[-1]
    assert cli.main([*base, "--steps", "30", "--out", str(tmp_path / "x"),
                     "--reward-set", "w_q=1"]) == 2
    assert cli.main([*base, "--steps", "30", "--out", str(tmp_path / "y"),
                     "--safety", "none", "--filter-set", "k1=0.3"]) == 2


def test_gear_dwell_is_recorded_resumed_and_evaluated_with(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """`--gear-dwell S` is in the env block of config.json and the checkpoints, a resume keeps
    it (another value is refused), and evaluation and validation build the policy's envs
    with it; a run without it records nothing new."""
    from safeacc.evaluate import policy_env_kwargs
    from safeacc.selection import run_env_spec

    out = tmp_path / "dw"
    base = ["train", "--out", str(out), "--no-progress", *TINY_SET]
    assert cli.main([*base, "--steps", "30", "--gear-dwell", "5"]) == 0
    env = json.loads((out / "config.json").read_text())["env"]
    assert env["gear_dwell_s"] == 5.0
    assert policy_env_kwargs(out / "policy.pt")["gear_dwell_s"] == 5.0
    assert run_env_spec(load_checkpoint(out / "policy.pt"))[0].gear_dwell_s == 5.0
    resume = ["train", "--out", str(out), "--no-progress", "--resume"]
    assert cli.main([*resume, "--steps", "60"]) == 0
    assert cli.main([*resume, "--steps", "60", "--gear-dwell", "5"]) == 0
    capsys.readouterr()
    assert cli.main([*resume, "--steps", "90", "--gear-dwell", "3"]) == 2
    assert "--gear-dwell 3 differs from the run's 5" in capsys.readouterr().err
    assert cli.main([*base, "--steps", "30", "--out", str(tmp_path / "x"),
                     "--gear-dwell", "-1"]) == 2
    assert "gear_dwell_s" in capsys.readouterr().err
    assert cli.main([*base, "--steps", "30", "--out", str(tmp_path / "plain")]) == 0
    assert "gear_dwell_s" not in json.loads((tmp_path / "plain" / "config.json").read_text())["env"]
    assert "gear_dwell_s" not in policy_env_kwargs(tmp_path / "plain" / "policy.pt")


def test_evaluate_drives_a_checkpoint_behind_the_filter_it_was_trained_with(
        tmp_path: Path) -> None:
    """No --filter: the checkpoint's own filter and gains (none for reward shaping), not the
    default gains by the controller's name; --k1 replaces one gain and keeps the other."""
    cyc = tmp_path / "c.csv"
    cyc.write_text("time_s,speed_mps\n0,10\n20,12\n40,8\n")

    def run(*extra: str) -> dict:
        out = tmp_path / "e.json"
        assert cli.main(["evaluate", "--controller", "rl", "--cycle", str(cyc), "--json",
                         str(out), *extra]) == 0
        return json.loads(out.read_text())

    base = ["train", "--no-progress", "--steps", "30", *TINY_SET]
    assert cli.main([*base, "--out", str(tmp_path / "k"), "--filter-set", "k1=0.3",
                     "--filter-set", "k2=4"]) == 0
    assert cli.main([*base, "--out", str(tmp_path / "rs"), "--safety", "reward-shaping"]) == 0
    k = str(tmp_path / "k" / "policy.pt")
    row = run("--checkpoint", k)
    assert row["filter"] == "ecbf" and row["checkpoint"] == k
    assert len(row["checkpoint_sha256"]) == 64
    assert (row["filter_settings"]["k1"], row["filter_settings"]["k2"]) == (0.3, 4.0)
    row = run("--checkpoint", k, "--k1", "0.25")
    assert (row["filter_settings"]["k1"], row["filter_settings"]["k2"]) == (0.25, 4.0)
    assert run("--checkpoint", k, "--filter", "none")["filter"] == "none"
    assert run("--checkpoint", str(tmp_path / "rs" / "policy.pt"))["filter"] == "none"


def test_select_warns_when_the_run_trained_on_an_evaluation_scenario(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    base = ["train", "--no-progress", "--steps", "30", *TINY_SET]
    for name, scenario in (("ev", "highway-eval"), ("tr", "urban-train")):
        assert cli.main([*base, "--out", str(tmp_path / name), "--scenario", scenario]) == 0
        capsys.readouterr()
        assert cli.main(["select", str(tmp_path / name), "--episodes", "1", "--last", "1"]) == 0
        err = capsys.readouterr().err
        assert ("trained on highway-eval, an evaluation scenario" in err) == (name == "ev")


def test_critic_value_init_happens_once_and_resume_keeps_it(tmp_path: Path) -> None:
    """critic_init=mean_reward shifts the critic at the first update only: a run resumed past
    it ends bit-identical to one run straight through, and both differ from a zero init."""
    full = _train(tmp_path / "full", steps=300, critic_init="mean_reward")
    _train(tmp_path / "b", steps=200, critic_init="mean_reward")
    resumed = _train(tmp_path / "b", steps=300, resume=True, critic_init="mean_reward")
    zero = _train(tmp_path / "zero", steps=300)
    for p, q, _z in zip(resumed.learner.critic.parameters(), full.learner.critic.parameters(),
                       zero.learner.critic.parameters(), strict=True):
        assert torch.equal(p, q)
    shifted, plain = (float(t.learner.critic.out.bias.detach().mean()) for t in (full, zero))
    assert shifted > plain + 1.0


def test_validate_policy_is_validate_for_a_loaded_policy_and_takes_any_act(
        tmp_path: Path, write_cycle) -> None:
    """`validate` is `validate_policy` of the checkpoint's policy; another act changes it."""
    from safeacc.selection import run_env_spec, validate, validate_policy

    out = tmp_path / "v"
    assert cli.main(["train", "--out", str(out), "--no-progress", "--steps", "30",
                     *TINY_SET]) == 0
    short = {"cycle": str(write_cycle([0.0] * 3 + [10.0] * 40 + [5.0] * 20))}
    path = out / "policy.pt"
    spec, scenarios = run_env_spec(load_checkpoint(path))
    own = validate(path, episodes=2, overrides=short)
    same = validate_policy(load_controller(path).act_batch, spec, scenarios, 2,
                           overrides=short, label=path)
    assert same == own
    coast = validate_policy(lambda obs, info: np.zeros((len(obs), 2), np.float32), spec,
                            scenarios, 2, overrides=short)
    assert coast.checkpoint == Path("policy") and coast.mpg != own.mpg


@pytest.mark.parametrize(("log_every", "every"), [(10, 220), (5, 100)])
def test_resumed_tensorboard_equals_an_uninterrupted_run(tmp_path: Path, log_every: int,
                                                         every: int) -> None:
    """After a kill and --resume the TensorBoard scalars are those of a run never killed:
    the events at the resumed checkpoint's step are kept, not purged (a log at the
    checkpoint, 220), and the averages open at the checkpoint continue (resumed at 200 in a
    window from 180 to 220: its sums are in the checkpoint)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def scalars(run: Path) -> dict[str, dict[int, float]]:
        acc = EventAccumulator(str(run / "tb"))
        acc.Reload()
        return {tag: {e.step: e.value for e in acc.Scalars(tag)}
                for tag in ("loss/critic", "dual/eta", "episode/episode_return")}

    kw = {"log_every": log_every, "checkpoint_every": every}
    _train(tmp_path / "full", steps=400, **kw)
    _train(tmp_path / "b", steps=300, **kw)
    (tmp_path / "b" / "checkpoint_000000300.pt").unlink()  # killed while writing it
    _train(tmp_path / "b", steps=400, resume=True, **kw)  # from the checkpoint before
    full, resumed = scalars(tmp_path / "full"), scalars(tmp_path / "b")
    resumed_at = 220 if every == 220 else 200
    assert (resumed_at in full["loss/critic"]) == (every == 220)
    assert resumed == full


def test_an_unreadable_newer_checkpoint_is_set_aside_on_resume(tmp_path: Path) -> None:
    """Resuming past a damaged newest checkpoint renames it *.unreadable (so pruning cannot
    keep it over the good ones) and brings policy.pt back to the step resumed from."""
    _train(tmp_path, steps=300)
    bad = tmp_path / "checkpoint_000000300.pt"
    bad.write_bytes(bad.read_bytes()[:1000])
    trainer = _train(tmp_path, steps=200, resume=True)
    assert trainer.env_steps == 200
    assert not bad.exists() and bad.with_name(bad.name + ".unreadable").exists()
    assert load_checkpoint(tmp_path / "policy.pt")["trainer"]["env_steps"] == 200
    assert list_checkpoints(tmp_path)[-1].name == "checkpoint_000000200.pt"


def test_run_files_are_listed_by_their_step_only(tmp_path: Path) -> None:
    for name in ("checkpoint_000000100.pt", "checkpoint_000001000.pt", "checkpoint_keep.pt",
                 "checkpoint_99.pt", "checkpoint_000000200.pt.unreadable"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in list_checkpoints(tmp_path)] == [
        "checkpoint_99.pt", "checkpoint_000000100.pt", "checkpoint_000001000.pt"]


def test_select_skips_an_unreadable_snapshot(tmp_path: Path, write_cycle) -> None:
    """One damaged candidate is reported and skipped, not the end of the selection; with
    none readable the selection is a CheckpointError."""
    from safeacc.errors import CheckpointError
    from safeacc.selection import select

    _train(tmp_path / "run", steps=200)
    snaps = list_policies(tmp_path / "run")
    snaps[-1].write_bytes(b"not a checkpoint")
    short = {"cycle": str(write_cycle([0.0, 2.0, 4.0, 4.0, 2.0, 0.0] * 3))}
    skipped: list[str] = []
    best, results = select(snaps, episodes=1, overrides=short,
                           on_skip=lambda p, why: skipped.append(p.name))
    assert skipped == [snaps[-1].name] and len(results) == len(snaps) - 1
    assert best.checkpoint in snaps[:-1]
    with pytest.raises(CheckpointError, match="no candidate could be read"):
        select([snaps[-1]], episodes=1, overrides=short, on_skip=lambda p, why: None)


def test_resume_to_fewer_steps_than_trained_is_refused(tmp_path: Path) -> None:
    _train(tmp_path, steps=300)
    with pytest.raises(ConfigError, match="has already trained 300 env steps"):
        _train(tmp_path, steps=200, resume=True)
    assert _train(tmp_path, steps=300, resume=True).env_steps == 300  # the same: fine


def test_no_updates_leave_the_critic_alone_and_gamma_1_refuses_a_mean_reward_init(
        tmp_path: Path) -> None:
    """A review (2026-12-25): with updates_per_iteration = 0 the mean-reward shift, gated on
    "no update yet", happened at every iteration; gamma = 1 with that init divided by zero
    after min_replay steps. Now: no updates, no shift; gamma = 1 refused up front."""
    from safeacc.errors import ConfigError

    idle = _train(tmp_path / "idle", steps=200, critic_init="mean_reward",
                  updates_per_iteration=0)
    fresh = Trainer(tmp_path / "fresh", RunSettings(safety="ecbf", scenarios=SCENARIOS,
                                                    profile="test", steps=200, seed=0),
                    *configs(critic_init="mean_reward", updates_per_iteration=0),
                    close_spec("ecbf"), show_progress=False)
    for p, q in zip(idle.learner.critic.parameters(), fresh.learner.critic.parameters(),
                    strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ConfigError, match="gamma < 1"):
        configs(critic_init="mean_reward", gamma=1.0)
    configs(gamma=1.0)  # a zero init is fine


def test_gear_probes_are_built_from_the_runs_env(tmp_path: Path) -> None:
    """The probes used a default env whatever the run's truck, shifting or gear mask (a
    review, 2026-12-25): now a truck whose mass range leaves out 9 t gets its range's middle,
    an economy gearbox's masks are the ones its policy sees, and no mask means none."""
    import json as _json
    from importlib import resources

    from safeacc.training.probes import GearProbes

    d = _json.loads((resources.files("safeacc") / "data" / "trucks" / "clemson_amt.json")
                    .read_text())
    d["body"]["mass_range_kg"] = [20000, 30000]
    heavy = tmp_path / "heavy.json"
    heavy.write_text(_json.dumps(d))
    base = GearProbes()
    other = GearProbes(EnvSpec.for_run("ecbf", SCENARIOS, truck=str(heavy)).env_kwargs())
    assert other.names == base.names and not torch.equal(other.obs, base.obs)  # mass feature
    eco = GearProbes(EnvSpec.for_run("ecbf", SCENARIOS, shift="economy").env_kwargs())
    assert base.masks is not None and eco.masks is not None
    assert not torch.equal(eco.masks, base.masks)
    assert GearProbes(gear_mask=False).masks is None
