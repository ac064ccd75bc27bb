"""The certificate's worst case over the envelope (a review, 2026-12-24): eq. (11)'s bounds over
every host speed and both masses, the plant check from low start speeds and the lighter truck,
v_max on the downhill, and Algorithm 1's verdict about all time (the settled test)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safeacc.cli import main
from safeacc.safety import make_filter
from safeacc.safety.barriers import FollowState, mu
from safeacc.safety.certificate import WorstCase
from safeacc.safety.certify import (
    default_worst_case,
    double_integrator_zoh,
    gain_search,
    mu_bounds,
    plant_rollout,
    settled,
    top_speed,
)
from safeacc.truck import TruckModel

TM = TruckModel()


def _discrete_truth(k1, k2, h, hd, lo, hi, steps: int = 30000) -> np.ndarray:
    """Whether Algorithm 1's unsaturated recursion from (h, h') keeps mu inside [lo, hi] and
    h >= 0 over `steps` steps of 0.1 s (the truth `settled` must never contradict)."""
    phi, gam = double_integrator_zoh(0.1)
    H, HD = np.array(h, dtype=float), np.array(hd, dtype=float)
    ok = np.ones(H.shape, dtype=bool)
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(steps):
            m = -k1 * H - k2 * HD
            ok &= (m >= lo - 1e-9) & (m <= hi + 1e-9) & (H >= -1e-9)
            H, HD = (phi[0, 0] * H + phi[0, 1] * HD + gam[0] * m,
                     phi[1, 0] * H + phi[1, 1] * HD + gam[1] * m)
    return ok


@settings(max_examples=40, deadline=None)
@given(k1=st.sampled_from([0.05, 0.2, 1.0, 2.0, 6.25]),
       k2=st.sampled_from([0.5, 1.0, 5.0, 10.0, 19.9, 25.0]),
       h=st.floats(0.0, 60.0), hd=st.floats(-60.0, 20.0), lo=st.floats(-10.0, 0.0),
       hi=st.floats(-1.0, 5.0))
def test_settled_never_contradicts_the_recursion(k1: float, k2: float, h: float, hd: float,
                                                  lo: float, hi: float) -> None:
    """settled() is sound: when it says settled, Algorithm 1's own recursion never saturates
    again and keeps h >= 0 (k2 = 25: the discrete loop oscillates, k2 * dt > 2; the
    continuous-time test it replaced called some of those settled)."""
    if settled(k1, k2, h, hd, lo, hi):
        assert _discrete_truth(k1, k2, h, hd, lo, hi, steps=20000)


def test_settled_decides_almost_every_settled_state() -> None:
    """...and nearly complete: of random states the recursion keeps safe and unsaturated
    for 3000 s, settled() recognises at least 95 %, and calls none of the others settled;
    the review's two counterexamples to the continuous-time test are not settled."""
    rng = np.random.default_rng(0)
    n = 4000
    k1 = rng.choice([0.05, 0.2, 1.0, 2.0, 6.25], n)
    k2 = rng.choice([0.5, 1.0, 5.0, 10.0, 19.9, 25.0], n)
    h, hd = rng.uniform(0, 50, n), rng.uniform(-60, 20, n)
    lo, hi = -rng.uniform(0, 10, n), rng.uniform(-1, 5, n)
    got = settled(k1, k2, h, hd, lo, hi)
    truth = _discrete_truth(k1, k2, h, hd, lo, hi)
    assert truth.sum() >= 30
    assert not np.any(got & ~truth)
    assert got[truth].mean() >= 0.95
    assert not settled(2.0, 10.0, 1.3943, 0.1523, -4.5, 0.05)  # mu_k peaks at 0.0708 > 0.05
    assert not settled(1.0, 25.0, 0.01, 0.0, -4.5, 0.5)  # eigenvalue < 0: h_k oscillates
    # hypothesis found it: "at rest" within a tolerance, where the loop is unstable
    assert not settled(0.05, 25.0, 0.0, 3.866227692282065e-146, 0.0, 0.0)
    assert settled(0.05, 25.0, 0.0, 0.0, 0.0, 0.0)  # exactly at rest stays there


def test_algorithm1_verdict_holds_for_all_time() -> None:
    """The review's case: K = [0.1, 5] with a weak braking bound (mu_Tmin_xrm ~ 0.02) was
    certified at zero closing over 60 s and failed over 600 s; now both say not certified (at
    60 s the state is still saturated: undecided)."""
    wc = WorstCase(10000.0, 0.0, top_speed(TM, 10000.0), 3.52)
    lo, hi = mu_bounds(TM, wc)
    assert 0 < hi < 0.05
    verdicts = []
    for t_inf in (60.0, 600.0):
        row, = gain_search([0.1], [5.0], wc, TM, gaps_m=np.array([5.0, 50.0, 100.0, 150.0]),
                           closing_mps=np.array([0.0]), gears=(10,), horizon_s=5.0,
                           t_inf_s=t_inf)
        verdicts.append(row["algorithm1_certified_zero_closing"])
    assert verdicts == [False, False]
    # a lead the truck out-brakes comfortably: settled within 60 s, certified
    easy = WorstCase(10000.0, 0.0, 25.0, 1.0)
    row, = gain_search([0.2], [5.0], easy, TM, gaps_m=np.array([50.0]),
                       closing_mps=np.array([0.0]), gears=(10,), horizon_s=5.0)
    assert row["algorithm1_certified_zero_closing"]


def test_envelope_bounds_are_the_worst_over_speeds_and_masses() -> None:
    """mu_Tmax_xrm / mu_Tmin_xrm of the envelope are the minimum over every speed in [0, v_max],
    every valid gear and any mass of the range (mid masses included: the acceleration at a
    fixed torque is monotone in mass), and below the paper's point."""
    wc = default_worst_case(TM)
    paper = default_worst_case(TM, paper=True)
    lo, hi = mu_bounds(TM, wc)
    p_lo, p_hi = mu_bounds(TM, paper)
    assert lo < p_lo and hi < p_hi
    v = np.linspace(0.0, wc.v_max_mps, 3001)[:, None]
    gears = np.arange(1, 11)
    g_lo, g_hi = TM.valid_gear_range(v[:, 0])
    valid = (gears >= g_lo[:, None]) & (gears <= g_hi[:, None])
    brute_lo, brute_hi = np.inf, np.inf
    for m in np.linspace(5000.0, 10000.0, 11):
        t_min, t_max = TM.traction_limits(v, gears, m)
        s = FollowState(0.0, v, 0.0, -wc.lead_decel_mps2, m, wc.grade, gears, 0.1)
        brute_lo = min(brute_lo, float(np.where(valid, mu(TM, s, t_max), np.inf).min()))
        brute_hi = min(brute_hi, float(np.where(valid, mu(TM, s, t_min), np.inf).min()))
    assert lo <= brute_lo + 1e-9 and hi <= brute_hi + 1e-9
    assert brute_lo - lo < 0.05 and brute_hi - hi < 0.05  # the fine grid finds the same worst
    # the weakest braking is the light truck at low speed in gear 1 (1.79 m/s^2 on -5 %)
    assert wc.lead_decel_mps2 + hi == pytest.approx(1.79, abs=0.01)


def test_default_worst_case_is_the_envelope_and_paper_is_the_point() -> None:
    wc = default_worst_case(TM)
    assert wc.envelope and wc.masses_kg == (5000.0, 10000.0)
    assert wc.v_max_mps == pytest.approx(max(top_speed(TM, m, -0.05) for m in (5000, 10000)))
    assert wc.v_max_mps > top_speed(TM, 10000.0, 0.0) + 4.0  # 42.8 vs 38.4 m/s downhill
    # every 1 m/s below 15 m/s (where braking is weakest), then every 5 m/s, then v_max
    assert wc.start_speeds_mps == tuple(float(v) for v in range(16)) + (20.0, 25.0, 30.0, 35.0,
                                                                         40.0, wc.v_max_mps)
    paper = default_worst_case(TM, paper=True)
    assert not paper.envelope and paper.masses_kg == (10000.0,)
    assert paper.start_speeds_mps == (top_speed(TM, 10000.0, 0.0),)
    one = default_worst_case(TM, mass_kg=7000.0)
    assert one.masses_kg == (7000.0,) and one.envelope


def test_plant_rollout_from_a_lower_start_speed_is_that_worst_case() -> None:
    """A start at v_host0 below v_max is exactly the rollout of a worst case whose top speed is
    v_host0 (the lead at v_host0 - closing, the same filter, the same steps)."""
    f = make_filter("ecbf", TM, 5.0)
    low = WorstCase(7000.0, 0.0, 12.0, 3.0)
    high = WorstCase(9000.0, 0.0, 30.0, 3.0)
    a = plant_rollout(f, low, np.array([8.0, 30.0]), 2.0, np.array([[1], [6]]), 5.0,
                      trace=True)
    b = plant_rollout(f, high, np.array([8.0, 30.0]), 2.0, np.array([[1], [6]]), 5.0,
                      trace=True, v_host0=12.0, mass_kg=7000.0)
    n = a.traces()[1].shape[-1]
    np.testing.assert_array_equal(a.traces()[1], b.traces()[1][..., :n])


def test_the_envelope_finds_the_low_speed_failure_the_paper_point_misses() -> None:
    """The review's counterexample: K = [0.2, 5], lead braking at 2.8 m/s^2, flat. At the
    paper's point (10 t at top speed) every zero-closing start is safe; from 4 m/s at 10 t or
    8 m/s at 5 t, 5 m gap, the plant goes below z0, and the envelope's search says so."""
    v_top = top_speed(TM, 10000.0)
    gaps, closing = np.arange(5.0, 60.0, 5.0), np.array([0.0])
    kw = dict(gaps_m=gaps, closing_mps=closing, gears=(1, 4, 7, 10), horizon_s=30.0)
    point, = gain_search([0.2], [5.0], WorstCase(10000.0, 0.0, v_top, 2.8), TM, **kw)
    assert point["plant_certified_zero_closing"]
    f = make_filter("ecbf", TM, 5.0)
    for v0, m in ((4.0, 10000.0), (8.0, 5000.0)):
        r = plant_rollout(f, WorstCase(m, 0.0, v_top, 2.8), 5.0, 0.0, np.arange(1, 11), 30.0,
                          v_host0=v0, mass_kg=m)
        assert r.min_h_m.min() < -0.05
    # (an envelope up to 15 m/s: the failures are at low speed; the test stays quick)
    env = WorstCase(10000.0, 0.0, 15.0, 2.8, mass_min_kg=5000.0, speed_step_mps=5.0)
    row, = gain_search([0.2], [5.0], env, TM, **kw)
    assert not row["plant_certified_zero_closing"] and row["plant_min_h_m_zero_closing"] < -0.1
    # the second review: with the lead at 2.4 m/s^2 only starts near 3 m/s fail (h -4.5 mm),
    # which starts every 5 m/s missed; every 1 m/s below 15 m/s finds them
    env = WorstCase(10000.0, 0.0, 15.0, 2.4, mass_min_kg=5000.0, speed_step_mps=5.0)
    assert 3.0 in env.start_speeds_mps
    row, = gain_search([0.2], [5.0], env, TM, **kw)
    assert not row["plant_certified_zero_closing"] and row["plant_min_h_m_zero_closing"] < 0


def test_cli_envelope_options_and_json(tmp_path, capsys) -> None:
    out = tmp_path / "c.json"
    assert main(["certify", "--gap-step", "40", "--closing-step", "15", "--speed-step", "20",
                 "--horizon", "5", "--t-inf", "20", "--off-grid", "100", "--json",
                 str(out)]) == 0
    d = json.loads(out.read_text())
    wc = d["worst_case"]
    assert wc["envelope"] and wc["masses_kg"] == [5000.0, 10000.0]
    assert wc["start_speeds_mps"] == [float(v) for v in range(15)] + [15.0, 35.0,
                                                                       round(wc["v_max_mps"], 6)]
    per = d["plant"]["per_start_speed_and_mass"]
    assert [(r["v_host_mps"], r["mass_kg"]) for r in per][:2] == [(0.0, 5000.0), (0.0, 10000.0)]
    assert {"v_host_mps", "mass_kg"} <= set(d["plant"]["worst_initial"])
    assert "undecided_at_t_inf" in d["algorithm1"]
    assert "plant check per start" in capsys.readouterr().out
    assert main(["certify", "--paper-worst-case", "--gap-step", "40", "--closing-step", "15",
                 "--horizon", "5", "--t-inf", "20", "--off-grid", "0", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["worst_case"]["envelope"] is False and d["worst_case"]["masses_kg"] == [10000.0]
    for bad in (["--speed-step", "0.1"], ["--speed-step", "nan"],
                ["--paper-worst-case", "--speed-step", "2"]):
        assert main(["certify", *bad]) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("safeacc: error:")
