"""Truck model: energy balance against a hand calculation, physics invariants (hypothesis),
fuel-map interpolation against scipy, batch-first correctness.

Every "hand" helper below works from the raw preset JSON (`preset` fixture), never from
`safeacc.truck`, so the model is checked against an independent reading of SPEC section 2.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.interpolate import RegularGridInterpolator

from safeacc.errors import ConfigError, UnknownNameError
from safeacc.truck import TruckModel, load_truck

G = 9.81
RPM = 2.0 * math.pi / 60.0  # rpm -> rad/s
# speed at which the top gear reaches the engine's max speed (2050 rpm): the truck's top speed
V_TOP = 2050 * RPM * 0.498 / (0.8571 * 2.64)  # ~47.25 m/s

FAST = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


# ----------------------------------------------------------------------------- hand helpers
def hand_resistance(p: dict, v: float, m: float, grade: float = 0.0) -> float:
    b = p["body"]
    th = math.atan(grade)
    return (0.5 * b["air_density_kg_m3"] * b["frontal_area_m2"] * b["drag_coefficient"] * v * v
            + m * G * b["rolling_resistance_coefficient"] * math.cos(th) + m * G * math.sin(th))


def hand_accessories(w: float) -> float:
    """fan 0.0052 w^2 + 0.0013 w - 0.0764 (>= 0), alternator 1901 / w, other 22.72 [N m]."""
    return max(0.0052 * w * w + 0.0013 * w - 0.0764, 0.0) + 1901.0 / w + 22.72


def hand_lerp(xs: list[float], ys: list[float], x: float) -> float:
    """Linear interpolation, held at the ends."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    for k in range(len(xs) - 1):
        if xs[k] <= x <= xs[k + 1]:
            f = (x - xs[k]) / (xs[k + 1] - xs[k])
            return ys[k] + f * (ys[k + 1] - ys[k])
    raise AssertionError("unreachable")


def hand_gear_eff(p: dict, rpm: float, gear: int) -> float:
    ge = p["transmission"]["gear_efficiency"]
    col = [row[gear - 1] for row in ge["efficiency_by_speed_then_gear"]]
    return hand_lerp(ge["engine_speed_rpm"], col, rpm)


def hand_fuel(p: dict, rpm: float, torque: float) -> float:
    """Bilinear interpolation of the g/s map, written out cell by cell (inside the grid)."""
    fm = p["engine"]["fuel_map"]
    ws, ts = fm["engine_speed_rpm"], fm["engine_torque_nm"]
    m = fm["fuel_rate_g_s_by_torque_then_speed"]
    assert ws[0] <= rpm <= ws[-1] and ts[0] <= torque <= ts[-1], "hand map only inside the grid"
    i = max(k for k in range(len(ws) - 1) if ws[k] <= rpm)
    j = max(k for k in range(len(ts) - 1) if ts[k] <= torque)
    a = (rpm - ws[i]) / (ws[i + 1] - ws[i])
    b = (torque - ts[j]) / (ts[j + 1] - ts[j])
    lower = m[j][i] + a * (m[j][i + 1] - m[j][i])  # along speed at torque ts[j]
    upper = m[j + 1][i] + a * (m[j + 1][i + 1] - m[j + 1][i])  # along speed at torque ts[j+1]
    return lower + b * (upper - lower)


def hand_steady_state(p: dict, v: float, m: float, gear: int) -> dict[str, float]:
    """Resistance -> wheel torque -> engine torque (+ accessories) -> fuel, at steady speed."""
    t = p["transmission"]
    f_r = hand_resistance(p, v, m)
    t_wheel = f_r * p["body"]["wheel_radius_m"]
    i_g, i_fd = t["gear_ratios"][gear - 1], t["final_drive_ratio"]
    w = v / p["body"]["wheel_radius_m"] * i_g * i_fd
    rpm = w / RPM
    eta_g, eta_fd = hand_gear_eff(p, rpm, gear), t["final_drive_efficiency"]
    t_e = t_wheel / (i_g * i_fd * eta_g * eta_fd) + hand_accessories(w)
    return {"f_r": f_r, "t_wheel": t_wheel, "rpm": rpm, "t_e": t_e,
            "fuel": hand_fuel(p, rpm, t_e)}


def hand_curve(p: dict, key: str, rpm: float) -> float:
    tc = p["engine"]["torque_curve"]
    return hand_lerp(tc["engine_speed_rpm"], tc[key], rpm)


# ----------------------------------------------------------------------------- energy balance
@pytest.mark.parametrize("gear", [10, 9])
def test_energy_balance_25mps_flat_9t(preset, truck, gear):
    v, m = 25.0, 9000.0
    hand = hand_steady_state(preset, v, m, gear)
    op = truck.operating_point(v, gear, m, hand["t_wheel"])
    # the model and the hand calculation agree to rounding (measured: <= 2.2e-16 relative);
    # an 8 N m accessory error moves them by 0.8 % (test_energy_balance_catches_8_nm)
    assert float(op.engine_speed_rpm) == pytest.approx(hand["rpm"], rel=1e-12)
    assert float(op.engine_torque_nm) == pytest.approx(hand["t_e"], rel=1e-12)
    assert float(op.fuel_rate_g_s) == pytest.approx(hand["fuel"], rel=1e-12)
    assert float(op.service_brake_torque_nm) == pytest.approx(0.0, abs=1e-9)  # rounding: 2e-13
    # the model's own resistance agrees, so the hand torque is the steady-state torque
    assert float(truck.resistance(v, m)) == pytest.approx(hand["f_r"], rel=1e-9)

    # stepping the model at that torque holds 25 m/s and burns the hand fuel rate
    speed = v
    fuel = 0.0
    for _ in range(50):
        speed, dx, op = truck.step(speed, gear, m, 0.0, hand["t_wheel"], 0.1)
        fuel += float(op.fuel_rate_g_s) * 0.1
        assert float(dx) == pytest.approx(2.5, rel=1e-9)
    assert float(speed) == pytest.approx(v, abs=1e-9)
    assert fuel / 5.0 == pytest.approx(hand["fuel"], rel=1e-12)


@pytest.mark.parametrize("gear", [10, 9])
def test_energy_balance_catches_8_nm(preset, gear):
    """The tolerances above are tight enough to see 8 N m of extra accessory torque."""
    import dataclasses

    params = load_truck()
    off = TruckModel(dataclasses.replace(params, accessory_other_nm=params.accessory_other_nm + 8))
    hand = hand_steady_state(preset, 25.0, 9000.0, gear)
    op = off.operating_point(25.0, gear, 9000.0, hand["t_wheel"])
    assert abs(float(op.engine_torque_nm) / hand["t_e"] - 1.0) > 1e-3
    assert abs(float(op.fuel_rate_g_s) / hand["fuel"] - 1.0) > 1e-3


def test_hand_steady_state_numbers_are_plausible(preset):
    """Anchor the hand calculation itself (numbers worked out once, SPEC 2 and the JSON)."""
    g10 = hand_steady_state(preset, 25.0, 9000.0, 10)
    g9 = hand_steady_state(preset, 25.0, 9000.0, 9)
    assert g10["f_r"] == pytest.approx(3606.5, abs=1.0)  # 2282.2 N aero + 1324.4 N rolling
    assert g10["rpm"] == pytest.approx(1084.7, abs=0.5)
    assert g9["rpm"] == pytest.approx(1265.6, abs=0.5)
    assert g10["t_e"] == pytest.approx(979.1, abs=1.0)
    assert g9["t_e"] == pytest.approx(863.7, abs=1.0)
    assert g10["fuel"] == pytest.approx(5.935, abs=0.01)
    assert g9["fuel"] == pytest.approx(6.198, abs=0.01)


def test_spec_9t_at_25mps_needs_about_90kw(preset, truck):
    power = hand_resistance(preset, 25.0, 9000.0) * 25.0
    assert power == pytest.approx(90e3, rel=0.03)
    assert float(truck.resistance(25.0, 9000.0)) * 25.0 == pytest.approx(90e3, rel=0.03)
    # ... "i.e. about 8.4 MPG" in the better of the two top gears
    best = min(hand_steady_state(preset, 25.0, 9000.0, g)["fuel"] for g in (9, 10))
    miles_per_s = 25.0 / 1609.344
    gallons_per_s = best / 1000.0 / 0.835 / 3.785411784
    assert miles_per_s / gallons_per_s == pytest.approx(8.4, rel=0.05)


@pytest.mark.parametrize("gear", [10, 9])
def test_env_holding_25mps_burns_hand_fuel_rate(preset, write_cycle, gear):
    from safeacc.envs import TruckACCEnv
    from safeacc.metrics import EpisodeMetrics

    hand = hand_steady_state(preset, 25.0, 9000.0, gear)
    path = write_cycle([25.0] * 40)
    env = TruckACCEnv("highway-eval", cycle=str(path), initial_gap_m=100000.0, v_set_mps=25.0)
    env.reset(seed=0)
    env.v, env.gear = 25.0, gear  # start at steady state (the env starts at standstill)
    action = np.array([float(env.torque_to_action(hand["t_wheel"])), 0.0], dtype=np.float32)
    metrics = EpisodeMetrics(truck=env.truck)
    for _ in range(20):
        _, reward, term, trunc, info = env.step(action)
        metrics.update(info, reward)
        assert not term and not trunc
        assert info["gear"] == gear and not info["gear_overridden"]
        # the only error is the float32 action's rounding of the torque (measured: 4e-8 m/s,
        # 1.2e-8 relative in fuel); 8 N m of accessory torque would be 0.8 %
        assert info["v_host"] == pytest.approx(25.0, abs=1e-6)
        assert info["fuel_rate_g_s"] == pytest.approx(hand["fuel"], rel=1e-6)
        assert info["engine_speed_rpm"] == pytest.approx(hand["rpm"], rel=1e-7)
        assert not info["in_range"]
    s = metrics.summary()
    assert s["distance_m"] == pytest.approx(25.0 * 10.0, rel=1e-7)
    assert s["fuel_kg"] * 1000.0 == pytest.approx(hand["fuel"] * 10.0, rel=1e-6)
    expected_mpg = (25.0 / 1609.344) / (hand["fuel"] / 1000.0 / 0.835 / 3.785411784)
    assert s["mpg"] == pytest.approx(expected_mpg, rel=1e-6)
    # steady cruise: the wheels deliver the resistance work and nothing is braked away
    resist = float(env.truck.resistance(25.0, 9000.0))
    assert s["traction_energy_mj"] * 1e6 == pytest.approx(resist * s["distance_m"], rel=1e-6)
    assert s["braking_energy_mj"] == 0.0


def test_braking_to_standstill_brakes_away_the_kinetic_energy(write_cycle):
    """Full braking from 20 m/s: the braked wheel energy lies between the kinetic energy less
    the most the resistances can take (at 20 m/s over the stopping distance) and the kinetic
    energy with the rotating inertia of the starting gear."""
    from safeacc.envs import TruckACCEnv
    from safeacc.metrics import EpisodeMetrics

    env = TruckACCEnv("highway-eval", cycle=str(write_cycle([30.0] * 60)),
                      initial_gap_m=100000.0, v_set_mps=25.0)
    env.reset(seed=0)
    env.v, env.gear = 20.0, 8
    metrics = EpisodeMetrics(truck=env.truck)
    while env.v > 0.0:
        _, reward, *_, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))
        metrics.update(info, reward)
    s = metrics.summary()
    tm = env.truck
    ke, ke_eq = 0.5 * 9000.0 * 20.0**2, 0.5 * float(tm.equivalent_mass(20.0, 8, 9000.0)) * 400.0
    lower = ke - float(tm.resistance(20.0, 9000.0)) * s["distance_m"]
    assert lower < s["braking_energy_mj"] * 1e6 < ke_eq
    assert s["traction_energy_mj"] == 0.0


def test_idle_fuel_at_standstill(preset, truck):
    op = truck.operating_point(0.0, 1, 9000.0, 0.0)
    w_idle = 650 * RPM
    assert float(op.engine_speed_rpm) == pytest.approx(650.0)
    assert bool(op.clutch_slipping)
    expected = hand_fuel(preset, 650.0, hand_accessories(w_idle))
    assert float(op.fuel_rate_g_s) == pytest.approx(expected, rel=1e-6)
    assert float(op.fuel_rate_g_s) > 0.0
    # braking at standstill: the engine still idles and burns idle fuel
    op_b = truck.operating_point(0.0, 1, 9000.0, -5000.0)
    assert float(op_b.fuel_rate_g_s) == pytest.approx(expected, rel=1e-6)


# ----------------------------------------------------------------------------- fuel map
def _rgi(preset: dict) -> RegularGridInterpolator:
    fm = preset["engine"]["fuel_map"]
    return RegularGridInterpolator(
        (np.asarray(fm["engine_torque_nm"], float),
         np.asarray(fm["engine_speed_rpm"], float) * RPM),
        np.asarray(fm["fuel_rate_g_s_by_torque_then_speed"], float), method="linear")


@settings(max_examples=200, deadline=None)
@given(rpm=st.floats(650.0, 1800.0), torque=st.floats(-250.0, 2250.0))
def test_fuel_rate_matches_scipy_inside_grid(preset, truck, rpm, torque):
    rgi = _rgi(preset)
    w = rpm * RPM
    expected = float(rgi([[torque, w]])[0])
    assert float(truck.fuel_rate(w, torque)) == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert float(truck.fuel_rate(w, torque)) == pytest.approx(hand_fuel(preset, rpm, torque),
                                                              rel=1e-9, abs=1e-12)


def test_fuel_rate_matches_scipy_vectorised_and_on_nodes(preset, truck):
    rgi = _rgi(preset)
    fm = preset["engine"]["fuel_map"]
    rng = np.random.default_rng(1)
    w = rng.uniform(650.0, 1800.0, 20000) * RPM
    t = rng.uniform(-250.0, 2250.0, 20000)
    np.testing.assert_allclose(truck.fuel_rate(w, t), rgi(np.c_[t, w]), rtol=1e-9, atol=1e-12)
    ww, tt = np.meshgrid(np.asarray(fm["engine_speed_rpm"]) * RPM, fm["engine_torque_nm"])
    np.testing.assert_allclose(truck.fuel_rate(ww, tt),
                               np.asarray(fm["fuel_rate_g_s_by_torque_then_speed"]), atol=1e-12)


def test_fuel_rate_outside_grid(preset, truck):
    fm = preset["engine"]["fuel_map"]
    m = np.asarray(fm["fuel_rate_g_s_by_torque_then_speed"])
    w = 1400 * RPM
    # torque clamped to the grid
    assert float(truck.fuel_rate(w, 5000.0)) == pytest.approx(float(truck.fuel_rate(w, 2250.0)))
    assert float(truck.fuel_rate(w, -1000.0)) == pytest.approx(float(truck.fuel_rate(w, -250.0)))
    # below idle: held at idle speed
    assert float(truck.fuel_rate(300 * RPM, 500.0)) == pytest.approx(
        float(truck.fuel_rate(650 * RPM, 500.0)))
    # above 1800 rpm: the last cell's slope in speed is extended (documented choice)
    j = fm["engine_torque_nm"].index(520)
    slope = (m[j, -1] - m[j, -2]) / (1800 - 1672)
    assert float(truck.fuel_rate(1950 * RPM, 520.0)) == pytest.approx(m[j, -1] + 150 * slope)
    assert np.all(truck.fuel_rate(np.linspace(0, 400, 50), np.linspace(-900, 9000, 50)) >= 0)


# ----------------------------------------------------------------------------- invariants
row = st.tuples(
    st.floats(0.0, 47.0),  # host speed [m/s] (top speed ~47.25 m/s)
    st.integers(-3, 14),  # requested gear (clipped to 1..10 by resolve_gear)
    st.floats(5000.0, 10000.0),  # mass
    st.floats(-0.08, 0.08),  # grade
    st.one_of(st.floats(-6e4, 6e4), st.sampled_from([0.0, 1e12, -1e12, math.inf, -math.inf])),
)
batches = st.lists(row, min_size=1, max_size=40)


def _cols(rows):
    v, g, m, gr, t = (np.array(c) for c in zip(*rows, strict=True))
    return v.astype(float), g.astype(np.int64), m.astype(float), gr.astype(float), t.astype(float)


def _indep_bounds(p: dict, v: np.ndarray, gear: np.ndarray, m: np.ndarray, grade: np.ndarray):
    """Loosest physically allowed deceleration and acceleration [m/s^2], from the JSON.

    Braking: 0.3 g service brakes + closed-throttle engine torque and accessories through the
    driveline (with the worst efficiency of that gear) + resistance. Traction: full-load torque
    through the driveline with the best efficiency. Equivalent mass bracketed with and without
    the engine's inertia."""
    b, tr, e = p["body"], p["transmission"], p["engine"]
    r = b["wheel_radius_m"]
    dec, acc = np.empty(len(v)), np.empty(len(v))
    for k in range(len(v)):
        ratio = tr["gear_ratios"][gear[k] - 1] * tr["final_drive_ratio"]
        w = max(v[k] / r * ratio, e["idle_speed_rpm"] * RPM)
        rpm = w / RPM
        col = [row[gear[k] - 1] for row in tr["gear_efficiency"]["efficiency_by_speed_then_gear"]]
        eta_fd = tr["final_drive_efficiency"]
        eta_lo, eta_hi = min(col) * eta_fd, max(col) * eta_fd
        t_ct = abs(hand_curve(p, "closed_throttle_torque_nm", rpm))
        eb = (t_ct + hand_accessories(w)) * ratio / eta_lo
        full = max(hand_curve(p, "max_torque_nm", rpm), 0.0) * ratio * eta_hi
        service = p["brakes"]["service_brake_max_deceleration_g"] * m[k] * G * r
        fr = hand_resistance(p, v[k], m[k], grade[k]) * r
        m_lo = m[k] + b["wheel_inertia_kg_m2"] / r**2
        m_hi = m_lo + ratio**2 * e["inertia_kg_m2"] / r**2
        num_d = service + eb + fr
        dec[k] = num_d / (m_lo if num_d > 0 else m_hi) / r
        num_a = full - fr
        acc[k] = num_a / (m_lo if num_a > 0 else m_hi) / r
    return dec, acc


@FAST
@given(batches)
def test_step_invariants(preset, truck, rows):
    v, req, m, grade, torque = _cols(rows)
    gear, _ = truck.resolve_gear(v, req)
    dt = 0.1
    v_next, dx, op = truck.step(v, gear, m, grade, torque, dt)
    assert v_next.shape == v.shape
    assert np.all(np.isfinite(v_next)) and np.all(v_next >= 0.0)
    assert np.all(dx >= 0.0)
    assert np.all(np.isfinite(op.fuel_rate_g_s)) and np.all(op.fuel_rate_g_s >= 0.0)
    assert np.all(op.service_brake_torque_nm >= 0.0)
    closed = ~np.asarray(op.clutch_slipping)
    rpm = np.asarray(op.engine_speed_rpm)
    assert np.all(rpm[closed] >= 650.0 * (1 - 1e-9)), rpm[closed]
    assert np.all(rpm[closed] <= 2050.0 * (1 + 1e-9)), rpm[closed]
    assert np.all(rpm[~closed] == pytest.approx(650.0))
    dec, acc = _indep_bounds(preset, v, gear, m, grade)
    measured = (v_next - v) / dt
    tol = 1e-9 * (1 + np.abs(dec))
    assert np.all(-measured <= dec + tol), (measured, dec)
    # clamped-at-zero steps decelerate less than the model would, never more
    moving_on = v_next > 0
    assert np.all(measured[moving_on] <= acc[moving_on] + 1e-9 * (1 + np.abs(acc[moving_on])))


@FAST
@given(st.lists(st.tuples(st.floats(0.0, 60.0), st.integers(1, 10), st.floats(5000.0, 10000.0)),
                min_size=1, max_size=40))
def test_traction_limits_ordered(truck, rows):
    v, g, m = (np.array(c) for c in zip(*rows, strict=True))
    g = g.astype(np.int64)
    t_min, t_max = truck.traction_limits(v, g, m)
    assert np.all(np.isfinite(t_min)) and np.all(np.isfinite(t_max))
    assert np.all(t_min <= t_max)
    lo, hi = truck.valid_gear_range(v)
    valid = (g >= lo) & (g <= hi)
    assert np.all(t_min[valid] <= 0.0) and np.all(t_max[valid] >= 0.0)
    # service brakes alone give at least 0.3 g
    assert np.all(-t_min >= 0.3 * m * G * 0.498 * (1 - 1e-12))


def test_traction_limits_2d_grid(truck):
    v = np.linspace(0.0, V_TOP, 300)[:, None]
    gears = np.arange(1, 11)[None, :]
    for mass in (5000.0, 10000.0):
        t_min, t_max = truck.traction_limits(v, gears, mass)
        assert t_min.shape == t_max.shape == (300, 10)
        assert np.all(t_min <= t_max)
        lo, hi = truck.valid_gear_range(v[:, 0])
        valid = (gears >= lo[:, None]) & (gears <= hi[:, None])
        assert np.all(t_min[valid] <= 0.0) and np.all(t_max[valid] >= 0.0)


@settings(max_examples=300, deadline=None)
@given(v=st.floats(0.0, 80.0), req=st.integers(-100, 100))
def test_resolve_gear(truck, v, req):
    gear, overridden = truck.resolve_gear(v, req)
    lo, hi = truck.valid_gear_range(v)
    gear, lo, hi = int(gear), int(lo), int(hi)
    assert 1 <= lo <= hi <= 10
    assert lo <= gear <= hi
    clipped = min(max(req, 1), 10)
    assert bool(overridden) == (gear != clipped)
    if lo <= clipped <= hi:
        assert gear == clipped  # a valid request is honoured
    else:
        assert gear == (lo if clipped < lo else hi)  # otherwise the nearest valid gear
    if v <= V_TOP and v >= truck.v_slip:
        rpm = float(truck.engine_speed(v, gear)) / RPM
        assert 650.0 * (1 - 1e-9) <= rpm <= 2050.0 * (1 + 1e-9)


def test_valid_gear_range_edges(truck):
    lo, hi = truck.valid_gear_range(np.array([0.0, 1.0, truck.v_slip * 0.999]))
    assert lo.tolist() == [1, 1, 1] and hi.tolist() == [1, 1, 1]
    lo, hi = truck.valid_gear_range(np.array([60.0, 100.0]))
    assert lo.tolist() == [10, 10] and hi.tolist() == [10, 10]
    lo, hi = truck.valid_gear_range(25.0)
    assert int(lo) <= 9 and int(hi) == 10


@FAST
@given(batches)
def test_batch_equals_scalar(truck, rows):
    v, req, m, grade, torque = _cols(rows)
    gear, over = truck.resolve_gear(v, req)
    t_min, t_max = truck.traction_limits(v, gear, m)
    v_next, dx, op = truck.step(v, gear, m, grade, torque, 0.1)
    for k in range(len(v)):
        g1, o1 = truck.resolve_gear(v[k], int(req[k]))
        assert int(g1) == gear[k] and bool(o1) == over[k]
        lo1, hi1 = truck.traction_limits(v[k], int(gear[k]), m[k])
        assert float(lo1) == pytest.approx(t_min[k], rel=1e-12, abs=1e-9)
        assert float(hi1) == pytest.approx(t_max[k], rel=1e-12, abs=1e-9)
        vn1, dx1, op1 = truck.step(v[k], int(gear[k]), m[k], grade[k], torque[k], 0.1)
        assert float(vn1) == pytest.approx(v_next[k], rel=1e-12, abs=1e-12)
        assert float(dx1) == pytest.approx(dx[k], rel=1e-12, abs=1e-12)
        for name in ("traction_torque_nm", "engine_speed_rad_s", "engine_torque_nm",
                     "service_brake_torque_nm", "fuel_rate_g_s"):
            assert float(getattr(op1, name)) == pytest.approx(
                float(getattr(op, name)[k]), rel=1e-12, abs=1e-9), name
        assert bool(op1.clutch_slipping) == bool(op.clutch_slipping[k])


def test_broadcasting_scalar_mass_and_grade(truck):
    v = np.linspace(0.0, 40.0, 9)
    gear, _ = truck.resolve_gear(v, 10)
    vb, _, opb = truck.step(v, gear, 9000.0, 0.02, 3000.0, 0.1)
    vf, _, opf = truck.step(v, gear, np.full(9, 9000.0), np.full(9, 0.02), np.full(9, 3000.0), 0.1)
    np.testing.assert_allclose(vb, vf)
    np.testing.assert_allclose(opb.fuel_rate_g_s, opf.fuel_rate_g_s)


def test_torque_request_is_clipped_and_brakes_take_the_rest(truck):
    v, g, m = 20.0, 8, 9000.0
    t_min, t_max = (float(x) for x in truck.traction_limits(v, g, m))
    assert float(truck.operating_point(v, g, m, 1e9).traction_torque_nm) == pytest.approx(t_max)
    op = truck.operating_point(v, g, m, -1e9)
    assert float(op.traction_torque_nm) == pytest.approx(t_min)
    # at full braking the engine is at its closed-throttle torque and the service brakes
    # supply 0.3 m g r_w
    w = float(truck.engine_speed(v, g))
    assert float(op.engine_torque_nm) == pytest.approx(float(truck.closed_throttle_torque(w)))
    assert float(op.service_brake_torque_nm) == pytest.approx(0.3 * m * G * 0.498, rel=1e-9)
    # a mild negative request needs no service brake
    op_mild = truck.operating_point(v, g, m, -100.0)
    assert float(op_mild.service_brake_torque_nm) == pytest.approx(0.0, abs=1e-9)


def test_full_engine_braking_is_fuel_cut(truck):
    """SPEC 2: "T_t < 0: the engine motors (fuel cut) down to its closed-throttle torque".

    With the engine fully motored (at its closed-throttle torque, service brakes adding the
    rest) no fuel is injected, so the fuel rate must be 0."""
    bad = []
    for v, gear in [(5.0, 2), (10.0, 4), (20.0, 8), (25.0, 10), (30.0, 9)]:
        op = truck.operating_point(v, gear, 9000.0, -1e9)
        w = float(truck.engine_speed(v, gear))
        assert float(op.engine_torque_nm) == pytest.approx(float(truck.closed_throttle_torque(w)))
        if abs(float(op.fuel_rate_g_s)) > 1e-9:
            bad.append(f"{v:g} m/s gear {gear} ({w / RPM:.0f} rpm, "
                       f"{float(op.engine_torque_nm):.1f} N m): {float(op.fuel_rate_g_s):.4f} g/s")
    assert not bad, "fuel burnt at closed throttle (no fuel cut): " + "; ".join(bad)


def test_equivalent_mass(preset, truck):
    b, t, e = preset["body"], preset["transmission"], preset["engine"]
    r = b["wheel_radius_m"]
    for gear in (1, 5, 10):
        ratio = t["gear_ratios"][gear - 1] * t["final_drive_ratio"]
        expected = 9000 + b["wheel_inertia_kg_m2"] / r**2 + ratio**2 * e["inertia_kg_m2"] / r**2
        assert float(truck.equivalent_mass(20.0, gear, 9000.0)) == pytest.approx(expected)


def test_mpg_formula(truck):
    # 16093.44 m = 10 miles on 3.785411784 L * 0.835 kg/L = 1 gallon -> 10 MPG
    fuel_g = 3.785411784 * 0.835 * 1000.0
    assert float(truck.mpg(16093.44, fuel_g)) == pytest.approx(10.0, rel=1e-12)
    assert np.isnan(truck.mpg(100.0, 0.0))


# ----------------------------------------------------------------------------- presets
def test_load_truck_errors(tmp_path, preset):
    with pytest.raises(UnknownNameError, match="no_such_truck"):
        load_truck("no_such_truck")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="bad.json"):
        load_truck(bad)
    broken = dict(preset)
    broken.pop("brakes")
    path = tmp_path / "nobrakes.json"
    path.write_text(json.dumps(broken))
    with pytest.raises(ConfigError, match="brakes"):
        load_truck(path)
    # a copy of the preset loads like the preset
    ok = tmp_path / "copy.json"
    ok.write_text(json.dumps(preset))
    assert TruckModel(load_truck(ok)).fuel_max_g_s == TruckModel().fuel_max_g_s


def edited_truck(tmp_path: Path, preset: dict, path: tuple[str, ...], value: object) -> Path:
    """A copy of the preset with the key at `path` set to `value`, as a JSON file."""
    import copy

    d = copy.deepcopy(preset)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    f = tmp_path / "t.json"
    f.write_text(json.dumps(d))
    return f


@pytest.mark.parametrize("path, value, message", [
    (("body", "drag_coefficient"), True, "body.drag_coefficient must be a number, got True"),
    (("body", "drag_coefficient"), "0.8", "body.drag_coefficient must be a number, got '0.8'"),
    (("engine", "idle_speed_rpm"), None, "engine.idle_speed_rpm must be a number"),
    (("transmission", "gear_ratios"), [14.8, "10.9", 8.1], "gear_ratios must be a number"),
    (("engine", "fuel_map", "engine_speed_rpm"), [600, False, 1000], "must be a number"),
    (("engine", "fuel_map", "fuel_rate_g_s_by_torque_then_speed"), [[1.0, 2.0], [1.0]],
     "rectangular"),
    (("body", "mass_range_kg"), [5000, 7000, 10000], "mass_range_kg must be \\[low, high\\]"),
    (("body", "drag_coeficient"), 0.8, "unknown key 'body.drag_coeficient'"),
    (("engine", "fuel_map", "units"), "g/s", "unknown key 'engine.fuel_map.units'"),
    (("colour",), "red", "unknown key 'colour'"),
    (("engine", "accessory_torque_nm", "fan"), "0.006*w**2", "fan must be the model's"),
    (("engine", "accessory_torque_nm", "alternator"), "2000/w", "alternator must be the"),
    (("engine", "torque_response_time_constant_s"), "abc", "time_constant_s must be a number"),
    (("engine", "torque_response_time_constant_s"), -0.2, "time_constant_s must be a number >="),
    (("body", "drag_coefficient"), list(range(1000)), "got \\[0, 1, 2.*\\.\\.\\.$"),
])
def test_a_truck_file_is_read_strictly(tmp_path, preset, path, value, message) -> None:
    """A value that is not a JSON number was converted (true -> 1.0, "0.8" -> 0.8), a key the
    model does not read was ignored, and an accessory formula other than the model's was
    silently not used: each is one ConfigError naming the key (session 29)."""
    f = edited_truck(tmp_path, preset, path, value)
    with pytest.raises(ConfigError, match=message):
        load_truck(f)


def test_a_truck_file_may_carry_notes_and_reformat_the_formulas(tmp_path, preset) -> None:
    import copy

    d = copy.deepcopy(preset)
    d["notes"] = "my copy"
    acc = d["engine"]["accessory_torque_nm"]
    acc["fan"] = "  " + acc["fan"].replace(" + ", "  +  ")  # whitespace only
    del acc["alternator"]  # the model's formula applies; the key is optional
    del d["engine"]["torque_response_time_constant_s"]
    f = tmp_path / "t.json"
    f.write_text(json.dumps(d))
    assert TruckModel(load_truck(f)).fuel_max_g_s == TruckModel().fuel_max_g_s


def test_a_truck_files_errors_name_the_file(tmp_path, preset) -> None:
    """They said "truck preset t", which a user's file is not."""
    import copy

    d = copy.deepcopy(preset)
    d["body"]["drag_coeficient"] = 0.6
    f = tmp_path / "mine.json"
    f.write_text(json.dumps(d))
    with pytest.raises(ConfigError, match=f"^truck file {f}: unknown key"):
        load_truck(f)
    d = copy.deepcopy(preset)
    d["body"]["mass_range_kg"] = [9000, 5000]
    f.write_text(json.dumps(d))
    with pytest.raises(ConfigError, match=f"^truck file {f}: mass range"):
        load_truck(f)


@pytest.mark.parametrize("path, value, message", [
    (("body", "wheel_radius_m"), 498.0, "wheel_radius_m = 498, outside 0.2..1.5 m"),  # mm
    (("body", "mass_range_kg"), [5, 10], "mass_range_kg holds 5, outside 500..250000 kg"),  # t
    (("brakes", "service_brake_max_deceleration_g"), 2.94, "outside 0.05..1.5 g"),  # m/s^2
    (("engine", "idle_speed_rpm"), 68.0, "idle_speed_rpm = 68, outside 300..1500 rpm"),  # rad/s
    (("fuel", "diesel_density_kg_per_l"), 835.0, "outside 0.4..1.1 kg/l"),  # kg/m^3
    (("body", "drag_coefficient"), 0.08, "drag_coefficient = 0.08, outside"),  # the paper's typo
    (("body", "rolling_resistance_coefficient"), 1.5, "outside 0..0.1"),  # in per cent
    (("engine", "fuel_map", "engine_speed_rpm"), [68.1 + 13.4 * k for k in range(10)],
     "engine_speed_rpm peaks at 188.7, outside 1000..25000 rpm"),  # rad/s
])
def test_a_truck_files_unit_slips_are_refused(tmp_path, preset, path, value, message) -> None:
    """Units were unchecked: a radius in mm was driven as a 498 m wheel (session 30)."""
    f = edited_truck(tmp_path, preset, path, value)
    hint = "a typo. it has no unit" if path[-1].endswith("coefficient") else "a unit slip"
    with pytest.raises(ConfigError, match=f"^truck file {f}: .*{message}.*{hint}"):
        load_truck(f)


@pytest.mark.parametrize("path, value", [
    (("body", "mass_range_kg"), [60000, 130000]),  # a road train
    (("body", "air_density_kg_m3"), 1.52),  # -40 C
    (("fuel", "diesel_density_kg_per_l"), 0.54),  # LPG
    (("body", "rolling_resistance_coefficient"), 0.06),  # gravel
    (("engine", "max_speed_rpm"), 16000.0),  # an e-motor
    (("transmission", "gear_ratios"), [19.3, 14.8, 10.9, 8.1, 6.0, 4.4, 3.3, 2.4, 1.8, 1.0]),
])
def test_a_real_vehicles_numbers_are_accepted(tmp_path, preset, path, value) -> None:
    """The plausibility ranges refuse unit slips, not real vehicles (a review's list)."""
    f = edited_truck(tmp_path, preset, path, value)
    load_truck(f)


def test_a_fuel_map_in_kg_per_s_is_refused_by_its_peak(tmp_path, preset) -> None:
    """The fuel map and the torque curve are checked at their peak (zeros are legitimate)."""
    import copy

    d = copy.deepcopy(preset)
    fm = d["engine"]["fuel_map"]
    fm["fuel_rate_g_s_by_torque_then_speed"] = [
        [x / 1000 for x in row] for row in fm["fuel_rate_g_s_by_torque_then_speed"]]
    f = tmp_path / "t.json"
    f.write_text(json.dumps(d))
    with pytest.raises(ConfigError, match="peaks at 0.02, outside 0.1..200 g/s"):
        load_truck(f)
    d = copy.deepcopy(preset)
    d["engine"]["torque_curve"]["max_torque_nm"] = [
        x / 1000 for x in d["engine"]["torque_curve"]["max_torque_nm"]]  # kN m
    f.write_text(json.dumps(d))
    with pytest.raises(ConfigError, match="max_torque_nm peaks at 2.2678, outside 100"):
        load_truck(f)
