"""The smaller items of issue 15 (item 6), in the library: seeds, strict JSON, a BOM, empty
names, a checkpoint the PID cannot use, and a run config with checkpoint_every 0."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from safeacc.cli import main
from safeacc.cycles import load_cycle, read_cycle_csv
from safeacc.errors import ConfigError, CycleFormatError, UnknownNameError
from safeacc.evaluate import evaluate, make_controller, make_env
from safeacc.safety.stress import StressConfig
from safeacc.training.config import RunSettings
from safeacc.training.runs import plan_run


def test_a_bom_csv_loads(tmp_path: Path) -> None:
    path = tmp_path / "bom.csv"
    path.write_bytes("\ufefftime_s,speed_mps\r\n0,0\r\n1,2.5\r\n2,2.5\r\n".encode())
    c = load_cycle(str(path))
    np.testing.assert_array_equal(c.speed_mps, [0.0, 2.5, 2.5])
    assert read_cycle_csv("x.csv", text="\ufefftime_s,speed_mps\n0,0\n1,1\n").duration_s == 1.0


@pytest.mark.parametrize("spec", ["udds+", "+udds", "udds++hwfet", " + "])
def test_empty_part_of_a_joined_cycle(spec: str) -> None:
    with pytest.raises(UnknownNameError, match="empty name around"):
        load_cycle(spec)


def test_a_directory_is_not_a_cycle(tmp_path: Path) -> None:
    with pytest.raises(CycleFormatError, match="is a directory"):
        load_cycle(str(tmp_path))


def test_negative_seeds_are_refused() -> None:
    env = make_env("urban-eval")
    with pytest.raises(ConfigError, match="seed"):
        evaluate("pid", env, seed=-1)
    with pytest.raises(ConfigError, match="seed"):
        StressConfig(seed=-1)
    with pytest.raises(ConfigError, match="seed"):
        RunSettings(seed=-1)


def test_pid_takes_no_checkpoint() -> None:
    with pytest.raises(ConfigError, match="pid controller takes none"):
        make_controller("pid", make_env("urban-eval"), "some.pt")


def test_evaluate_json_is_strict(tmp_path: Path, write_cycle, capsys) -> None:
    """A lead never in range: the in-range gap is NaN in the row; the file says null and the
    table "n/a", with a caption saying why."""
    out = tmp_path / "e.json"
    lead = write_cycle([10.0] * 12)
    assert main(["evaluate", "--cycle", str(lead), "--initial-gap", "50000", "--json",
                 str(out)]) == 0
    table = capsys.readouterr().out
    assert "nan" not in table and "n/a" in table and "never within sensor range" in table
    text = out.read_text()

    def refuse(token: str) -> None:
        raise ValueError(f"non-strict JSON token {token}")

    row = json.loads(text, parse_constant=refuse)
    assert row["mean_inrange_gap_m"] is None and "NaN" not in text and "Infinity" not in text


@pytest.mark.parametrize("kw,match", [
    ({"scenarios": [""]}, "empty scenario name"), ({"scenarios": ["urban-train", " "]}, "empty"),
    ({"seed": -1}, "--seed"), ({"steps": 0}, "--steps"), ({"checkpoint_every": 0}, "--checkpoint"),
    ({"steps": 2.5}, "--steps")])
def test_plan_run_refuses(tmp_path: Path, kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        plan_run(tmp_path / "run", **kw)


def test_resume_refuses_checkpoint_every_0_in_its_config(tmp_path: Path) -> None:
    """A config.json with checkpoint_every 0 gave ZeroDivisionError on resume."""
    plan = plan_run(tmp_path / "run")
    run = plan.settings.to_dict()
    run["checkpoint_every"] = 0
    plan.out.mkdir()
    (plan.out / "config.json").write_text(json.dumps({
        "run": run, "agent": plan.agent.to_dict(), "loop": plan.loop.to_dict(),
        "env": plan.env.block()}))
    with pytest.raises(ConfigError, match="checkpoint_every must be an integer >= 1"):
        plan_run(plan.out, resume=True)


# ---------------------------------------------------------------- beyond the list
def test_truck_preset_with_nan_or_wrong_types(tmp_path: Path) -> None:
    """json.loads reads NaN: a preset with one would make every result NaN; a list where a
    dict belongs or text where a number belongs gave raw TypeError / ValueError."""
    from importlib import resources

    from safeacc.truck import load_truck

    text = (resources.files("safeacc") / "data" / "trucks" / "clemson_amt.json").read_text()
    good = json.loads(text)
    for edit, match in ((lambda d: d["body"].update(frontal_area_m2=float("nan")), "frontal"),
                        (lambda d: d.update(body=[1, 2]), "'body' must be a JSON object"),
                        (lambda d: d["body"].update(drag_coefficient="x"),
                         "drag_coefficient must be a number"),
                        (lambda d: d["transmission"].update(final_drive_efficiency=1.5),
                         "final_drive_efficiency")):
        d = json.loads(text)
        edit(d)
        path = tmp_path / "t.json"
        path.write_text(json.dumps(d))
        with pytest.raises(ConfigError, match=match):
            load_truck(path)
    assert good["body"]["mass_range_kg"] == [5000, 10000]


@pytest.mark.parametrize("kw", [{"k1": "abc"}, {"z0_m": "x"}, {"margin_m": [1, 2]},
                                {"step_guard": 2.5}, {"step_guard": "yes"},
                                {"barrier": "stopping", "alpha": "x"},
                                {"barrier": "stopping", "mass_step_kg": 1e-9},
                                {"barrier": "stopping", "grade_step": 1e-6},
                                {"barrier": "stopping", "du_mps": 1e-9},
                                {"barrier": "stopping", "lead_decel_mps2": 1e-300}])
def test_filter_settings_are_numbers_in_range(kw: dict) -> None:
    from safeacc.safety import make_filter

    with pytest.raises(ConfigError):
        make_filter(**kw)


def test_vector_reset_pins_are_plausible() -> None:
    from safeacc.envs import TruckACCVecEnv

    vec = TruckACCVecEnv(2, "urban-eval")
    with pytest.raises(ConfigError, match="mass_kg 1e\\+09 kg"):
        vec.reset(seed=0, options={"mass_kg": [9000.0, 1e9]})
    with pytest.raises(ConfigError, match="initial_gap_m"):
        vec.reset(seed=0, options={"initial_gap_m": 1e12})
    vec.reset(seed=0, options={"mass_kg": [5000.0, 10000.0]})


def test_stress_config_checks_its_filter_before_the_workers() -> None:
    with pytest.raises(ConfigError, match="margin"):
        StressConfig(barrier_kwargs={"margin_m": -1.0})
    with pytest.raises(ConfigError, match="no options \\['nope'\\]"):
        StressConfig(barrier_kwargs={"nope": 1.0})
    with pytest.raises(ConfigError, match="barrier options"):
        StressConfig(barrier="stopping", barrier_kwargs={"nope": 1.0})


def test_loop_caps() -> None:
    from safeacc.training.config import LoopConfig

    with pytest.raises(ConfigError, match="replay_capacity"):
        LoopConfig(replay_capacity=10**12)
    with pytest.raises(ConfigError, match="num_envs"):
        LoopConfig(num_envs=100_000)


def test_main_returns_argparse_codes(capsys: pytest.CaptureFixture) -> None:
    assert main(["--help"]) == 0
    assert main(["stress", "--episodes", "0"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("safeacc: error:")


def test_select_names_a_missing_run_or_a_file(tmp_path) -> None:
    """`safeacc select PATH` says what is wrong with PATH (was "no checkpoints in PATH")."""
    from safeacc.selection import run_candidates

    with pytest.raises(ConfigError, match="run directory .* does not exist"):
        run_candidates(tmp_path / "nope", 8)
    (tmp_path / "f").write_text("")
    with pytest.raises(ConfigError, match="is a file, not a run directory"):
        run_candidates(tmp_path / "f", 8)
    with pytest.raises(ConfigError, match="no checkpoints in"):
        run_candidates(tmp_path, 8)


@pytest.mark.parametrize(("edit", "match"), [
    (lambda d: d["engine"]["torque_curve"].update(
        engine_speed_rpm=d["engine"]["torque_curve"]["engine_speed_rpm"][::-1]),
     "torque_curve.engine_speed_rpm must be >= 2 strictly increasing"),
    (lambda d: d["engine"]["fuel_map"].update(
        engine_torque_nm=d["engine"]["fuel_map"]["engine_torque_nm"][::-1]),
     "fuel_map.engine_torque_nm must be >= 2 strictly increasing"),
    (lambda d: d["transmission"]["gear_efficiency"].update(engine_speed_rpm=[1000.0]),
     "gear_efficiency.engine_speed_rpm must be >= 2"),
    (lambda d: d["engine"]["torque_curve"].update(
        max_torque_nm=d["engine"]["torque_curve"]["max_torque_nm"][:-1]),
     "torque curve must give each torque"),
    (lambda d: d["engine"]["fuel_map"].update(fuel_rate_g_s_by_torque_then_speed=[
        [-1.0] * len(r) for r in d["engine"]["fuel_map"]["fuel_rate_g_s_by_torque_then_speed"]]),
     "fuel_map_g_s"),
    (lambda d: d["body"].update(mass_range_kg=[9000, 9000]), "mass range must be"),
    (lambda d: d["transmission"].update(gear_ratios=[3.0]), "fewer than 2 gears"),
    (lambda d: d["body"].update(wheel_radius_m=10**400), "wheel_radius_m is out of range$"),
])
def test_truck_tables_are_checked(tmp_path: Path, edit, match: str) -> None:
    """A truck file whose maps would interpolate to garbage (reversed or one-point axes,
    ragged torque curve, negative fuel, a zero-width mass range, one gear) is refused."""
    from importlib import resources

    from safeacc.truck import load_truck

    d = json.loads((resources.files("safeacc") / "data" / "trucks" / "clemson_amt.json")
                   .read_text())
    edit(d)
    path = tmp_path / "t.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ConfigError, match=match):
        load_truck(path)


def test_cycle_edges(tmp_path: Path) -> None:
    """A DriveCycle must start at 0 s; samples exactly 1 ms apart are allowed; a long join
    of shipped names is not mistaken for a path; a '+' path is refused among several."""
    from safeacc.cycles import DriveCycle, check_cycle, load_cycle
    from safeacc.errors import CycleFormatError
    from safeacc.evaluate import make_env

    with pytest.raises(CycleFormatError, match="start at 0 s, got 500 s"):
        check_cycle(DriveCycle("late", np.array([500.0, 501.0]), np.array([0.0, 1.0])))
    (tmp_path / "ms.csv").write_text("time_s,speed_mps\n0,0\n0.001,0\n0.002,0\n")
    assert len(load_cycle(tmp_path / "ms.csv").time_s) == 3
    assert load_cycle("+".join(["hwfet"] * 30)).duration_s > 20_000
    plus = tmp_path / "a+b.csv"
    plus.write_text("time_s,speed_mps\n0,0\n1,1\n2,2\n")
    assert load_cycle(plus).duration_s == 2.0
    with pytest.raises(ConfigError, match="with '\\+' in its name can only be the one"):
        make_env(cycles=[str(plus), "hwfet"])


def test_evaluate_reports_the_mass_driven_not_the_scenarios_range(write_cycle) -> None:
    """On a training scenario (mass drawn from 5-10 t, changed within the episode) the row's
    mass_kg was the range [5000, 10000]; it is the mass driven at the start, with the range
    the episode went through when it changed (session 29)."""
    from safeacc.envs.acc import TruckACCEnv
    from safeacc.evaluate import evaluate

    lead = write_cycle([15.0] * 200)
    env = TruckACCEnv("highway-train", cycle=str(lead), mass_change_interval_s=30.0)
    row, _ = evaluate("pid", env, seed=3)
    assert isinstance(row["mass_kg"], float) and 5000.0 <= row["mass_kg"] <= 10000.0
    lo, hi = row["mass_kg_range_driven"]
    assert 5000.0 <= lo <= row["mass_kg"] <= hi <= 10000.0 and lo < hi
    assert row["scenario_settings"]["mass_kg"] == [5000.0, 10000.0]
    fixed, _ = evaluate("pid", TruckACCEnv("highway-train", cycle=str(lead), mass_kg=9000.0))
    assert fixed["mass_kg"] == 9000.0 and "mass_kg_range_driven" not in fixed


def test_a_mistyped_set_key_suggests_the_field() -> None:
    from safeacc.agents.config import HMPOConfig
    from safeacc.settings import parse_override

    with pytest.raises(ConfigError, match="did you mean batch_size"):
        parse_override("batch_sise=32", [HMPOConfig])
    with pytest.raises(ConfigError, match="got 'zzzz=1'$"):  # nothing close: no guess
        parse_override("zzzz=1", [HMPOConfig])


def test_select_prints_na_for_a_policy_never_in_range() -> None:
    from safeacc.cli.select import _gap

    assert _gap(float("nan")).strip() == "n/a" and _gap(93.14) == "  93.1"


@pytest.mark.parametrize("field, value, message", [
    ("kp_speed", -0.4, "kp_speed must be a finite number >= 0, got -0.4"),
    ("t_headway_s", float("nan"), "t_headway_s must be a finite number >= 0, got nan"),
    ("accel_max", 0.0, "accel_max must be a finite number > 0"),
    ("kd_gap", True, "kd_gap must be a finite number >= 0, got True"),
    ("kp_gap", "0.04", "kp_gap must be a finite number >= 0, got '0.04'"),
    ("min_dwell_s", float("inf"), "min_dwell_s must be a finite number"),
])
def test_pid_gains_are_checked(field: str, value: object, message: str) -> None:
    """PIDGains took any value: a negative gain or a NaN headway drove silently (session 30)."""
    from dataclasses import replace

    from safeacc.controllers.pid import PIDGains

    with pytest.raises(ConfigError, match=f"^PID gains: {message}"):
        replace(PIDGains(), **{field: value})
    assert replace(PIDGains(), **{field: 0.5 if field != "kd_gap" else 0.3})  # a valid value
    assert replace(PIDGains(), **{field: np.int64(1)})  # numpy's numbers are numbers
