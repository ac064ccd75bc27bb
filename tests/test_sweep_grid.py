"""`safeacc sweep` without running trials: grid expansion, TOML parsing, trial names, the
summary's groups, and bad input (one line, exit 2, nothing written), Ray missing included."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from safeacc.cli import main
from safeacc.errors import ConfigError
from safeacc.sweep.grid import grid_from_toml, make_grid
from safeacc.sweep.summary import build_summary, markdown
from safeacc.sweep.trial import check_trial, trial_plan

GRID_TOML = """
seeds = [0, 1, 2]
safety = ["ecbf", "reward-shaping"]
reward = ["paper", "eco"]
mass_kg = [7000, 9000.5]
profile = "quick"
steps = 640
checkpoint_every = 320
set = ["min_replay=64"]
"""


def test_grid_expands_every_combination_with_names_and_groups(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text(GRID_TOML)
    grid = grid_from_toml(tmp_path / "s.toml")
    trials = grid.trials()
    assert len(trials) == 3 * 2 * 2 * 2
    names = [t.name for t in trials]
    assert len(set(names)) == len(names)
    assert "ecbf_paper_m7000_seed0" in names and "ecbf_eco_m9000.5_seed2" in names
    # reward shaping turns the paper reward into "shaping", as `safeacc train` does
    assert "reward-shaping_shaping_m7000_seed1" in names
    assert "reward-shaping_eco_m7000_seed1" in names
    t = trials[0]
    assert (t.profile, t.steps, t.checkpoint_every, t.sets) == ("quick", 640, 320,
                                                                ("min_replay=64",))
    assert {x.group for x in trials if x.seed == 0} == {x.group for x in trials}
    # the options override the file's keys
    over = grid_from_toml(tmp_path / "s.toml", {"seeds": [5], "mass_kg": [8000]}).trials()
    assert len(over) == 4 and {x.seed for x in over} == {5} and {x.mass_kg for x in over} == {
        8000.0}


def test_gear_dwell_reaches_every_trial_and_its_run(tmp_path: Path) -> None:
    trials = make_grid({"seeds": [0, 1], "gear_dwell_s": 10}).trials()
    assert {t.gear_dwell_s for t in trials} == {10.0}
    assert trials[0].to_dict()["gear_dwell_s"] == 10.0
    assert "gear_dwell_s" not in make_grid({}).trials()[0].to_dict()  # older records unchanged
    plan = trial_plan(trials[0], tmp_path / "trials" / trials[0].name)
    assert plan.env.gear_dwell_s == 10.0 and plan.env.block()["gear_dwell_s"] == 10.0


def test_obs_extras_reach_every_trial_and_its_run(tmp_path: Path) -> None:
    trials = make_grid({"seeds": [0, 1], "obs_extras": ["lead_accel"]}).trials()
    assert {t.obs_extras for t in trials} == {("lead_accel",)}
    assert trials[0].to_dict()["obs_extras"] == ["lead_accel"]
    assert "obs_extras" not in make_grid({}).trials()[0].to_dict()  # older records unchanged
    plan = trial_plan(trials[0], tmp_path / "trials" / trials[0].name)
    assert plan.env.obs_extras == ("lead_accel",)
    assert plan.env.block()["obs_extras"] == ["lead_accel"]


def test_truck_reaches_every_trial_and_its_run(tmp_path: Path, monkeypatch) -> None:
    """A relative truck file is recorded absolute (a cluster worker runs elsewhere)."""
    from importlib import resources

    (tmp_path / "draggy.json").write_text(
        (resources.files("safeacc") / "data" / "trucks" / "clemson_amt.json").read_text())
    monkeypatch.chdir(tmp_path)
    trials = make_grid({"seeds": [0, 1], "truck": "draggy.json"}).trials()
    want = str((tmp_path / "draggy.json").resolve())
    assert {t.truck for t in trials} == {want} and trials[0].to_dict()["truck"] == want
    assert "truck" not in make_grid({}).trials()[0].to_dict()  # older records unchanged
    plan = trial_plan(trials[0], tmp_path / "trials" / trials[0].name)
    assert plan.env.truck == want and plan.env.block()["truck"]["name"] == want


def test_defaults_and_shaping_duplicates() -> None:
    (t,) = make_grid({}).trials()
    assert (t.name, t.safety, t.reward, t.seed, t.mass_kg) == ("ecbf_paper_seed0", "ecbf",
                                                               "paper", 0, None)
    with pytest.raises(ConfigError, match="names two trials alike"):
        make_grid({"safety": ["reward-shaping"], "reward": ["paper", "shaping"]}).trials()


@pytest.mark.parametrize(("raw", "match"), [
    ({"seed": [0]}, "unknown key"),
    ({"seeds": [-1]}, "seeds must be an integer >= 0"),
    ({"seeds": ["a"]}, "seeds must be an integer"),
    ({"seeds": []}, "empty list"),
    ({"seeds": [1, 1]}, "repeated"),
    ({"safety": ["ecbff"]}, "unknown safety mode 'ecbff'"),
    ({"reward": ["nosuch"]}, "unknown reward 'nosuch'"),
    ({"mass_kg": ["heavy"]}, "mass_kg must be a number"),
    ({"profile": "slow"}, "unknown profile"),
    ({"steps": 0}, "steps must be an integer >= 1"),
    ({"steps": True}, "steps must be an integer"),
    ({"set": [3]}, "set must be a string"),
    ({"gear_dwell_s": -1}, "gear_dwell_s must be a number >= 0"),
    ({"gear_dwell_s": "10"}, "gear_dwell_s must be a number"),
    ({"seeds": [2**62]}, "seeds must be at most 2147483647"),
    ({"profile": ["quick"]}, "unknown profile"),
    ({"profile": {"a": 1}}, "unknown profile"),
    ({"obs_extras": "lead_accel"}, "obs_extras must be a list of names"),
    ({"obs_extras": ["jerk"]}, "obs_extras: unknown observation extra 'jerk'"),
    ({"obs_extras": ["lead_accel", "lead_accel"]}, "obs_extras: observation extras repeat"),
    ({"truck": "no_such_truck"}, "truck: unknown truck 'no_such_truck'"),
    ({"truck": ["clemson_amt"]}, "truck must be a preset name or a JSON file"),
])
def test_bad_grid_values(raw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        make_grid(raw, "g").trials()


def test_invalid_combinations_are_refused_before_training(tmp_path: Path) -> None:
    def check(raw: dict) -> None:
        for t in make_grid(raw).trials():
            check_trial(t, tmp_path / "trials" / t.name)

    with pytest.raises(ConfigError, match="has no filter"):
        check({"safety": ["reward-shaping"], "filter_set": ["k1=0.3"]})
    with pytest.raises(ConfigError, match="mass_kg"):
        check({"mass_kg": [50_000]})
    with pytest.raises(ConfigError, match="--set"):
        check({"set": ["nope=1"]})
    with pytest.raises(ConfigError, match="gear_dwell_s"):
        check({"gear_dwell_s": 1e4})
    assert not (tmp_path / "trials").exists() or not any((tmp_path / "trials").iterdir())


def test_summary_groups_mean_and_std_over_seeds(tmp_path: Path) -> None:
    trials = [(t, tmp_path / t.name) for t in make_grid({"seeds": [0, 1]}).trials()]

    def record(mpg: float) -> dict:
        ev = {sc: {"mpg": mpg, "mean_inrange_gap_m": 40.0, "violations": 0, "collisions": 0,
                   "min_gap_m": 9.0, "episode_return": 1.0}
              for sc in ("highway-eval", "urban-eval")}
        block = {"checkpoint": "checkpoint_000000320.pt", "mpg": mpg, "collisions": 0,
                 "violations": 0, "episode_return": 1.0, "eval": ev}
        return {"done": {"env_steps": 320, "violations": 0, "collisions": 0},
                "eval": {"final": block, "selected": block}}

    summary = build_summary(trials, [record(6.0), record(8.0)])
    (g,) = summary["groups"]
    assert g["group"] == "ecbf_paper" and g["seeds"] == [0, 1]
    assert g["selected_hwy_mpg"]["mean"] == pytest.approx(7.0)
    assert g["selected_hwy_mpg"]["std"] == pytest.approx(2 ** 0.5)
    assert "7.00 ± 1.41" in markdown(summary)
    assert "overridden" not in markdown(summary) and summary["eval_overrides"] == {}
    # --eval-cycle replaces every validation and eval lead: the summary says so
    over = build_summary(trials, [record(6.0), record(8.0)], {"cycle": "my_lead.csv"})
    assert over["eval_overrides"] == {"cycle": "my_lead.csv"}
    assert "overridden**: cycle = my_lead.csv" in markdown(over)


def _run_cli(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code  # type: ignore[assignment]
    out, err = capsys.readouterr()
    assert "Traceback" not in err + out
    return code, err


def test_missing_ray_says_how_to_install_it(tmp_path: Path, monkeypatch,
                                            capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    code, err = _run_cli(["sweep", "--seeds", "0", "--out", str(tmp_path / "s")], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "pip install -e '.[sweep]'" in lines[0]
    assert not (tmp_path / "s").exists()


def bad_cases(d: Path) -> list[tuple[str, list[str]]]:
    sw = ["sweep", "--no-progress", "--out", str(d / "out")]
    (d / "unknown.toml").write_text('seeds = [0]\nsafty = ["ecbf"]\n')
    (d / "broken.toml").write_text('seeds = [0\n')
    (d / "types.toml").write_text('seeds = "zero"\n')
    (d / "file").write_text("x")
    return [
        ("seeds-text", [*sw, "--seeds", "0,a"]),
        ("seeds-empty-part", [*sw, "--seeds", "0,,1"]),
        ("seeds-negative", [*sw, "--seeds", "-1"]),
        ("safety-unknown", [*sw, "--safety", "ecbf,magic"]),
        ("reward-unknown", [*sw, "--reward", "nosuch"]),
        ("mass-text", [*sw, "--mass", "heavy"]),
        ("mass-implausible", [*sw, "--mass", "90000"]),
        ("profile-unknown", [*sw, "--profile", "slow"]),
        ("steps-0", [*sw, "--steps", "0"]),
        ("cpus-0", [*sw, "--cpus-per-trial", "0"]),
        ("cpus-more-than-cores", [*sw, "--cpus-per-trial", "200"]),
        ("retries-negative", [*sw, "--max-retries", "-1"]),
        ("filter-with-shaping", [*sw, "--safety", "reward-shaping", "--filter-set", "k1=0.3"]),
        ("set-unknown", [*sw, "--set", "nope=1"]),
        ("toml-missing", [*sw, "--grid", str(d / "nope.toml")]),
        ("toml-unknown-key", [*sw, "--grid", str(d / "unknown.toml")]),
        ("toml-broken", [*sw, "--grid", str(d / "broken.toml")]),
        ("toml-bad-type", [*sw, "--grid", str(d / "types.toml")]),
        ("toml-is-dir", [*sw, "--grid", str(d)]),
        ("eval-cycle-unknown", [*sw, "--eval-cycle", "moon"]),
        ("address-nobody-there", [*sw, "--address", "127.0.0.1:1"]),
        ("address-bad-port", [*sw, "--address", "127.0.0.1:http"]),
        ("out-is-file", ["sweep", "--no-progress", "--out", str(d / "file")]),
        ("out-unwritable", ["sweep", "--no-progress", "--out", "/sys/safeacc_sweep"]),
    ]


CASES = [
    "seeds-text", "seeds-empty-part", "seeds-negative", "safety-unknown", "reward-unknown",
    "mass-text", "mass-implausible", "profile-unknown", "steps-0", "cpus-0", "cpus-more-than-cores",
    "retries-negative", "filter-with-shaping", "set-unknown", "toml-missing",
    "toml-unknown-key", "toml-broken", "toml-bad-type", "toml-is-dir", "eval-cycle-unknown",
    "address-nobody-there", "address-bad-port", "out-is-file", "out-unwritable"]


@pytest.mark.parametrize("case", CASES)
def test_sweep_bad_input_is_one_line_exit_2(case: str, tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("ray")  # without Ray every case is the install hint (tested above)
    argv = dict(bad_cases(tmp_path))[case]
    code, err = _run_cli(argv, capsys)
    lines = [x for x in err.splitlines() if x.strip()]
    assert code == 2, (case, err)
    assert len(lines) == 1 and lines[0].startswith(("safeacc: error:", "usage:")), (case, err)
    assert not (tmp_path / "out").exists(), case


def test_every_bad_case_is_parametrized(tmp_path: Path) -> None:
    assert [c[0] for c in bad_cases(tmp_path)] == CASES


def test_mass_axis_trains_at_a_fixed_mass_in_process(tmp_path: Path) -> None:
    """The in-process path (reproduce without Ray): a mass trial's envs, its resume check."""
    from safeacc.sweep.runner import run_trials
    from safeacc.sweep.trial import completed

    (spec,) = make_grid({"mass_kg": [7000], "steps": 64, "checkpoint_every": 32,
                         "set": ["max_episode_steps=10", "min_replay=32"]}).trials()
    run = tmp_path / "trials" / spec.name
    (rec,) = run_trials([(spec, run)], evaluate=False, show_progress=False, use_ray=False)
    assert rec["done"]["env_steps"] == 64 and rec["done"]["resumed_from"] == 0
    config = __import__("json").loads((run / "config.json").read_text())
    for sc in config["env"]["scenarios"].values():
        assert sc["mass_kg"] == 7000.0 and sc["mass_change_interval_s"] == 0.0
    assert completed(spec, run, evaluate=False) is not None
    longer = make_grid({"mass_kg": [7000], "steps": 96, "checkpoint_every": 32,
                        "set": ["max_episode_steps=10", "min_replay=32"]}).trials()[0]
    check_trial(longer, run)  # resumable with more steps
    other = type(longer)(**{**longer.__dict__, "mass_kg": 8000.0, "dirname": run.name})
    with pytest.raises(ConfigError, match="mass"):
        check_trial(other, run)
    same_steps = type(spec)(**{**spec.__dict__, "mass_kg": 8000.0, "dirname": run.name})
    with pytest.raises(ConfigError, match="mass"):  # finished: still checked, not reused
        check_trial(same_steps, run)


def test_a_rerun_must_state_every_setting_the_trial_was_trained_with(tmp_path: Path) -> None:
    """Keys left out of a re-run take their defaults, which must match the trained run too
    (plan_run alone compares only what is given); fewer steps than trained are refused."""
    from safeacc.sweep.runner import run_trials

    base = {"steps": 64, "checkpoint_every": 32, "set": ["max_episode_steps=10", "min_replay=32"]}
    trained = {**base, "scenario": ["urban-train"], "obs_extras": ["lead_accel"],
               "reward_set": ["w_v=0.5"], "filter_set": ["k1=0.3"]}
    (spec,) = make_grid(trained).trials()
    run = tmp_path / "trials" / spec.name
    (rec,) = run_trials([(spec, run)], evaluate=False, show_progress=False, use_ray=False)
    assert rec["done"]["env_steps"] == 64
    check_trial(spec, run)  # the same settings: served
    for left_out, names in (("scenario", "scenarios"), ("obs_extras", "env.obs_extras"),
                            ("reward_set", "env.reward"), ("filter_set", "env.filter")):
        again = make_grid({k: v for k, v in trained.items() if k != left_out}).trials()[0]
        with pytest.raises(ConfigError, match=f"other settings than trial .*{names}"):
            check_trial(again, run)
    with pytest.raises(ConfigError, match="trained to 64 env steps, more than the 32 asked"):
        check_trial(make_grid({**trained, "steps": 32}).trials()[0], run)
    # a re-run with a setting plan_run compares: named as the trial, not as "--resume"
    with pytest.raises(ConfigError, match=f"^trial {spec.name} .*profile paper") as exc:
        check_trial(make_grid({**trained, "profile": "paper"}).trials()[0], run)
    assert "--resume" not in str(exc.value)


def test_summary_keeps_every_groups_numbers_when_the_first_trial_failed(tmp_path: Path) -> None:
    trials = [(t, tmp_path / t.name) for t in make_grid({"seeds": [0, 1, 2]}).trials()]
    ev = {"final": {"checkpoint": "p.pt", "mpg": 8.0, "collisions": 0,
                    "eval": {sc: {"mpg": mpg, "mean_inrange_gap_m": 40.0, "violations": 0,
                                  "collisions": 0}
                             for sc, mpg in (("highway-eval", 8.0), ("urban-eval", 7.0))}}}
    records = [{"error": "trial ecbf_paper_seed0: boom"},
               {"done": {"env_steps": 100, "violations": 0, "collisions": 0}, "eval": ev},
               {"done": {"env_steps": 300, "violations": 0, "collisions": 0}, "eval": ev}]
    (group,) = build_summary(trials, records)["groups"]
    assert group["seeds"] == [1, 2]
    assert group["final_hwy_mpg"]["mean"] == 8.0 and group["final_hwy_mpg"]["n"] == 2
    assert group["env_steps"]["mean"] == 200.0
