"""The fuel-optimal bound (safeacc.bound): stage model, DP, re-simulation, CLI.

Fast versions of docs/bound.md's checks: short cycles and coarse grids (the full-size numbers
and the commands that measured them are in the docs)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from safeacc.bound import (
    Grid,
    build_problem,
    compute_bound,
    make_scenario,
    price_trajectory,
    run_reference,
    solve,
    transition_fuel,
)
from safeacc.cli import main as cli_main
from safeacc.cycles import load_cycle
from safeacc.envs import get_scenario
from safeacc.errors import ConfigError
from safeacc.truck import TruckModel

COARSE = Grid(dt_s=1.0, dv_mps=0.2, dd_m=1.0)


def _write_cycle(path: Path, t: np.ndarray, v: np.ndarray) -> str:
    path.write_text("time_s,speed_mps\n" + "".join(f"{a:g},{b:.4f}\n" for a, b in zip(t, v,
                                                                                        strict=True)))
    return str(path)


@pytest.fixture(scope="module")
def urban_snippet(tmp_path_factory: pytest.TempPathFactory) -> str:
    """The first 200 s of ArtUrban (two stop-and-go waves) as a CSV."""
    c = load_cycle("artemis_urban")
    keep = c.time_s <= 200
    return _write_cycle(tmp_path_factory.mktemp("cyc") / "urban200.csv", c.time_s[keep],
                        c.speed_mps[keep])


@pytest.fixture(scope="module")
def snippet_scenario(urban_snippet: str):
    sc, _ = make_scenario(cycle=urban_snippet, v_set_mps=15.0, mass_kg=9000.0,
                          initial_gap_m=40.0)
    return sc


@pytest.fixture(scope="module")
def snippet_result(snippet_scenario):
    return compute_bound(snippet_scenario, grid=COARSE, scenario_name="urban200")


# ------------------------------------------------------------------ stage model
def test_transition_fuel_is_the_plants_steady_cruise() -> None:
    tm = TruckModel()
    fuel, gear = transition_fuel(tm, 25.0, 0.0, 9000.0, 0.0, n_sub=10, dt_sim=0.1,
                                 gear_every=5)
    torque = tm.r_w * tm.resistance(25.0, 9000.0)
    rate = tm.operating_point(25.0, 10, 9000.0, torque).fuel_rate_g_s
    assert gear.tolist() == [10, 10]  # one gear per 0.5 s agent period
    assert float(fuel) == pytest.approx(float(rate), rel=1e-12)  # 1 s at the steady rate
    assert float(rate) == pytest.approx(5.93, abs=0.01)  # docs/physics.md


def test_transition_fuel_marks_what_no_gear_can_do() -> None:
    fuel, gear = transition_fuel(TruckModel(), np.array([25.0, 0.0]), np.array([3.0, -1.0]),
                                 9000.0, 0.0, n_sub=10, dt_sim=0.1)
    assert np.all(np.isinf(fuel)) and np.all(gear == 0)


def test_stage_model_equals_the_env_integrator() -> None:
    """Fuel and distance of a constant-acceleration stage equal TruckModel.step's, sub-step
    by sub-step, when the torque realises that acceleration in the chosen gear."""
    tm = TruckModel()
    v0, a, m = 12.0, 0.4, 9000.0
    fuel, gears = transition_fuel(tm, v0, a, m, 0.0, n_sub=10, dt_sim=0.1, gear_every=5)
    from safeacc.bound.model import stage_distance
    v, x, f = v0, 0.0, 0.0
    for k in range(10):
        gear = int(gears[k // 5])
        torque = tm.r_w * (tm.equivalent_mass(v, gear, m) * a + tm.resistance(v, m))
        v, dx, op = tm.step(v, gear, m, 0.0, torque, 0.1)
        x += float(dx)
        f += float(op.fuel_rate_g_s) * 0.1
    assert v == pytest.approx(v0 + a * 1.0, abs=1e-12)
    assert x == pytest.approx(float(stage_distance(v0, a, 10, 0.1)), abs=1e-9)
    assert f == pytest.approx(float(fuel), rel=1e-12)


def test_price_trajectory_of_a_steady_cruise() -> None:
    tm = TruckModel()
    out = price_trajectory(tm, np.full(41, 20.0), 0.5, 9000.0, 0.0)
    rate = tm.operating_point(20.0, 10, 9000.0, tm.r_w * tm.resistance(20.0, 9000.0))
    assert out["fuel_g"] == pytest.approx(float(rate.fuel_rate_g_s) * 20.0, rel=1e-9)
    assert out["unrealisable"] == 0


# ------------------------------------------------------------------ the bound, verified
def test_resimulation_matches_the_dp_without_violation(snippet_result) -> None:
    out = snippet_result.as_json()
    assert out["resimulated_violations"] == 0
    assert out["resimulated_collisions"] == 0
    assert abs(out["resimulated_vs_dp"]) < 0.01
    assert out["resimulated_min_gap_m"] >= 5.0


def test_bound_beats_the_reference_and_keeps_the_corridor(snippet_result) -> None:
    out = snippet_result.as_json()
    assert out["mpg"] >= out["reference_mpg"] * (1 - 0.005)
    assert out["gain_vs_reference"] > 0.02  # in town the PID leaves a lot
    assert out["max_corridor_violation_m"] < 1e-6
    sol, p = snippet_result.solution, snippet_result.problem
    assert np.all(sol.gap_m >= p.z0_m + p.margin_z0_m - 1e-6)
    assert np.all(sol.gap_m <= p.gap_ref_m + 1e-6)
    cap = np.ceil(p.speed_cap() / COARSE.dv_mps - 1e-9) * COARSE.dv_mps  # max(v_set, v_ref)
    assert np.all(sol.v_mps <= cap + 1e-9)


def test_halving_the_grid_moves_the_bound_little(snippet_scenario) -> None:
    ref = run_reference(snippet_scenario)
    mpg = []
    for grid in (Grid(), Grid().halved()):
        p = build_problem(snippet_scenario, ref, grid, ecbf=False)
        sol = solve(p, grid)
        mpg.append(float(p.truck.mpg(sol.distance_m, sol.fuel_total_g)))
    assert abs(mpg[1] / mpg[0] - 1) < 0.005


def test_lead_at_constant_speed_gives_steady_cruise(tmp_path: Path) -> None:
    v, n = 20.0, 240
    csv = _write_cycle(tmp_path / "constant.csv", np.arange(n + 1.0), np.full(n + 1, v))
    sc, _ = make_scenario(cycle=csv, v_set_mps=25.0, mass_kg=9000.0,
                          initial_gap_m=10.0 + 3.7 * v, initial_speed_mps=v)
    res = compute_bound(sc, grid=Grid(dd_m=1.0), resim=False)
    tm = TruckModel()
    lo, hi = tm.valid_gear_range(v)
    gears = np.arange(int(lo), int(hi) + 1)
    rate = tm.operating_point(v, gears, 9000.0, tm.r_w * tm.resistance(v, 9000.0)).fuel_rate_g_s
    steady = float(tm.mpg(v * n, float(rate.min()) * n))
    assert res.as_json()["mpg"] == pytest.approx(steady, rel=0.005)


def test_solve_is_deterministic(snippet_scenario) -> None:
    ref = run_reference(snippet_scenario)
    p = build_problem(snippet_scenario, ref, COARSE)
    a, b = solve(p, COARSE), solve(p, COARSE)
    assert a.fuel_total_g == b.fuel_total_g and a.value_g == b.value_g
    assert np.array_equal(a.d_m, b.d_m) and np.array_equal(a.gear, b.gear)


@pytest.fixture(scope="module")
def ecbf_results(snippet_scenario) -> dict[tuple[float, float], dict]:
    """The ECBF bound on the snippet under the paper's gains and a faster certified pair."""
    return {k: compute_bound(snippet_scenario, grid=COARSE, filter_name="ecbf",
                             ecbf_gains=k).as_json() for k in ((0.2, 5.0), (0.5, 5.0))}


@pytest.mark.parametrize("gains", [(0.2, 5.0), (0.5, 5.0)])
def test_ecbf_bound_passes_the_filter(ecbf_results, gains: tuple[float, float]) -> None:
    """With the reference behind the ECBF, the DP honours the filter's condition: the
    re-simulation behind the same filter stays within 1 % of it, for any gains."""
    out = ecbf_results[gains]
    assert out["filter"] == "ecbf" and out["ecbf_constraint"]
    assert out["ecbf_gains"] == list(gains)
    assert out["resimulated_violations"] == 0
    assert abs(out["resimulated_vs_dp"]) < 0.01
    assert out["mpg"] >= out["reference_mpg"] * (1 - 0.005)


def test_ecbf_gains_reach_the_reference_and_the_dp(ecbf_results) -> None:
    """Other gains change the filtered reference's run and the optimum behind the filter (a
    gain that stopped at the CLI would leave both equal)."""
    a, b = ecbf_results[(0.2, 5.0)], ecbf_results[(0.5, 5.0)]
    assert a["reference_mpg"] != b["reference_mpg"]
    assert a["mpg"] != b["mpg"]


def _ecbf_violation(p, sol, k1: float, k2: float) -> float:
    """The plan's largest acceleration above the ECBF bound a_l + k1 (z - z0) + k2 (v_l - v),
    at each stage's start and end, computed from the plan itself (not the DP's own report)."""
    gap, v, acc = sol.gap_m, sol.v_mps, sol.accel_mps2
    start = p.a_lead_mps2 + k1 * (gap[:-1] - p.z0_m) + k2 * (p.v_lead_mps[:-1] - v[:-1])
    end = p.a_lead_mps2 + k1 * (gap[1:] - p.z0_m) + k2 * (p.v_lead_mps[1:] - v[1:])
    return float(np.max(np.maximum(acc - start, acc - end)))


def test_the_dp_honours_the_ecbf_condition_at_its_gains(snippet_scenario) -> None:
    """On one reference behind the filter: the plan without the condition breaks it by
    m/s^2, the plan with it keeps within the grid's resolution, and a plan at K = [0.5, 5]
    keeps its own condition but not the paper's (the re-simulation tests above pass even with
    the condition dropped from the DP or its gains hard-coded, a review's mutations)."""
    ref = run_reference(snippet_scenario, "pid", filter_name="ecbf")
    plans = {}
    for key, ecbf, gains in (("off", False, (0.2, 5.0)), ("paper", True, (0.2, 5.0)),
                             ("fast", True, (0.5, 5.0))):
        p = build_problem(snippet_scenario, ref, COARSE, ecbf=ecbf, ecbf_gains=gains)
        plans[key] = (p, solve(p, COARSE))
    for _, sol in plans.values():  # the recursion priced the plan it leads to (a backward
        # pass without the condition gives the unconstrained value, below the plan's fuel)
        assert 0.99 * sol.fuel_g.sum() <= sol.value_g <= 1.1 * sol.fuel_g.sum()
    p, off = plans["off"]
    assert _ecbf_violation(p, off, 0.2, 5.0) > 1.0  # the condition binds on this snippet
    p, paper = plans["paper"]
    assert _ecbf_violation(p, paper, 0.2, 5.0) < 0.1  # 0.052 measured (dv 0.2 m/s per 1 s)
    assert paper.max_ecbf_violation_mps2 == pytest.approx(
        max(_ecbf_violation(p, paper, 0.2, 5.0), 0.0))
    assert paper.fuel_g.sum() > off.fuel_g.sum()  # honouring it costs fuel
    p, fast = plans["fast"]
    assert _ecbf_violation(p, fast, 0.5, 5.0) < 0.1
    assert _ecbf_violation(p, fast, 0.2, 5.0) > 1.0


def test_bad_ecbf_gains_are_refused(snippet_scenario, urban_snippet: str,
                                    capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(ConfigError, match="ECBF gains"):
        compute_bound(snippet_scenario, grid=COARSE, ecbf_gains=(0.0, 5.0))
    assert cli_main(["bound", "--cycle", urban_snippet, "--k2", "-1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ECBF gains" in err[0]


# ------------------------------------------------------------------ bad input, CLI
@pytest.mark.parametrize("grid, msg", [
    (Grid(dt_s=0.3), "multiple of the agent period"),
    (Grid(dv_mps=-0.1), "dv_mps"),
    (Grid(a_min_mps2=0.5), "a_min <= -da"),
])
def test_bad_grid_is_a_config_error(snippet_scenario, grid: Grid, msg: str) -> None:
    ref = run_reference(snippet_scenario)
    with pytest.raises(ConfigError, match=msg):
        build_problem(snippet_scenario, ref, grid)


@pytest.mark.parametrize("margins, msg", [
    ({"margin_ref_m": 1e9}, "no corridor: .* at the start"),
    ({"margin_z0_m": 30.0}, "no corridor: .* of the stages"),  # the PID follows closer
    ({"margin_z0_m": float("nan")}, "margin_z0_m must be a finite number"),
])
def test_margins_that_leave_no_corridor_are_refused(snippet_scenario, margins: dict,
                                                    msg: str) -> None:
    """Margins wider than the reference's gap leave no corridor: a ConfigError, where the DP
    used to return a 'bound' with a negative mean gap (exit 0)."""
    with pytest.raises(ConfigError, match=msg):
        compute_bound(snippet_scenario, grid=COARSE, **margins)


def test_grid_is_checked_before_the_reference_runs(snippet_scenario, monkeypatch) -> None:
    import safeacc.bound.run as run

    monkeypatch.setattr(run, "run_reference", lambda *a, **k: pytest.fail("reference ran"))
    with pytest.raises(ConfigError, match=r"dt_s must be a number in \(0, 60\]"):
        compute_bound(snippet_scenario, grid=Grid(dt_s=0.0))
    # controls are multiples of da = dv / dt: a range without one traction (or braking) step
    # gave a 0-MPG "bound" or a ZeroDivisionError; huge steps an OverflowError
    for grid, msg in ((Grid(a_max_mps2=0.05), "a_max >= da"), (Grid(dv_mps=5.0), "a_max >= da"),
                      (Grid(a_min_mps2=-0.05), "a_min <= -da"),
                      (Grid(dt_s=1e308), "dt_s must be a number in"),
                      (Grid(a_max_mps2=1e308), "a_max_mps2 must be within")):
        with pytest.raises(ConfigError, match=msg):
            compute_bound(snippet_scenario, grid=grid)
    for kw, msg in (({"filter_name": "bogus"}, "reference filter must be 'none' or 'ecbf'"),
                    ({"omega": -0.5}, "omega"), ({"omega": float("nan")}, "omega")):
        with pytest.raises(ConfigError, match=msg):
            compute_bound(snippet_scenario, grid=COARSE, **kw)


def test_a_controller_object_reference_refuses_an_unknown_filter(snippet_scenario) -> None:
    """It ran behind the ECBF for any name but 'none', while the DP was a plant bound."""
    from safeacc.bound import run_reference
    from safeacc.controllers.pid import PIDController
    from safeacc.envs.acc import TruckACCEnv

    with pytest.raises(ConfigError, match="reference filter"):
        run_reference(snippet_scenario, PIDController(TruckACCEnv(snippet_scenario)), "bogus")


def test_random_scenarios_are_refused(capsys) -> None:
    # every unmet condition in one line (a user fixed one per try), with the way out
    with pytest.raises(ConfigError, match="fixed mass .*fixed initial gap .*without noise.*"
                                          "--cycle without --scenario"):
        compute_bound("urban-train")
    from safeacc.cli import main

    # refused before the reference runs: no progress bar, no PID episode first
    assert main(["bound", "--scenario", "highway-eval", "--dt", "0.3"]) == 2
    out = capsys.readouterr()
    assert "DP stages" not in out.out + out.err and "agent period" in out.err
    with pytest.raises(ConfigError, match="lead without noise"):
        compute_bound(replace(get_scenario("urban-train"), mass_kg=9000.0,
                              initial_gap_m=100.0))


def test_unknown_reference_is_a_config_error(snippet_scenario) -> None:
    with pytest.raises(ConfigError, match="unknown reference"):
        compute_bound(snippet_scenario, reference="no-such-controller")


def test_cli_writes_strict_json_and_a_plot(urban_snippet: str, tmp_path: Path) -> None:
    js, png = tmp_path / "b.json", tmp_path / "b.png"
    rc = cli_main(["bound", "--cycle", urban_snippet, "--v-set", "15", "--mass", "9000",
                   "--initial-gap", "40", "--dv", "0.2", "--dd", "1", "--quiet",
                   "--json", str(js), "--plot", str(png)])
    assert rc == 0
    out = json.loads(js.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON {c}"))
    for key in ("mpg", "fuel_kg", "distance_m", "mean_inrange_gap_m", "reference_mpg",
                "gain_vs_reference", "resimulated_mpg", "resimulated_violations", "grid",
                "wall_s"):
        assert key in out, key
    assert out["grid"]["dv_mps"] == 0.2 and out["grid"]["dd_m"] == 1.0
    assert png.stat().st_size > 10_000


def test_cli_bad_input_exits_2(urban_snippet: str, capsys: pytest.CaptureFixture) -> None:
    rc = cli_main(["bound", "--cycle", urban_snippet, "--dt", "0.3", "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "dt_s" in err[0]


def test_shipped_bound_rows_are_current() -> None:
    """The shipped dp-bound rows were computed by today's physics, env, PID and cycles: a change
    to any of them must re-ship them (`python tools/ship_bound.py`), or `make run` would
    silently spend minutes recomputing them."""
    from safeacc.boundtable import CASES, load, shipped_path

    rows = load(shipped_path())
    assert rows is not None, "the shipped bound is stale: run python tools/ship_bound.py"
    assert [(r["scenario"], r["mass_kg"], r["filter"]) for r in rows] == list(CASES)
