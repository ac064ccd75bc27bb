"""A user's own truck file through the CLI: evaluate, train (recorded, restored, checked by
sha256 on evaluation and resume) and stress drive it, not the shipped preset."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import pytest

from safeacc import cli
from safeacc.agents.checkpoint import load_checkpoint

TINY = ["--set=hidden_sizes=32,32", "--set=num_samples=4", "--set=batch_size=4",
        "--set=retrace_steps=5", "--set=num_envs=2", "--set=replay_capacity=2000",
        "--set=min_replay=40", "--set=steps_per_iteration=10", "--set=updates_per_iteration=2",
        "--set=max_episode_steps=70", "--set=torch_threads=1", "--set=target_update_period=10"]


def draggy_truck(path: Path, drag: float = 1.2) -> Path:
    """The preset with a larger drag coefficient (more fuel at the same speed)."""
    d = json.loads((resources.files("safeacc") / "data" / "trucks" / "clemson_amt.json")
                   .read_text())
    d["body"]["drag_coefficient"] = drag
    path.write_text(json.dumps(d))
    return path


def _evaluate(tmp_path: Path, *extra: str) -> dict:
    out = tmp_path / "e.json"
    if out.exists():
        out.unlink()
    assert cli.main(["evaluate", "--scenario", "highway-eval", "--cycle", "hwfet",
                     "--json", str(out), *extra]) == 0
    return json.loads(out.read_text())


def test_evaluate_drives_the_given_truck(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    truck = draggy_truck(tmp_path / "draggy.json")
    preset = _evaluate(tmp_path, "--controller", "pid")
    assert "clemson_amt" in capsys.readouterr().out  # the printed table names the truck
    own = _evaluate(tmp_path, "--controller", "pid", "--truck", str(truck))
    assert "draggy.json" in capsys.readouterr().out
    assert preset["truck"]["name"] == "clemson_amt" and preset["checkpoint"] is None
    assert preset["scenario_settings"]["cycle"] == "hwfet"  # every setting that ran
    assert own["truck"]["name"] == str(truck.resolve())
    assert own["mpg"] < preset["mpg"] - 0.3  # 50 % more drag on a highway cycle


@pytest.mark.parametrize("bad", ["no_such_truck", "missing.json"])
def test_unknown_truck_is_one_line(tmp_path: Path, bad: str,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    for cmd in (["evaluate", "--scenario", "urban-eval"], ["stress"], ["certify"],
                ["train", "--out", str(tmp_path / "r")]):
        assert cli.main([*cmd, "--truck",
                         str(tmp_path / bad) if bad.endswith("json") else bad]) == 2
        err = capsys.readouterr().err
        assert "unknown truck" in err and "Traceback" not in err


def test_trained_truck_is_recorded_restored_and_checked(tmp_path: Path) -> None:
    truck = draggy_truck(tmp_path / "draggy.json")
    run = tmp_path / "run"
    base = ["train", "--no-progress", *TINY, "--out", str(run)]
    assert cli.main([*base, "--steps", "30", "--truck", str(truck)]) == 0
    ckpt = run / "policy.pt"
    assert load_checkpoint(ckpt)["env"]["truck"]["name"] == str(truck.resolve())
    # evaluation restores the truck from the checkpoint, from any directory
    row = _evaluate(tmp_path, "--controller", "rl", "--checkpoint", str(ckpt))
    assert row["truck"]["name"] == str(truck.resolve())
    # a resume may not change it
    assert cli.main([*base, "--steps", "60", "--resume", "--truck", "clemson_amt"]) == 2
    # the file changed since training: refused on evaluation and resume, unless --truck says
    draggy_truck(truck, drag=1.0)
    assert cli.main(["evaluate", "--controller", "rl", "--checkpoint", str(ckpt),
                     "--scenario", "urban-eval"]) == 2
    assert cli.main([*base, "--steps", "60", "--resume"]) == 2
    assert cli.main(["select", str(run), "--episodes", "1", "--last", "1"]) == 2  # as evaluate
    row = _evaluate(tmp_path, "--controller", "rl", "--checkpoint", str(ckpt),
                    "--truck", "clemson_amt")
    assert row["truck"]["name"] == "clemson_amt"
    # the bound's CLI checks the scenario (mass) on the truck its RL reference drives
    from safeacc.cli.bound import reference_truck

    draggy_truck(truck)  # back to the file trained on
    assert reference_truck(str(ckpt)) == str(truck.resolve())
    assert reference_truck("pid") is None and reference_truck("rl-ecbf") is None


def test_a_preset_is_the_packages_own_and_a_malformed_gear_list_is_one_line(
        tmp_path: Path) -> None:
    """A checkpoint naming a preset is not refused when the preset's text changed (the
    package's data, like its code); scalar or nested gear ratios were a TypeError."""
    from safeacc.evaluate import checkpoint_truck

    assert checkpoint_truck("x.pt", {"name": "clemson_amt", "sha256": "0" * 64}) == "clemson_amt"
    d = json.loads((resources.files("safeacc") / "data" / "trucks" / "clemson_amt.json")
                   .read_text())
    for bad in (3.0, [[4.0], [2.0]]):
        d["transmission"]["gear_ratios"] = bad
        f = tmp_path / "odd.json"
        f.write_text(json.dumps(d))
        assert cli.main(["evaluate", "--scenario", "urban-eval", "--truck", str(f)]) == 2
        from safeacc.errors import ConfigError
        from safeacc.truck import load_truck

        with pytest.raises(ConfigError, match="gear_ratios must be a list of numbers"):
            load_truck(f)


def test_stress_drives_the_given_truck(tmp_path: Path) -> None:
    truck = draggy_truck(tmp_path / "draggy.json")
    out = tmp_path / "s.json"
    assert cli.main(["stress", "--quiet", "--episodes", "1", "--cycle", "udds", "--mass",
                     "9000", "--max-steps", "20", "--truck", str(truck), "--json",
                     str(out)]) == 0
    rec = json.loads(out.read_text())
    assert rec["config"]["truck"] == rec["truck"]["name"] == str(truck.resolve())
    assert len(rec["truck"]["sha256"]) == 64


def test_bound_uses_one_truck_for_reference_dp_and_resimulation(tmp_path: Path) -> None:
    """With --truck, the PID reference, the DP's model and the re-simulation all drive it:
    the DP's price of the reference's own trajectory stays within a few % of the reference's
    MPG (a DP on the preset would price the draggy truck's run ~10 % too frugal)."""
    from safeacc.cycles import load_cycle

    c = load_cycle("hwfet")
    keep = c.time_s <= 120
    cyc = tmp_path / "hw120.csv"
    cyc.write_text("time_s,speed_mps\n" + "".join(
        f"{a:g},{b:.4f}\n" for a, b in zip(c.time_s[keep], c.speed_mps[keep], strict=True)))
    truck = draggy_truck(tmp_path / "draggy.json", drag=1.6)
    rows = {}
    for name, extra in (("preset", []), ("own", ["--truck", str(truck)])):
        out = tmp_path / f"{name}.json"
        assert cli.main(["bound", "--quiet", "--cycle", str(cyc), "--v-set", "25", "--mass",
                         "9000", "--initial-gap", "60", "--dt", "1", "--dv", "0.2", "--dd", "1",
                         "--json", str(out), *extra]) == 0
        rows[name] = json.loads(out.read_text())
    own, preset = rows["own"], rows["preset"]
    assert own["truck"]["name"] == str(truck.resolve())
    assert preset["truck"]["name"] == "clemson_amt"
    assert own["reference_mpg"] < preset["reference_mpg"] - 0.2
    for r in rows.values():
        assert abs(r["dp_model_bias"]) < 0.03
        assert abs(r["resimulated_vs_dp"]) < 0.03


def test_a_recorded_truck_file_now_refused_says_so(tmp_path: Path) -> None:
    """A checkpoint's truck file that is there but refused (by a stricter loader) was reported
    as "not there (restore the file ...)"; it names the refusal now."""
    from safeacc.errors import CheckpointError
    from safeacc.evaluate import checkpoint_truck

    truck = draggy_truck(tmp_path / "slip.json")
    d = json.loads(truck.read_text())
    d["body"]["wheel_radius_m"] = 498.0  # mm
    truck.write_text(json.dumps(d))
    with pytest.raises(CheckpointError, match="which is refused now: .*wheel_radius_m = 498"):
        checkpoint_truck("ck.pt", {"name": str(truck), "sha256": "0" * 64})
    with pytest.raises(CheckpointError, match="which is not there"):
        checkpoint_truck("ck.pt", {"name": str(tmp_path / "gone.json"), "sha256": "0" * 64})
