"""The economy gearbox (`safeacc.shifting`, `ACCBatch(shift="economy")`): it picks the frugal
gear for the agent's wheel torque by the PID's rules, keeps that torque, is env state that a
resume continues, and is recorded, resumed and evaluated with like every env setting."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safeacc import cli
from safeacc.envs import ACCBatch, TruckACCEnv, get_scenario
from safeacc.envs.actions import economy_actions
from safeacc.errors import ConfigError
from safeacc.shifting import ShiftRules, economy_shift
from safeacc.sweep.grid import make_grid
from safeacc.sweep.trial import trial_plan

NEVER, NONE = np.full(3, np.inf), np.zeros(3, dtype=np.int64)


def cruising_core(gear: int, v: float = 25.0, n: int = 3) -> ACCBatch:
    core = ACCBatch(n, get_scenario("highway-train"))
    rngs = [np.random.default_rng(i) for i in range(n)]
    for i in range(n):
        core.reset_row(i, rngs[i])
    core.v[:], core.gear[:] = v, gear
    return core


def wheel_torque(core: ACCBatch, a: np.ndarray, gear: np.ndarray | None = None) -> np.ndarray:
    g = core.gear if gear is None else gear
    return core.torque_map.torque(a, core.v, g, core.mass, core.grade_at(core.x_host))


def test_it_upshifts_a_cruise_holds_a_braking_torque_and_kicks_down_at_full_traction() -> None:
    core = cruising_core(7)
    a = np.array([0.05, -0.5, 0.05])
    change = economy_shift(core.truck, core.v, core.gear, core.mass, wheel_torque(core, a),
                           NEVER, NONE, a >= 0.999)
    assert change.tolist() == [1, 0, 1]  # cruise: up; braking: never shift just for it
    out = economy_actions(core.torque_map, np.c_[a, -np.ones(3)], core.v, core.gear,
                          core.mass, core.grade_at(core.x_host), NEVER, NONE)
    assert out[:, 1].tolist() == [1.0, 0.0, 1.0]  # the agent's "down" is replaced
    assert np.allclose(wheel_torque(core, out[:, 0], core.gear + change), wheel_torque(core, a),
                       rtol=1e-6, atol=1e-3)  # the same wheel torque in the new gear
    core.gear[:] = 10
    full = np.ones(3)
    assert (economy_shift(core.truck, core.v, core.gear, core.mass, wheel_torque(core, full),
                          NEVER, NONE, full >= 0.999) == -1).all()  # kickdown
    # 0 s after an upshift no downshift for a strong but not full request, by the dwell rule
    strong = np.full(3, 0.9)
    just_up = economy_shift(core.truck, core.v, core.gear, core.mass, wheel_torque(core, strong),
                            np.zeros(3), np.ones(3, dtype=np.int64), strong >= 0.999)
    assert (just_up >= 0).all()
    later = economy_shift(core.truck, core.v, core.gear, core.mass, wheel_torque(core, strong),
                          np.full(3, ShiftRules().min_dwell_s), np.ones(3, dtype=np.int64),
                          strong >= 0.999)
    assert (later <= just_up).all()


@settings(max_examples=200, deadline=None)
@given(v=st.floats(0.0, 33.0), gear=st.integers(1, 10), mass=st.floats(5000.0, 10000.0),
       a=st.floats(-1.0, 1.0), since=st.floats(0.0, 10.0), last=st.sampled_from([-1, 0, 1]))
def test_its_shift_is_one_valid_gear_and_never_for_braking(v, gear, mass, a, since,
                                                           last) -> None:
    core = cruising_core(gear, v, n=1)
    core.mass[:] = mass
    lo, hi = core.truck.valid_gear_range(core.v)
    core.gear[:] = np.clip(gear, lo, hi)  # the gear in force is valid (the box resolves it)
    torque = wheel_torque(core, np.array([a]))
    change = economy_shift(core.truck, core.v, core.gear, core.mass, torque, np.array([since]),
                           np.array([last]), np.array([a >= 0.999]))
    new = core.gear + change
    assert change[0] in (-1, 0, 1) and lo[0] <= new[0] <= hi[0]
    if torque[0] < 0:
        assert change[0] == 0
    if change[0] != 0 and change[0] == -last and since < ShiftRules().min_dwell_s:
        assert a >= 0.999  # only a kickdown goes back within the dwell


def test_the_env_ignores_the_agents_gear_and_offers_hold_only() -> None:
    traces = []
    for gear_action in (-1.0, 0.0, 1.0):
        env = TruckACCEnv("urban-train", shift="economy", filter="ecbf")
        _, info = env.reset(seed=3)
        gears = []
        for k in range(150):
            _, _, term, trunc, info = env.step(np.array([np.sin(k / 7.0), gear_action]))
            assert info["gear_mask"].tolist() == [False, True, False]
            gears.append(info["gear"])
            if term or trunc:
                break
        traces.append(gears)
    assert traces[0] == traces[1] == traces[2]
    assert max(traces[0]) > 3  # it does shift, up through the gears


def test_its_clocks_are_state_that_a_resume_continues() -> None:
    def run(core: ACCBatch, k0: int, k1: int) -> list[np.ndarray]:
        rngs = [np.random.default_rng(100 + i) for i in range(2)]
        out = []
        for k in range(k0, k1):
            a = np.stack([np.full(2, np.sin(k / 5.0)), np.zeros(2)], -1)
            core.step(a, rngs)
            out.append(core.gear.copy())
        return out

    sc = get_scenario("urban-train")
    a = ACCBatch(2, sc, shift="economy")
    for i in range(2):
        a.reset_row(i, np.random.default_rng(i))
    run(a, 0, 40)
    state = a.state_dict()
    assert {"since_shift_s", "last_shift"} <= set(state)
    rest = run(a, 40, 80)
    b = ACCBatch(2, sc, shift="economy")
    b.load_state_dict(state)
    assert all(np.array_equal(x, y) for x, y in zip(rest, run(b, 40, 80), strict=True))
    old = {k: v for k, v in state.items() if k not in ("since_shift_s", "last_shift")}
    b.load_state_dict(old)  # a state saved before the option: no shift to wait on
    assert (b.since_shift_s == np.inf).all() and (b.last_shift == 0).all()


def test_bad_settings_are_refused_and_only_a_set_one_is_recorded() -> None:
    with pytest.raises(ConfigError, match="shift must be one of agent, economy"):
        TruckACCEnv("highway-eval", shift="auto")
    with pytest.raises(ConfigError, match="gear_dwell_s"):
        TruckACCEnv("highway-eval", shift="economy", gear_dwell_s=5.0)
    assert "shift" not in TruckACCEnv("highway-eval").core.settings()
    assert TruckACCEnv("highway-eval", shift="economy").core.settings()["shift"] == "economy"
    with pytest.raises(ConfigError, match="shift must be one of agent, economy, got 'auto'"):
        make_grid({"shift": "auto"})


@pytest.mark.parametrize("key,value,other", [("shift", "economy", "agent"),
                                               ("action_map", "headway", "truck")])
def test_shift_and_action_map_are_recorded_resumed_evaluated_and_swept_with(
        tmp_path: Path, capsys: pytest.CaptureFixture, key: str, value: str, other: str) -> None:
    from safeacc.agents.checkpoint import load_checkpoint
    from safeacc.evaluate import policy_env_kwargs
    from safeacc.selection import run_env_spec

    tiny = ["--set=hidden_sizes=16", "--set=num_samples=2", "--set=batch_size=4",
            "--set=retrace_steps=5", "--set=num_envs=2", "--set=replay_capacity=500",
            "--set=min_replay=20", "--set=steps_per_iteration=10", "--set=max_episode_steps=40",
            "--set=torch_threads=1"]
    out, option = tmp_path / "run", "--" + key.replace("_", "-")
    base = ["train", "--out", str(out), "--no-progress", *tiny]
    assert cli.main([*base, "--steps", "30", option, value]) == 0
    assert json.loads((out / "config.json").read_text())["env"][key] == value
    assert policy_env_kwargs(out / "policy.pt")[key] == value
    assert getattr(run_env_spec(load_checkpoint(out / "policy.pt"))[0], key) == value
    resume = ["train", "--out", str(out), "--no-progress", "--resume"]
    assert cli.main([*resume, "--steps", "60"]) == 0
    capsys.readouterr()
    assert cli.main([*resume, "--steps", "90", option, other]) == 2
    assert f"{option} {other} differs from the run's {value}" in capsys.readouterr().err
    trials = make_grid({"seeds": [0, 1], key: value}).trials()
    assert {getattr(t, key) for t in trials} == {value} and trials[0].to_dict()[key] == value
    assert key not in make_grid({}).trials()[0].to_dict()  # older records unchanged
    plan = trial_plan(trials[0], tmp_path / "trials" / trials[0].name)
    assert getattr(plan.env, key) == value and plan.env.block()[key] == value
    with pytest.raises(ConfigError, match=f"{key} must be one of"):
        make_grid({key: "bogus"})


def test_evaluate_shift_and_dwell_options(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """`safeacc evaluate --shift / --gear-dwell` replace the controller's own gearbox setting,
    are reported in the row, and a combination the env refuses is a one-line error."""
    cycle = tmp_path / "short.csv"  # 3 min: launch, cruise, slow down, stop
    speeds = [min(t * 0.8, 15.0) if t < 120 else max(15.0 - (t - 120) * 0.5, 0.0)
              for t in range(181)]
    cycle.write_text("time_s,speed_mps\n" + "".join(f"{t},{v}\n" for t, v in enumerate(speeds)))
    base = ["evaluate", "--controller", "pid", "--cycle", str(cycle), "--v-set", "15"]
    rows = {}
    for extra in ([], ["--shift", "economy"], ["--gear-dwell", "4"]):
        out = tmp_path / f"row{len(rows)}.json"
        assert cli.main([*base, *extra, "--json", str(out)]) == 0
        rows[" ".join(extra)] = json.loads(out.read_text())
    own, eco, dwell = rows[""], rows["--shift economy"], rows["--gear-dwell 4"]
    assert (own["shift"], own["gear_dwell_s"]) == ("agent", 0.0)
    assert (eco["shift"], dwell["gear_dwell_s"]) == ("economy", 4.0)
    assert eco["fuel_kg"] != own["fuel_kg"]  # the gearbox, not the PID, chose the gears
    capsys.readouterr()
    assert cli.main([*base, "--shift", "economy", "--gear-dwell", "4"]) == 2
    err = capsys.readouterr().err
    assert "gear_dwell_s" in err and "Traceback" not in err
    # a policy trained with a dwell (the shipped rl-ecbf) drives through the economy gearbox
    # without it: the dwell was its own gear head's, the gearbox has its own shift rules
    out = tmp_path / "rl_eco.json"
    rl = ["evaluate", "--controller", "rl-ecbf", "--cycle", str(cycle), "--v-set", "15"]
    assert cli.main([*rl, "--shift", "economy", "--json", str(out)]) == 0
    row = json.loads(out.read_text())
    assert (row["shift"], row["gear_dwell_s"]) == ("economy", 0.0)
    from safeacc.evaluate import policy_env_kwargs  # the rule every evaluation path shares
    from safeacc.pretrained import default_checkpoint

    ckpt = default_checkpoint("rl-ecbf")
    assert policy_env_kwargs(ckpt)["gear_dwell_s"] == 10.0
    assert "gear_dwell_s" not in policy_env_kwargs(ckpt, {"shift": "economy"})
    assert policy_env_kwargs(ckpt, {"shift": "economy", "gear_dwell_s": 4.0})["gear_dwell_s"] == 4.0
    assert policy_env_kwargs(None, {"shift": "economy"}) == {"shift": "economy"}
    from safeacc.selection import validate  # the validation path takes the same rule

    short = {"cycle": str(cycle), "v_set_mps": 15.0}
    v = validate(ckpt, episodes=1, overrides={"shift": "economy", **short})
    assert np.isfinite(v.mpg)


def test_the_pid_behind_the_economy_gearbox_states_its_torque_in_the_current_gear() -> None:
    """The gearbox reads the torque action in the gear the truck is in: a PID that wrote it
    for the gear it wanted was applied 1.6 kN m off on average at every wanted shift."""
    from safeacc.controllers.pid import PIDController
    from safeacc.rollout import run_episode

    env = TruckACCEnv("urban-eval", shift="economy")
    pid = PIDController(env)
    tm, meant, steps = env.truck, [], []
    demand = pid.demand

    def spy(s):  # the wheel torque the PID means: its demand in the current gear
        a = demand(s)
        meant.append(float(tm.r_w * (tm.equivalent_mass(s["v_host"], s["gear"], s["mass"]) * a
                                     + tm.resistance(s["v_host"], s["mass"], s["grade"]))))
        return a

    pid.demand = spy
    act = pid.act
    pid.act = lambda obs, info: steps.append(act(obs, info)) or steps[-1]
    got: list[float] = []
    run_episode(env, pid, on_step=lambda info: got.append(info["proposed_torque_nm"]))
    lo, hi = np.array(meant), np.array(got)
    assert all(a[1] == 0 for a in steps)  # the gearbox shifts, not the PID
    inside = np.abs(lo) < 0.9 * np.abs(hi).max()  # away from the traction limits' clip
    assert inside.sum() > 300 and np.abs(lo - hi)[inside].max() < 1.0
