"""`safeacc reproduce`, the shipped policies and the evaluate defaults that use them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.agents.policy import load_controller
from safeacc.cli import main as cli
from safeacc.envs.acc import TruckACCEnv
from safeacc.errors import CheckpointError, ConfigError
from safeacc.evaluate import policy_env_kwargs
from safeacc.pretrained import (
    RL_ACTION_MAPS,
    RL_CONTROLLERS,
    RL_GEAR_DWELL_S,
    RL_REWARDS,
    RL_SHIFTS,
    checkpoint_dir,
    read_manifest,
    sha256_of,
    shipped_policies,
)
from safeacc.reproduce import (
    MASSES_KG,
    Reproduction,
    Unit,
    evaluate_unit,
    pretrained_sources,
    train_sources,
)
from safeacc.rollout import run_episode
from safeacc.safety import SafetyFilter

ROW_KEYS = {"table", "scenario", "controller", "mass_kg", "seed", "mpg", "mean_inrange_gap_m",
            "violations", "collisions"}


@pytest.fixture
def short_lead(write_cycle) -> dict:
    """Eval overrides: a 160 s lead trace starting 150 m ahead (the real cycles take ~1 min)."""
    speeds = np.clip(np.concatenate([np.linspace(0, 18, 40), np.full(80, 18.0),
                                     np.linspace(18, 0, 40)]), 0, None)
    return {"cycle": str(write_cycle(list(speeds))), "initial_gap_m": 150.0}


def test_shipped_policies_have_provenance_and_load_weights_only() -> None:
    entries = read_manifest()
    assert {"rl-ecbf", "rl-reward-shaping"} <= {e.controller for e in entries} <= set(
        RL_CONTROLLERS)
    for e in entries:
        e.verify()  # file present, sha256 as recorded
        data = load_checkpoint(e.path)  # torch.load(weights_only=True) inside
        assert data["run"]["safety"] == RL_CONTROLLERS[e.controller]
        assert data["run"]["seed"] == e.seed
        for key in ("command", "git_commit_started", "git_commit_shipped", "date", "env_steps"):
            assert e.info[key], key
        assert e.progress is not None and e.progress.is_file()
        assert e.path.stat().st_size < 2_000_000  # small policy files, not full checkpoints
    # the ECBF policy's own training log: never a violation or a collision
    for e in shipped_policies("rl-ecbf"):
        assert e.info["training"]["violations"] == 0 and e.info["training"]["collisions"] == 0


def test_tampered_shipped_policy_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "ck"
    shutil.copytree(checkpoint_dir(), folder)
    entry = shipped_policies("rl-ecbf", folder)[0]
    with open(entry.path, "ab") as fh:
        fh.write(b"x")
    with pytest.raises(CheckpointError, match="sha256"):
        shipped_policies("rl-ecbf", folder)[0].verify()
    (folder / "manifest.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="manifest"):
        read_manifest(folder)
    with pytest.raises(ConfigError, match="no shipped policies"):
        shipped_policies("pid")


def test_evaluate_rl_ecbf_defaults_to_the_shipped_policy(tmp_path: Path, short_lead) -> None:
    out = tmp_path / "e.json"
    args = ["evaluate", "--cycle", short_lead["cycle"], "--initial-gap", "150", "--json"]
    assert cli([*args[:-1], "--controller", "rl-ecbf", "--json", str(out)]) == 0
    row = json.loads(out.read_text())
    assert row["filter"] == "ecbf" and row["violations"] == 0 and row["collisions"] == 0
    assert cli([*args[:-1], "--controller", "rl-reward-shaping", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["filter"] == "none"
    assert cli(["evaluate", "--controller", "rl", "--scenario", "urban-eval"]) == 2  # needs a path


def test_evaluate_takes_the_ecbf_gains(tmp_path: Path, short_lead) -> None:
    """--k1 / --k2 reach the filter the episode runs behind and its JSON row (and change the
    episode: the PID closes in on the lead the filter brakes it against)."""
    out = tmp_path / "e.json"
    args = ["evaluate", "--cycle", short_lead["cycle"], "--initial-gap", "40", "--filter", "ecbf"]
    assert cli([*args, "--json", str(out)]) == 0
    paper = json.loads(out.read_text())
    assert cli([*args, "--k1", "0.5", "--json", str(out)]) == 0
    fast = json.loads(out.read_text())
    assert paper["filter_settings"]["k1"] == 0.2 and fast["filter_settings"]["k1"] == 0.5
    assert fast["filter_settings"]["k2"] == paper["filter_settings"]["k2"] == 5.0
    assert fast["interventions"] != paper["interventions"]


def test_batched_units_equal_scalar_episodes(short_lead) -> None:
    """A reproduce unit (all masses in one filtered vector env, one batched forward) gives
    the metrics of separate `evaluate`-style episodes."""
    ckpt = shipped_policies("rl-ecbf")[0].path
    masses = (6000.0, 9000.0)
    summaries, traces = evaluate_unit(Unit("rl-ecbf", 1, "highway-eval", masses, ckpt),
                                      short_lead)
    for mass, s, tr in zip(masses, summaries, traces, strict=True):
        env = SafetyFilter(TruckACCEnv("highway-eval", mass_kg=mass, **short_lead,
                                       **policy_env_kwargs(ckpt)))
        ref, ref_trace = run_episode(env, load_controller(ckpt), seed=0)
        assert s["mpg"] == pytest.approx(ref["mpg"], rel=1e-6)
        assert s["interventions"] == ref["interventions"]
        assert s["violations"] == ref["violations"] == 0
        np.testing.assert_allclose(tr["gap"], ref_trace["gap"], rtol=1e-6)


def test_reproduce_writes_tables_and_reuses_finished_units(tmp_path: Path, short_lead) -> None:
    out = tmp_path / "rep"
    sources = pretrained_sources(None)
    rows = Reproduction(out, sources, eval_overrides=short_lead, show_progress=False).run()
    assert all(ROW_KEYS <= set(r) for r in rows)
    t2 = [r for r in rows if r["table"] == "2"]
    t3 = [r for r in rows if r["table"] == "3"]
    shipped = {s.controller for s in sources}
    assert {(r["controller"], r["scenario"]) for r in t2} == {
        (c, s) for c in ("pid", *shipped) for s in ("highway-eval", "urban-eval")}
    assert {r["mass_kg"] for r in t2} == {9000.0}
    assert {r["mass_kg"] for r in t3} == set(MASSES_KG)
    assert all(r["violations"] == 0 and r["collisions"] == 0
               for r in rows if r["controller"] == "rl-ecbf")
    for name in ("results.json", "training.json", "README.md", "training_mpg.png",
                 "training_violations.png", "fig3_highway_seed1.png"):
        assert (out / name).is_file(), name
    readme = (out / "README.md").read_text()
    assert "Table 2" in readme and "Table 3" in readme and "(9.3)" in readme
    assert "Custom evaluation overrides" in readme  # not the paper's scenarios: said so
    first = json.loads((out / "results.json").read_text())

    again = Reproduction(out, sources, eval_overrides=short_lead, show_progress=False)
    again.run()
    units = 2 * (1 + len(sources))  # PID and each shipped policy on the two eval scenarios
    assert again.stats == {"evaluated": 0, "reused": units}
    assert json.loads((out / "results.json").read_text()) == first  # same numbers exactly

    (out / "cache" / "pid_urban-eval.json").write_text("{half a fil")  # killed mid-write
    (out / "cache" / "rl-ecbf_seed1_highway-eval.npz").unlink()
    npz = out / "cache" / "pid_highway-eval.npz"
    npz.write_bytes(npz.read_bytes()[:npz.stat().st_size // 2])  # a truncated zip
    (out / "cache" / "rl-ecbf_seed1_urban-eval.json").write_text("[1, 2]")  # JSON, not ours
    third = Reproduction(out, sources, eval_overrides=short_lead, show_progress=False, jobs=2)
    third.run()  # the four unreadable units again, in two spawned processes
    assert third.stats == {"evaluated": 4, "reused": units - 4}
    assert json.loads((out / "results.json").read_text()) == first

    entry = out / "cache" / "pid_urban-eval.json"  # readable, but a summary lost a key
    bad = json.loads(entry.read_text())
    del bad["summaries"][0]["mpg"]
    entry.write_text(json.dumps(bad))
    one = pretrained_sources(1)  # fewer seeds: the other seeds' figures must not survive
    fourth = Reproduction(out, one, eval_overrides=short_lead, show_progress=False)
    fourth.run()
    assert fourth.stats["evaluated"] == 1
    seeds = {s.seed for s in one if s.controller == "rl-ecbf"}
    assert {p.name for p in out.glob("fig3_highway_seed*.png")} == {
        f"fig3_highway_seed{k}.png" for k in seeds}


def test_package_digest_tracks_code_and_data(tmp_path: Path, monkeypatch) -> None:
    """An edit to safeacc's code or data changes the cache fingerprint; checkpoints do not."""
    import safeacc.reproduce as rep

    pkg = tmp_path / "safeacc"
    (pkg / "data" / "checkpoints").mkdir(parents=True)
    (pkg / "truck.py").write_text("MASS = 1\n")
    (pkg / "data" / "cycle.csv").write_text("time_s,speed_mps\n0,0\n")
    (pkg / "data" / "checkpoints" / "manifest.json").write_text("{}")
    monkeypatch.setattr(rep, "__file__", str(pkg / "reproduce.py"))

    def digest() -> str:
        rep.package_digest.cache_clear()
        return rep.package_digest()

    base = digest()
    (pkg / "data" / "checkpoints" / "manifest.json").write_text('{"x": 1}')
    assert digest() == base  # checkpoints are fingerprinted by their own sha256
    (pkg / "truck.py").write_text("MASS = 2\n")
    edited = digest()
    assert edited != base
    (pkg / "data" / "cycle.csv").write_text("time_s,speed_mps\n0,1\n")
    assert digest() != edited
    rep.package_digest.cache_clear()


def test_reproduce_cli_errors_are_one_line(tmp_path: Path, capsys) -> None:
    assert cli(["reproduce", "--pretrained", "--seeds", "99", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--seeds 99" in err and len(err.splitlines()) == 1
    (tmp_path / "file").write_text("")
    assert cli(["reproduce", "--pretrained", "--out", str(tmp_path / "file")]) == 2
    capsys.readouterr()
    out = tmp_path / "train"  # a bad --jobs is refused before any run trains
    assert cli(["reproduce", "--profile", "quick", "--seeds", "1", "--steps", "1", "--jobs",
                "65", "--out", str(out), "--no-progress"]) == 2
    assert "--jobs must be in 1..64" in capsys.readouterr().err
    assert not (out / "runs").exists()
    for args, msg in ((["--seeds", "101", "--profile", "quick"], "--seeds must be in 1..100"),
                      (["--pretrained", "--steps", "5"], "--steps sets the training"),
                      (["--pretrained", "--profile", "quick"], "--profile sets the training")):
        assert cli(["reproduce", *args, "--out", str(out), "--no-progress"]) == 2
        assert msg in capsys.readouterr().err
        assert not (out / "runs").exists()
    mine = tmp_path / "project"
    mine.mkdir()
    (mine / "README.md").write_text("# my notes\n")
    assert cli(["reproduce", "--pretrained", "--out", str(mine)]) == 2
    assert "did not write" in capsys.readouterr().err
    assert (mine / "README.md").read_text() == "# my notes\n"
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere" / "sub")
    assert cli(["reproduce", "--pretrained", "--out", str(tmp_path / "dangling")]) == 2
    assert "dangling symlink" in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_trains_each_controller_and_seed_then_reuses_the_runs(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    (out / "runs" / "rl-ecbf_seed0").mkdir(parents=True)  # killed before its first checkpoint
    (out / "runs" / "rl-ecbf_seed0" / "config.json").write_text("{}")
    sources = train_sources(out, "quick", seeds=1, steps=120, show_progress=False)
    assert [(s.controller, s.seed) for s in sources] == [("rl-ecbf", 0),
                                                         ("rl-reward-shaping", 0),
                                                         ("rl-ecbf-eco", 0)]
    for s in sources:
        assert s.checkpoint.is_file() and (s.checkpoint.parent / "done.json").is_file()
        data = load_checkpoint(s.checkpoint)
        assert data["run"]["safety"] == RL_CONTROLLERS[s.controller]
        assert data["env"]["reward"]["name"] == RL_REWARDS[s.controller]
        assert data["env"].get("shift", "agent") == RL_SHIFTS.get(s.controller, "agent")
        assert (data["env"].get("action_map", "truck")
                == RL_ACTION_MAPS.get(s.controller, "truck"))
        assert data["env"].get("gear_dwell_s", 0.0) == RL_GEAR_DWELL_S.get(s.controller, 0.0)
    stamp = {s.controller: sha256_of(s.checkpoint) for s in sources}
    again = train_sources(out, "quick", seeds=1, steps=120, show_progress=False)
    assert {s.controller: sha256_of(s.checkpoint) for s in again} == stamp  # not retrained
    longer = train_sources(out, "quick", seeds=1, steps=200, show_progress=False)
    for s in longer:  # asked for more steps: the finished runs resume and go on
        assert load_checkpoint(s.checkpoint)["trainer"]["env_steps"] >= 200
    with pytest.raises(ConfigError, match="profile"):
        train_sources(out, "paper", seeds=1, steps=300, show_progress=False)


def test_bound_rows_give_the_plant_and_the_filtered_headroom(tmp_path: Path,
                                                             monkeypatch) -> None:
    """The bound file's plant rows become `dp-bound` in Tables 2 and 3, its ECBF rows
    `dp-bound-ecbf` in Table 2 only, whose share of the plant's headroom the report states."""
    import safeacc.boundtable as bt
    from safeacc.report import report
    from safeacc.reproduce import bound_result_rows

    mpg = {("highway-eval", "none"): 9.0, ("urban-eval", "none"): 10.0,
           ("highway-eval", "ecbf"): 8.5, ("urban-eval", "ecbf"): 8.0}
    found = [{"scenario": sc, "mass_kg": m, "filter": f, "mpg": mpg.get((sc, f), 9.0),
              "mean_inrange_gap_m": 50.0, "violations": 0, "collisions": 0, "min_gap_m": 6.0,
              "fuel_kg": 1.0, "distance_m": 1e4, "resimulated_mpg": 9.0}
             for sc, m, f in bt.CASES]
    monkeypatch.setattr(bt, "bound_rows", lambda *a, **k: (found, "shipped"))
    rows = bound_result_rows(tmp_path)
    assert {(r["table"], r["controller"], r["filter"]) for r in rows} == {
        ("2", "dp-bound", "none"), ("3", "dp-bound", "none"), ("2", "dp-bound-ecbf", "ecbf")}
    assert len([r for r in rows if r["table"] == "3"]) == len(MASSES_KG)
    pid = [{"table": t, "scenario": sc, "controller": "pid", "mass_kg": 9000.0, "seed": None,
            "mpg": 7.0, "mean_inrange_gap_m": 60.0, "violations": 0, "collisions": 0,
            "episode_return": 100.0, "out_of_range_agent_steps": 10, "agent_steps": 100,
            "mpg_out_of_range": 7.0, "mpg_in_range": 7.0, "reward_per_step_out_of_range": 1.0,
            "reward_per_step_in_range": 1.0, "traction_energy_mj": 1.0,
            "braking_energy_mj": 1.0} for t in ("2", "3") for sc in ("highway-eval", "urban-eval")]
    text = report(rows + pid, [], {}, ["shipped"], {})
    table2 = text.split("## Table 2")[1].split("## Where")[0]
    table3 = text.split("## Table 3")[1].split("## Safety")[0]
    assert "| dp-bound-ecbf | ecbf | 8.50 |" in table2 and "| 75 % |" in table2
    assert "dp-bound-ecbf" not in table3
    # highway (8.5 - 7) / (9 - 7) = 75 %, urban (8 - 7) / (10 - 7) = 33 %
    assert "Behind the ECBF filter the bound on highway-eval is 8.50 MPG, 75 %" in text
    assert "Behind the ECBF filter the bound on urban-eval is 8.00 MPG, 33 %" in text


def test_table_cells_say_when_a_seed_had_no_value() -> None:
    """A seed never within sensor range has no mean in-range gap: the mean of the others is
    shown, marked with how many seeds it is over, not as if it were all of them."""
    from safeacc.report import _fmt, _stats

    assert _fmt(*_stats([1.0, float("nan"), 3.0])) == "2.00 ± 1.41 (n=2)"
    assert _fmt(*_stats([1.0, None, float("nan")]), 0) == "1 (n=1)"
    assert _fmt(*_stats([1.0, 3.0])) == "2.00 ± 1.41"
    assert _fmt(*_stats([float("nan")])) == "n/a"
