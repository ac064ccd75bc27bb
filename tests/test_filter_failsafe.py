"""Every filter fails safe (issue 15): for any state, however broken (NaN, +-inf, zero,
negative, huge fields, dt <= 0), and any proposal, the applied torque is finite, never above
the bound when feasible, and full braking, reported infeasible and intervened, otherwise; a bad
row of a batch leaves the other rows' answers unchanged, bit for bit."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safeacc.constants import FILTER_GAP_MAX_M, FILTER_SPEED_MAX_MPS, GRADE_MAX
from safeacc.safety import FollowState, make_filter
from safeacc.truck import TruckModel

TM = TruckModel()
MASSES = TM.p.plausible_mass_kg  # every mass and grade the env accepts
FILTERS = {"ecbf": make_filter("ecbf", TM), "ecbf-bare": make_filter("ecbf", TM, step_guard=False),
           "stopping": make_filter("stopping", TM)}
FIELDS = ("gap_m", "v_host_mps", "v_lead_mps", "lead_accel_mps2", "mass_kg", "grade", "gear")
PROPS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
HOSTILE = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, -1e300, 1e300, 1e20, -1e20, 1e-300,
           1e9, 5e-324]
HEAVY = TM.p.plausible_mass_kg[1]


def strongest_braking(mass: float) -> float:
    """An upper bound on the filter's fail-safe torque: T_min at `mass`, at its most negative
    over a grid of speeds and every gear valid there (the filter's floor is at or below it)."""
    v = np.linspace(0.0, FILTER_SPEED_MAX_MPS, 401)
    gears = np.arange(1, TM.p.n_gears + 1)
    lo, hi = TM.valid_gear_range(v)
    t_min, _ = TM.traction_limits(v[:, None], gears, mass)
    return float(np.min(np.where((gears >= lo[:, None]) & (gears <= hi[:, None]), t_min,
                                 np.inf)))


BRAKE_HEAVY = strongest_braking(HEAVY)


def fail_safe_limit(v: float, gear: float, mass: float) -> float:
    """What the fail-safe torque must be at or below: T_min at the row's own speed, gear and
    mass where those are plausible (and the gear one the box holds at that speed), the
    strongest over what they may be otherwise."""
    lo_m, hi_m = TM.p.plausible_mass_kg
    m = mass if lo_m <= mass <= hi_m else HEAVY
    if 0.0 <= v <= FILTER_SPEED_MAX_MPS and 1 <= gear <= TM.p.n_gears and gear == int(gear):
        lo, hi = TM.valid_gear_range(v)
        if lo <= gear <= hi:  # a gear the box holds at v (else its T_min is extrapolation)
            return float(TM.traction_limits(v, int(gear), m)[0])
    return strongest_braking(m)


def plausible(draw: st.DrawFn) -> dict[str, float]:
    v_h, v_l = draw(st.floats(0.0, 42.0)), draw(st.floats(0.0, 42.0))
    gear, _ = TM.resolve_gear(v_h, draw(st.integers(1, 10)))
    return {"gap_m": draw(st.floats(0.0, 300.0)), "v_host_mps": v_h, "v_lead_mps": v_l,
            "lead_accel_mps2": max(draw(st.floats(-4.5, 3.0)), -v_l / 0.1),
            "mass_kg": draw(st.floats(*MASSES)), "grade": draw(st.floats(-GRADE_MAX, GRADE_MAX)),
            "gear": float(gear)}


def hostile_value(field: str) -> st.SearchStrategy[float]:
    extra = [0.5, 11.0, 2.5, -3.0] if field == "gear" else []
    return st.one_of(st.sampled_from(HOSTILE + extra),
                     st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def any_state(draw: st.DrawFn) -> FollowState:
    """A plausible state with any number of its fields (and dt) replaced by hostile values."""
    s = plausible(draw)
    for f in draw(st.sets(st.sampled_from(FIELDS))):
        s[f] = draw(hostile_value(f))
    dt = draw(st.one_of(st.just(0.1), st.sampled_from([0.0, -0.1, math.nan, math.inf, 1e9,
                                                       -math.inf, 5e-324])))
    as_arrays = draw(st.booleans())  # one-row arrays (the env) or plain floats
    return FollowState(**{k: np.array([v]) if as_arrays else v for k, v in s.items()},
                       dt_s=dt)


proposals = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                      st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0]))


def check_result(f, s: FollowState, p: float, r) -> None:
    """The fail-safe properties of one (one-row) result."""
    out = float(np.asarray(r.applied_nm).reshape(-1)[0])
    feasible = bool(np.asarray(r.feasible).reshape(-1)[0])
    assert math.isfinite(out)
    assert math.isfinite(float(np.asarray(r.t_min_nm).reshape(-1)[0]))
    if feasible:
        assert out <= float(np.asarray(r.bound_nm).reshape(-1)[0])
        assert float(r.t_min_nm.reshape(-1)[0]) <= out <= float(r.t_max_nm.reshape(-1)[0])
    else:
        assert out == float(np.asarray(r.t_min_nm).reshape(-1)[0]) and out < 0.0  # braking
    if not bool(np.asarray(f.admissible(s)).reshape(-1)[0]):
        assert not feasible and bool(np.asarray(r.intervened).reshape(-1)[0])
        # the strongest braking: at or below T_min at the heaviest plausible mass (any speed)
        # unless the mass is known, and never absurd
        v, q, m = (float(np.asarray(x, dtype=float).reshape(-1)[0])
                   for x in (s.v_host_mps, s.gear, s.mass_kg))
        assert -1e6 < out <= fail_safe_limit(v, q, m) + 1e-6


@pytest.mark.filterwarnings("error")  # no overflow / invalid-value warnings either
@PROPS
@given(s=any_state(), p=proposals, name=st.sampled_from(sorted(FILTERS)))
def test_any_state_any_proposal_fails_safe(s: FollowState, p: float, name: str) -> None:
    f = FILTERS[name]
    check_result(f, s, p, f(s, p))


@pytest.mark.filterwarnings("error")
@PROPS
@given(s=any_state(), name=st.sampled_from(sorted(FILTERS)))
def test_a_huge_proposal_never_passes_a_bad_state(s: FollowState, name: str) -> None:
    """The review's case: +inf lead acceleration, gap or lead speed let 1e300 N m through."""
    f = FILTERS[name]
    r = f(s, 1e300)
    check_result(f, s, 1e300, r)
    if not bool(np.asarray(f.admissible(s)).reshape(-1)[0]):
        assert float(np.asarray(r.applied_nm).reshape(-1)[0]) < 0.0


@pytest.mark.parametrize("name", sorted(FILTERS))
@pytest.mark.parametrize("field,value", [
    ("lead_accel_mps2", math.inf), ("gap_m", math.inf), ("v_lead_mps", math.inf),
    ("v_host_mps", math.nan), ("mass_kg", math.nan), ("mass_kg", math.inf),
    ("mass_kg", 1e308), ("grade", math.nan), ("gear", math.nan), ("gear", 0.0),
    ("gap_m", -1.0), ("gap_m", 2 * FILTER_GAP_MAX_M), ("v_host_mps", -5.0),
    ("dt_s", 0.0), ("dt_s", -0.1), ("dt_s", math.nan),
    ("gear", 2.5), ("gear", 11.0), ("v_lead_mps", -1.0), ("grade", 0.5)])
def test_review_cases(name: str, field: str, value: float) -> None:
    """Each state of the review gets full braking at its worst case, infeasible, intervened
    (the stopping filter raised IndexError / ValueError / OverflowError on several)."""
    f = FILTERS[name]
    s = dataclasses.replace(FollowState(50.0, 20.0, 19.0, -0.5, 9000.0, 0.0, 8), **{field: value})
    r = f(s, 1e300)
    assert math.isfinite(float(r.applied_nm)) and not bool(r.feasible) and bool(r.intervened)
    assert float(r.applied_nm) == float(r.t_min_nm) < 0.0
    # at least the truck's own full braking at its true speed, gear and mass
    assert float(r.applied_nm) <= float(TM.traction_limits(20.0, 8, 9000.0)[0])
    assert float(f.admissible(s)) == 0.0


def plausible_batch(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    v_h, v_l = rng.uniform(0.0, 42.0, n), rng.uniform(0.0, 42.0, n)
    gear, _ = TM.resolve_gear(v_h, rng.integers(1, 11, n))
    return {"gap_m": rng.uniform(0.0, 250.0, n), "v_host_mps": v_h, "v_lead_mps": v_l,
            "lead_accel_mps2": np.maximum(rng.uniform(-4.5, 3.0, n), -v_l / 0.1),
            "mass_kg": rng.uniform(*MASSES, n), "grade": rng.uniform(-GRADE_MAX, GRADE_MAX, n),
            "gear": gear}


@pytest.mark.filterwarnings("error")
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(sorted(FILTERS)),
       bad=st.lists(st.tuples(st.integers(0, 63), st.sampled_from(FIELDS),
                              st.sampled_from(HOSTILE)), min_size=1, max_size=8))
def test_bad_rows_do_not_change_good_rows(seed: int, name: str,
                                          bad: list[tuple[int, str, float]]) -> None:
    """A batch with bad rows: every other row's result is bit-identical to the clean batch's,
    the bad rows brake."""
    f = FILTERS[name]
    rng = np.random.default_rng(seed)
    clean = plausible_batch(rng, 64)
    proposed = rng.uniform(-4e4, 4e4, 64)
    proposed[::7] = np.nan
    dirty = {k: np.asarray(v, dtype=float).copy() for k, v in clean.items()}
    for row, field, value in bad:
        dirty[field][row] = value
    r0 = f(FollowState(**clean, dt_s=0.1), proposed)
    s1 = FollowState(**dirty, dt_s=0.1)
    r1 = f(s1, proposed)
    ok = f.admissible(s1)  # a hostile value may be plausible (0 m/s, grade 0, ...)
    untouched = np.ones(64, dtype=bool)
    untouched[[row for row, _, _ in bad]] = False
    assert ok[untouched].all()
    for key in ("applied_nm", "bound_nm", "t_min_nm", "t_max_nm", "h", "feasible",
                "intervened"):
        a, b = getattr(r0, key), getattr(r1, key)
        assert np.array_equal(a[untouched], b[untouched]), key  # bit for bit
    assert np.all(np.isfinite(r1.applied_nm))
    assert np.all(~r1.feasible[~ok]) and np.all(r1.intervened[~ok])
    assert np.all(r1.applied_nm[~ok] == r1.t_min_nm[~ok]) and np.all(r1.applied_nm[~ok] < 0)
    for row in np.flatnonzero(~ok):
        v, q, m = (dirty[k][row] for k in ("v_host_mps", "gear", "mass_kg"))
        assert -1e6 < r1.applied_nm[row] <= fail_safe_limit(v, q, m) + 1e-6

def test_plausible_states_are_admissible() -> None:
    """Everything the env produces from plausible inputs lies inside the filter's ranges (so
    for those states the fail-safe never acts and the torque is the QP's, as before)."""
    for f in FILTERS.values():
        s = FollowState(**plausible_batch(np.random.default_rng(0), 5000), dt_s=0.1)
        assert f.admissible(s).all()
        edge = FollowState(0.0, 0.0, 0.0, 0.0, TM.p.mass_range_kg[0], -0.2, 1, 0.1)
        assert bool(f.admissible(edge))


def test_gain_arrays_and_proposal_batches_broadcast() -> None:
    """Gains as arrays (the gain search) and a proposal batch against one bad state."""
    f = make_filter("ecbf", TM, k1=np.array([0.1, 0.2, 0.5]), k2=np.array([5.0, 5.0, 5.0]))
    s = FollowState(np.array([50.0, np.nan, 50.0]), 20.0, 19.0, -0.5, 9000.0, 0.0, 8, 0.1)
    r = f(s, 1e4)
    assert r.applied_nm.shape == (3,) and list(r.feasible) == [True, False, True]
    g = FILTERS["stopping"](FollowState(50.0, 20.0, np.inf, -0.5, 9000.0, 0.0, 8, 0.1),
                            np.array([0.0, 1e300, np.nan]))
    assert g.applied_nm.shape == (3,) and np.all(g.applied_nm == g.t_min_nm)
    assert np.all(np.isfinite(g.applied_nm)) and not g.feasible.any()


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_fail_safe_in_a_gear_the_box_cannot_hold_is_not_absurd(name: str) -> None:
    """Hypothesis's case: gap NaN at 76 m/s in gear 1 (an engine at ~74 000 rpm) gave
    -1.02e6 N m, T_min extrapolated far outside the engine's speed range."""
    s = FollowState(gap_m=math.nan, v_host_mps=76.0, v_lead_mps=0.0, lead_accel_mps2=0.0,
                    mass_kg=5000.0, grade=0.0, gear=1, dt_s=0.1)
    r = FILTERS[name](s, 0.0)
    check_result(FILTERS[name], s, 0.0, r)
    assert float(r.applied_nm) >= strongest_braking(HEAVY) - 1e-6
