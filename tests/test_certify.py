"""Gain certification: Algorithm 1 against the linear recursion, eq. (11) bounds, the plant
check against the env itself, the verdicts, the gain search and `safeacc certify`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from safeacc.cli import main
from safeacc.envs.acc import TruckACCEnv
from safeacc.safety import SafetyFilter, make_filter
from safeacc.safety.certify import (
    WorstCase,
    algorithm1,
    certify,
    default_worst_case,
    double_integrator_zoh,
    ecbf_admissible,
    gain_search,
    max_lead_decel,
    mu_bounds,
    plant_rollout,
    top_speed,
)
from safeacc.truck import TruckModel

TM = TruckModel()
GAPS = np.arange(5.0, 190.0, 30.0)
CLOSING = np.array([0.0, 5.0, 10.0])


def test_zoh_is_exact_double_integrator() -> None:
    for dt in (0.1, 0.5):
        phi, gam = double_integrator_zoh(dt)
        np.testing.assert_allclose(phi, [[1.0, dt], [0.0, 1.0]], atol=1e-15)
        np.testing.assert_allclose(gam, [0.5 * dt * dt, dt], atol=1e-15)


def test_discrete_loop_stability_as_spec_states() -> None:
    """K = [0.2, 5]: unstable at 0.5 s (|eigenvalue| about 1.5), stable at 0.1 s."""
    k = np.array([[0.2, 5.0]])
    rad = {}
    for dt in (0.1, 0.5):
        phi, gam = double_integrator_zoh(dt)
        rad[dt] = np.abs(np.linalg.eigvals(phi - gam[:, None] @ k)).max()
    assert rad[0.1] < 1.0
    assert rad[0.5] == pytest.approx(1.5, abs=0.05)


def test_algorithm1_unsaturated_is_the_linear_recursion() -> None:
    k1, k2, dt = 0.2, 5.0, 0.1
    eta0 = np.array([30.0, -4.0])
    res = algorithm1(k1, k2, eta0[0], eta0[1], -1e9, 1e9, dt, 20.0)
    phi, gam = double_integrator_zoh(dt)
    a_cl = phi - gam[:, None] @ np.array([[k1, k2]])
    eta = eta0.copy()
    for n in range(len(res.t_s)):
        assert res.h_m[n] == pytest.approx(eta[0], abs=1e-9)
        assert res.h_dot_mps[n] == pytest.approx(eta[1], abs=1e-9)
        eta = a_cl @ eta
    # overdamped poles and an admissible start: h stays positive and decays
    assert res.min_h_m > 0 and res.h_final_m < 30.0


def test_algorithm1_saturates_mu() -> None:
    res = algorithm1(0.2, 5.0, 50.0, -20.0, -3.0, 1.0, 0.1, 30.0)
    assert res.mu_mps2.min() >= -3.0 and res.mu_mps2.max() <= 1.0
    assert np.any(res.mu_mps2 == 1.0)  # the braking limit is reached
    # a constant lead braking harder than the truck (mu_Tmin_xrm < 0) never ends well
    bad = algorithm1(0.2, 5.0, 200.0, 0.0, -3.0, -0.5, 0.1, 60.0)
    assert bad.h_final_m < 0
    # batched over gains and initial states
    many = algorithm1(np.array([0.2, 1.0])[:, None], 5.0, np.array([[10.0, 50.0]]), 0.0,
                      -3.0, 2.0, 0.1, 10.0)
    assert many.h_m.shape == (2, 2, 101)


def test_mu_bounds_eq11() -> None:
    wc = WorstCase(10000.0, -0.05, 25.0, 4.0)
    lo, hi = mu_bounds(TM, wc)
    assert lo < hi
    gears = np.arange(TM.valid_gear_range(25.0)[0], TM.valid_gear_range(25.0)[1] + 1)
    t_min, t_max = TM.traction_limits(25.0, gears, 10000.0)
    m_eq = TM.equivalent_mass(25.0, gears, 10000.0)
    f_r = TM.resistance(25.0, 10000.0, -0.05)
    assert lo == pytest.approx(np.min(-4.0 + f_r / m_eq - t_max / (m_eq * TM.r_w)))
    assert hi == pytest.approx(np.min(-4.0 + f_r / m_eq - t_min / (m_eq * TM.r_w)))


def _hardest_braking_in_the_csv_files() -> tuple[float, str]:
    """(largest lead deceleration, its cycle) read from the shipped CSV files themselves."""
    import csv

    import safeacc

    worst, where = 0.0, ""
    for path in sorted((Path(safeacc.__file__).parent / "data" / "cycles").glob("*.csv")):
        rows = list(csv.DictReader(path.read_text().splitlines()))
        t = np.array([float(r["time_s"]) for r in rows])
        v = np.array([float(r["speed_mps"]) for r in rows])
        decel = float(-np.min(np.diff(v) / np.diff(t)))
        if decel > worst:
            worst, where = decel, path.stem
    return worst, where


def test_defaults_and_admissible_set() -> None:
    worst, where = _hardest_braking_in_the_csv_files()
    assert where == "artemis_road" and 4.0 < worst < 4.2  # docs/safety.md: 4.083 m/s^2
    assert max_lead_decel() == pytest.approx(worst, rel=1e-12)
    assert default_worst_case(TM).lead_decel_mps2 == pytest.approx(worst, rel=1e-12)
    v_top = top_speed(TM, 10000.0)
    assert 30.0 < v_top < 45.0
    wc = default_worst_case(TM, paper=True)  # the envelope: tests/test_certify_envelope.py
    assert wc.mass_kg == 10000.0 and wc.v_max_mps == pytest.approx(v_top)
    # s^2 + 5 s + 0.2: fast root 4.96 -> h' >= -4.96 h
    assert ecbf_admissible(0.2, 5.0, 10.0, -49.0)
    assert not ecbf_admissible(0.2, 5.0, 10.0, -50.0)
    assert not ecbf_admissible(0.2, 5.0, -0.1, 0.0)
    assert ecbf_admissible(4.0, 1.0, 10.0, -1e3)  # complex roots: no guarantee, all h >= 0 tested


@pytest.mark.parametrize("barrier", ["ecbf", "stopping"])
def test_plant_rollout_matches_the_env(barrier: str, write_cycle) -> None:
    """The batched plant check is the env: host at 25 m/s in gear 10 at full throttle, lead
    braking at 4 m/s^2 from 25 m/s to a stop, same filter, same min gap."""
    wc = WorstCase(9000.0, 0.0, 25.0, 4.0)
    speeds = [25.0 - 4.0 * k for k in range(7)] + [0.0] * 54  # 25 ... 1, then standing
    speeds[6] = 1.0
    path = write_cycle(speeds + [0.0] * 0)
    gap0 = 80.0
    # the cycle's last segment brakes at 1 m/s^2: run the rollout with that exact lead
    env = TruckACCEnv("highway-eval", cycle=str(path), mass_kg=9000.0, initial_gap_m=gap0,
                      v_set_mps=25.0)
    w = SafetyFilter(env, barrier=barrier)
    w.reset(seed=0)
    base = env
    base.v, base.gear = 25.0, 10
    h_env = [gap0 - 5.0]
    done = False
    while not done:
        _, _, term, trunc, info = w.step(np.array([1.0, 0.0], dtype=np.float32))
        h_env += [float(r.state.gap_m[0]) - 5.0 for r in w.records[1:]] + [info["gap"] - 5.0]
        done = term or trunc
    filt = make_filter(barrier, TM, 5.0)
    roll = plant_rollout(filt, wc, gap0, 0.0, 10, horizon_s=30.0, trace=True)
    # the lead differs only in its last 1 m/s segment (the rollout brakes at 4 m/s^2 to 0)
    n = 55  # before the lead's speed reaches 1 m/s the two leads are identical
    np.testing.assert_allclose(roll.h_m[:n], h_env[:n], atol=1e-6)


def test_certify_verdicts_coarse_grid() -> None:
    wc = default_worst_case(TM)
    ecbf = certify("ecbf", 0.2, 5.0, wc, TM, GAPS, CLOSING, gears=(1, 10), horizon_s=10.0,
                   off_grid=200)
    d = ecbf.to_dict()
    assert d["plant"]["off_grid"]["samples"] == 200 and d["plant"]["off_grid"]["unsafe"] > 0
    # the lead out-brakes the loaded truck on a downhill: the paper's gains are not certified
    assert d["certified"] is False and d["min_h_m"] < 0
    assert d["algorithm1"]["certified"] is False
    assert d["worst_case"]["mu_tmin_xrm_mps2"] < 0
    assert 0 < d["plant"]["region"]["certified_fraction_of_admissible"] < 1
    json.dumps(d)  # JSON-able
    stop = certify("stopping", wc=wc, truck=TM, gaps_m=GAPS, closing_mps=CLOSING,
                   gears=(1, 10), horizon_s=10.0, off_grid=1000)
    assert stop.certified and stop.min_h_m >= -1e-9
    assert stop.off_grid is not None and stop.off_grid["samples"] == 1000
    # a lead that brakes less than the truck: the ECBF holds from every admissible start at
    # zero closing speed
    easy = WorstCase(10000.0, 0.0, 25.0, 1.5)
    e2 = certify("ecbf", 0.2, 5.0, easy, TM, GAPS, np.array([0.0]), gears=(1, 10),
                 horizon_s=10.0, off_grid=0)
    assert e2.plant.certified


@pytest.mark.parametrize("envelope", [False, True])
def test_gain_search_equals_certify_gain_by_gain(envelope: bool) -> None:
    """The gain search runs every gain in one batch; each row must be what `certify` finds for
    that gain alone on the same grid (plant and Algorithm 1, admissible grid and its
    zero-closing column), and the verdicts must differ between gains (not all alike); at the
    paper's point and over an envelope (start speeds 0..20 m/s, two masses, closing speeds
    some start speeds cannot have)."""
    wc = WorstCase(10000.0, 0.0, 20.0, 1.5, mass_min_kg=6000.0 if envelope else None,
                   speed_step_mps=10.0 if envelope else None)
    gaps, closing = np.array([10.0, 40.0]), np.array([0.0, 4.0] + ([15.0] if envelope else []))
    kw = dict(gears=(1, 10) if envelope else (10,), horizon_s=5.0, t_inf_s=30.0)
    rows = gain_search([0.2, 1.0], [2.0, 5.0], wc, TM, gaps_m=gaps, closing_mps=closing, **kw)
    assert [(r["k1"], r["k2"]) for r in rows] == [(0.2, 2.0), (0.2, 5.0), (1.0, 2.0), (1.0, 5.0)]
    j0 = int(np.argmin(np.abs(closing)))
    for r in rows:
        cert = certify("ecbf", r["k1"], r["k2"], wc, TM, gaps, closing, off_grid=0, **kw)
        plant, alg1 = cert.plant, cert.alg1
        assert alg1 is not None

        def lowest(reg, col=slice(None)):
            return float(np.min(np.where(reg.admissible[:, col], reg.min_h_m[:, col], np.inf)))

        assert r["plant_min_h_m"] == cert.min_h_m == lowest(plant)
        assert r["plant_certified"] is plant.certified
        assert r["algorithm1_min_h_m"] == lowest(alg1)
        assert r["algorithm1_certified"] is alg1.certified
        assert r["plant_min_h_m_zero_closing"] == lowest(plant, j0)
        assert r["plant_certified_zero_closing"] is (lowest(plant, j0) >= -1e-9)
        a0 = alg1.admissible[:, j0]
        assert r["algorithm1_certified_zero_closing"] is bool(a0.any()
                                                             and alg1.safe[:, j0][a0].all())
        assert r["plant_safe_fraction"] == float(plant.safe[plant.admissible].mean())
        g0 = plant.min_safe_gap()[j0]
        assert r["min_safe_gap_m_at_zero_closing"] == (None if np.isnan(g0) else float(g0))
    if envelope:  # from 0-20 m/s, 15 m/s closing at 10 m: no gain holds; they differ in min h
        assert len({r["plant_min_h_m"] for r in rows}) > 1
        return
    assert {r["plant_certified"] for r in rows} == {True, False}
    # the fast gain (k1 = 1, k2 = 2: a double closed-loop pole at -1 /s) lets the truck close in
    # too late; the slow ones hold from both gaps
    assert [r["plant_certified"] for r in rows] == [True, True, False, True]


def test_cli_certify_json_and_plot(tmp_path, capsys) -> None:
    out, png = tmp_path / "c.json", tmp_path / "c.png"
    rc = main(["certify", "--k1", "0.2", "--k2", "5", "--gap-step", "25", "--closing-step",
               "12", "--horizon", "5", "--t-inf", "30", "--paper-worst-case", "--off-grid", "100",
               "--json", str(out),
               "--plot", str(png)])
    assert rc == 0
    d = json.loads(out.read_text())
    assert d["certified"] is False and d["min_h_m"] < 0 and "algorithm1" in d
    assert png.stat().st_size > 10_000
    assert "NOT CERTIFIED" in capsys.readouterr().out
    rc = main(["certify", "--search", "--k1-grid", "0.2", "--k2-grid", "5", "--lead-decel",
               "1.5", "--grade", "0", "--v-max", "20", "--horizon", "5", "--json", str(out)])
    assert rc == 0 and len(json.loads(out.read_text())["gains"]) == 1


@pytest.mark.parametrize("argv", [["certify", "--mass", "-1"], ["certify", "--k1", "-0.2"],
                                  ["certify", "--search", "--k1-grid", "a,b"],
                                  ["certify", "--lead-decel", "0"],
                                  # another barrier's option is refused, not ignored
                                  ["certify", "--barrier", "stopping", "--k1", "0.3"],
                                  ["certify", "--alpha", "2"],
                                  ["certify", "--search", "--k2", "3"]])
def test_cli_certify_bad_input(argv: list[str], capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("safeacc: error:")


def test_certify_takes_a_truck_file(tmp_path) -> None:
    """`--truck FILE`: the worst case is that truck's (its heaviest mass), the JSON names it;
    an unknown truck is one line, exit 2."""
    import json as _json
    from importlib import resources

    from safeacc.cli import main as cli_main

    d = _json.loads((resources.files("safeacc") / "data" / "trucks" / "clemson_amt.json")
                    .read_text())
    d["body"]["mass_range_kg"] = [8000, 16000]
    truck = tmp_path / "heavy.json"
    truck.write_text(_json.dumps(d))
    out = tmp_path / "c.json"
    assert cli_main(["certify", "--truck", str(truck), "--gap-step", "25", "--closing-step",
                     "5", "--horizon", "10", "--v-max", "10", "--off-grid", "50",
                     "--json", str(out)]) == 0
    rec = _json.loads(out.read_text())
    assert rec["truck"]["name"] == str(truck.resolve()) and rec["worst_case"]["mass_kg"] == 16000
    assert rec["worst_case"]["masses_kg"] == [8000, 16000]  # the envelope: both ends
    assert cli_main(["certify", "--truck", str(tmp_path / "nope.json")]) == 2


def test_search_refuses_the_certificates_grid_and_other_barriers_and_passes_guard_options(
        monkeypatch) -> None:
    """--gap-step & co. and --barrier stopping were accepted and ignored by --search."""
    import safeacc.safety.certify as certify_mod
    from safeacc.cli import main as cli_main

    base = ["certify", "--search", "--k1-grid", "0.2", "--k2-grid", "5"]
    for extra in (["--gap-step", "1e-9"], ["--closing-step", "1"], ["--gap-max", "100"],
                  ["--barrier", "stopping"]):
        assert cli_main([*base, *extra]) == 2, extra
    seen: list[dict] = []
    real = certify_mod.ECBFFilter

    def spy(*a, **kw):
        seen.append(kw)
        return real(*a, **kw)

    monkeypatch.setattr(certify_mod, "ECBFFilter", spy)
    assert cli_main([*base, "--no-step-guard", "--margin", "0.5", "--horizon", "5",
                     "--paper-worst-case"]) == 0  # (the point: fast; the options are the test)
    assert {"step_guard": False, "margin_m": 0.5} in seen


def test_certificate_edge_cases_the_review_found(tmp_path) -> None:
    """An empty admissible set certified (np.all of nothing); t_inf below dt simulated no step
    and certified an underdamped gain; the JSON left out the filter's default settings; with a
    closing step not dividing 5 m/s "zero closing" was the 1 m/s column."""
    import json as _json

    from safeacc.cli import main as cli_main
    from safeacc.errors import ConfigError
    from safeacc.safety.certify import algorithm1, default_grid, default_worst_case

    out = tmp_path / "s.json"
    # at the paper's point (10 t at 38.4 m/s) the stopping barrier admits no start below 90 m
    assert cli_main(["certify", "--barrier", "stopping", "--gap-max", "60", "--horizon", "5",
                     "--paper-worst-case", "--off-grid", "0", "--json", str(out)]) == 0
    rec = _json.loads(out.read_text())
    assert rec["certified"] is False and rec["plant"]["certified"] is False
    assert rec["lead_decel_mps2"] == 5.0 and rec["alpha"] == 1.0  # the assumed lead, recorded
    assert cli_main(["certify", "--search", "--k1-grid", "2", "--k2-grid", "0.5",
                     "--t-inf", "1e-12"]) == 2
    with pytest.raises(ConfigError, match="t_inf >= dt"):
        algorithm1(2.0, 0.5, 10.0, 0.0, -5.0, -1.0, dt=0.1, t_inf=0.05)
    _, closing = default_grid(default_worst_case(), 50.0, 5.0, 3.0)
    assert 0.0 in closing and closing.min() >= -5.0 and np.all(np.diff(closing) > 0)
    _, closing = default_grid(default_worst_case(), 50.0, 5.0, 1.0)
    assert np.array_equal(closing, np.arange(-5.0, default_worst_case().v_max_mps + 1e-9, 1.0))
