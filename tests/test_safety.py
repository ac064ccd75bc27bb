"""Safety filters: the closed-form QP against a generic solver, barrier properties (hypothesis),
the stopping distance against simulated braking, and the Gymnasium wrapper on TruckACCEnv."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from safeacc.constants import GRADE_MAX
from safeacc.envs.acc import TruckACCEnv
from safeacc.errors import ConfigError
from safeacc.metrics import EpisodeMetrics
from safeacc.safety import (
    ECBFFilter,
    FollowState,
    SafetyFilter,
    StoppingFilter,
    make_filter,
    solve_qp,
)
from safeacc.truck import TruckModel

TM = TruckModel()
MASSES = TM.p.plausible_mass_kg  # every mass the env accepts (the preset's range +-20 %)
FILTERS = {"ecbf": ECBFFilter(TM), "ecbf-bare": ECBFFilter(TM, step_guard=False),
           "stopping": StoppingFilter(TM)}
PROPS = settings(max_examples=250, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])


def random_states(rng: np.random.Generator, n: int) -> FollowState:
    """Random follow states over the whole operating range, a fifth of them near standstill."""
    v_h = rng.uniform(0.0, 42.0, n)
    v_l = rng.uniform(0.0, 42.0, n)
    slow = rng.random(n) < 0.2
    v_h[slow] = rng.uniform(0.0, 2.5, slow.sum())
    v_l[slow] = rng.uniform(0.0, 2.5, slow.sum())
    a_l = np.maximum(rng.uniform(-4.5, 3.0, n), -v_l / 0.1)  # a trace never goes negative
    gear, _ = TM.resolve_gear(v_h, rng.integers(1, 11, n))
    return FollowState(rng.uniform(0.0, 200.0, n), v_h, v_l, a_l, rng.uniform(*MASSES, n),
                       rng.uniform(-GRADE_MAX, GRADE_MAX, n), gear, 0.1)


def one_step(state: FollowState, torque: np.ndarray) -> FollowState:
    """The env's physics step (semi-implicit Euler, lead at constant a_l over dt)."""
    dt = state.dt_s
    v1, dx, _ = TM.step(state.v_host_mps, state.gear, state.mass_kg, state.grade, torque, dt)
    v_l = np.asarray(state.v_lead_mps, dtype=float)
    a_l = np.asarray(state.lead_accel_mps2, dtype=float)
    v_l1 = np.maximum(v_l + a_l * dt, 0.0)
    z1 = np.asarray(state.gap_m) + 0.5 * (v_l + v_l1) * dt - dx
    g1, _ = TM.resolve_gear(v1, state.gear)
    return FollowState(z1, v1, v_l1, a_l, state.mass_kg, state.grade, g1, dt)


def ecbf_constraint(f: ECBFFilter, s: FollowState, torque: np.ndarray) -> np.ndarray:
    """mu(T) + k1 h + k2 h' (>= 0 means the paper's ECBF condition holds)."""
    h = np.asarray(s.gap_m) - f.z0
    h_dot = np.asarray(s.v_lead_mps) - np.asarray(s.v_host_mps)
    return f.mu(s, torque) + f.k1 * h + f.k2 * h_dot


def stopping_constraints(f: StoppingFilter, s: FollowState, torque: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(h_s(k+1) - (1 - alpha dt) h_s(k), z(k+1) - z0 - margin): both >= 0 when safe."""
    s1 = one_step(s, torque)
    gamma = f.alpha * s.dt_s
    return (f.barrier(s1) - (1.0 - gamma) * f.barrier(s),
            np.asarray(s1.gap_m) - f.z0 - f.margin)


# ---------------------------------------------------------------- closed form = generic QP
def _slsqp_block(proposed: np.ndarray, lo: np.ndarray, hi: np.ndarray, cons: list
                 ) -> np.ndarray:
    """Generic solver: min 0.5 ||T - T_a||^2 s.t. c(T) >= 0 for every c in `cons` (vector
    functions of the block's torques), lo <= T <= hi, all states of the block as one SLSQP
    problem. The states are independent, so each Jacobian is diagonal (one forward
    difference); SLSQP is restarted from another point if its line search gives up."""
    scale = 1e4
    # each condition in units of x = T / scale (unit slope): SLSQP wants them well scaled
    norms = [np.maximum(np.abs(c(lo + 1.0) - c(lo)) * scale, 1e-9) for c in cons]

    def fun(c, k):
        return lambda x: c(x * scale) / k

    def jac(c, k):
        return lambda x: np.diag((c(x * scale + 1.0) - c(x * scale)) * scale / k)

    constraints = [{"type": "ineq", "fun": fun(c, k), "jac": jac(c, k)}
                   for c, k in zip(cons, norms, strict=True)]
    target = proposed / scale
    for x0 in (0.5 * (lo + hi) / scale, lo / scale + 1e-4):
        res = minimize(lambda x: 0.5 * np.sum((x - target) ** 2), x0, jac=lambda x: x - target,
                       method="SLSQP", bounds=list(zip(lo / scale, hi / scale, strict=True)),
                       constraints=constraints, options={"ftol": 1e-12, "maxiter": 500})
        if res.success:
            return res.x * scale
    raise AssertionError(f"SLSQP failed: {res.message}")


def _subset(s: FollowState, i: np.ndarray) -> FollowState:
    return FollowState(*(np.asarray(x)[i] for x in (s.gap_m, s.v_host_mps, s.v_lead_mps,
                                                     s.lead_accel_mps2, s.mass_kg, s.grade,
                                                     s.gear)), dt_s=s.dt_s)


def _original_constraints(f, s: FollowState) -> list:
    """The filter's conditions in their original form, as functions of T (>= 0 safe)."""
    if isinstance(f, StoppingFilter):
        return [lambda T: stopping_constraints(f, s, T)[0],
                lambda T: stopping_constraints(f, s, T)[1]]
    out = [lambda T: ecbf_constraint(f, s, T)]
    if f.step_guard:
        out.append(lambda T: np.asarray(one_step(s, T).gap_m) - f.z0 - f.margin)
    return out


@pytest.mark.parametrize("name", ["ecbf", "ecbf-bare", "stopping"])
def test_closed_form_equals_generic_qp(name: str) -> None:
    """The clip against SLSQP on the barrier condition in its original form (the ECBF
    inequality on mu; the one-step guard and the stopping barrier through the plant's own
    TruckModel.step), on thousands of random states and proposals."""
    f = FILTERS[name]
    rng = np.random.default_rng(7)
    n, block = (2500, 60) if name != "stopping" else (1200, 100)
    s = random_states(rng, n)
    proposed = rng.uniform(-3e4, 3e4, n)
    r = f(s, proposed)
    feas = np.asarray(r.feasible)
    assert 0.05 < feas.mean() < 1.0  # both cases are exercised
    assert np.all(r.applied_nm[~feas] == r.t_min_nm[~feas])
    # infeasible: not even full braking satisfies the condition (it is decreasing in T)
    worst = np.min([c(r.t_min_nm) for c in _original_constraints(f, s)], axis=0)
    assert np.all(worst[~feas] < 1e-6)
    # SLSQP needs the condition smooth in T: drop states whose next speed could hit the
    # plant's v >= 0 clamp (the condition is flat there) when the plant step is involved
    v1_min, _, _ = TM.step(s.v_host_mps, s.gear, s.mass_kg, s.grade, r.t_min_nm, 0.1)
    keep = feas if name == "ecbf-bare" else feas & (v1_min > 0.05)
    idx = np.flatnonzero(keep)
    assert len(idx) > 300
    for k in range(0, len(idx), block):
        i = idx[k:k + block]
        t_qp = _slsqp_split(f, s, proposed, r, i)
        np.testing.assert_allclose(r.applied_nm[i], t_qp, atol=0.5, rtol=0)


def _slsqp_split(f, s: FollowState, proposed: np.ndarray, r, i: np.ndarray) -> np.ndarray:
    """SLSQP on the states i as one problem; where its line search gives up (it does on some
    blocks of steep-grade states, depending on the block), on each half, down to one state."""
    try:
        return _slsqp_block(proposed[i], r.t_min_nm[i], r.t_max_nm[i],
                            _original_constraints(f, _subset(s, i)))
    except AssertionError:
        if len(i) == 1:
            raise
        half = len(i) // 2
        return np.concatenate([_slsqp_split(f, s, proposed, r, i[:half]),
                               _slsqp_split(f, s, proposed, r, i[half:])])


def test_ecbf_bound_is_the_constraint() -> None:
    """The ECBF's torque bound is exactly where mu(T) = -k1 h - k2 h' (paper eq. 16)."""
    f = FILTERS["ecbf-bare"]
    s = random_states(np.random.default_rng(3), 2000)
    b, _, _ = f.torque_bound(s)
    np.testing.assert_allclose(ecbf_constraint(f, s, b), 0.0, atol=1e-9)
    assert np.all(ecbf_constraint(f, s, b + 1.0) < 0)


def test_solve_qp_cases() -> None:
    lo, hi = np.array(-100.0), np.array(50.0)
    assert solve_qp(10.0, 20.0, lo, hi) == 10.0  # inside: untouched
    assert solve_qp(40.0, 20.0, lo, hi) == 20.0  # clipped to the bound
    assert solve_qp(90.0, 80.0, lo, hi) == 50.0  # then to T_max
    assert solve_qp(-500.0, 80.0, lo, hi) == -100.0  # and T_min
    assert solve_qp(0.0, -200.0, lo, hi) == -100.0  # infeasible: full braking
    assert solve_qp(np.nan, 20.0, lo, hi) == -100.0
    assert solve_qp(np.inf, 20.0, lo, hi) == 20.0
    assert solve_qp(-np.inf, 20.0, lo, hi) == -100.0
    assert solve_qp(0.0, np.nan, lo, hi) == -100.0


# ---------------------------------------------------------------- hypothesis properties
speeds = st.floats(0.0, 45.0)
# every grade the env accepts, the flat-ish roads of the scenarios more often
grades = st.one_of(st.floats(-0.06, 0.06), st.floats(-GRADE_MAX, GRADE_MAX))
proposal = st.one_of(st.floats(-1e5, 1e5), st.sampled_from([np.nan, np.inf, -np.inf]))


@st.composite
def follow_states(draw: st.DrawFn) -> FollowState:
    v_h, v_l = draw(speeds), draw(speeds)
    if draw(st.booleans()):
        v_h, v_l = v_h / 20.0, v_l / 20.0  # near standstill, where the clutch slips
    a_l = max(draw(st.floats(-4.5, 3.0)), -v_l / 0.1)
    gear, _ = TM.resolve_gear(v_h, draw(st.integers(1, 10)))
    return FollowState(draw(st.floats(0.0, 250.0)), v_h, v_l, a_l, draw(st.floats(*MASSES)),
                       draw(grades), int(gear), 0.1)


@PROPS
@given(s=follow_states(), p=proposal, name=st.sampled_from(sorted(FILTERS)))
def test_output_in_limits_and_finite(s: FollowState, p: float, name: str) -> None:
    f = FILTERS[name]
    r = f(s, p)
    assert math.isfinite(float(r.applied_nm))
    assert float(r.t_min_nm) <= float(r.applied_nm) <= float(r.t_max_nm)
    if not math.isfinite(p):
        assert bool(r.intervened)
    # a one-row batch (what the scalar env passes) gives the same answer
    row = FollowState(*(np.array([x]) for x in (s.gap_m, s.v_host_mps, s.v_lead_mps,
                                                s.lead_accel_mps2, s.mass_kg, s.grade, s.gear)),
                      dt_s=s.dt_s)
    q = f(row, np.array([p]))
    assert float(q.applied_nm[0]) == float(r.applied_nm)
    assert bool(q.feasible[0]) == bool(r.feasible) and bool(q.intervened[0]) == bool(r.intervened)


@PROPS
@given(s=follow_states(), p=proposal, name=st.sampled_from(sorted(FILTERS)))
def test_constraint_when_feasible_tmin_when_not(s: FollowState, p: float, name: str) -> None:
    f = FILTERS[name]
    r = f(s, p)
    out = float(r.applied_nm)
    if not bool(r.feasible):
        assert out == float(r.t_min_nm)
        return
    if isinstance(f, ECBFFilter):
        assert float(ecbf_constraint(f, s, out)) >= -1e-9
        if f.step_guard:
            assert float(one_step(s, np.asarray(out)).gap_m) >= f.z0 + f.margin - 1e-9
    else:
        c1, c2 = stopping_constraints(f, s, np.asarray(out))
        assert float(c1) >= -1e-8 and float(c2) >= -1e-9
    if math.isfinite(p) and not bool(r.intervened):
        assert out == pytest.approx(min(max(p, float(r.t_min_nm)), float(r.t_max_nm)))


@PROPS
@given(s=follow_states(), p=proposal)
def test_stopping_set_is_forward_invariant(s: FollowState, p: float) -> None:
    """From h_s >= 0 (and z >= z0 + margin) the filter is feasible, and whatever it applies
    keeps h_s >= 0 and the gap above z0 after the plant's step."""
    f = FILTERS["stopping"]
    h = float(f.barrier(s))
    if h < 0 or float(s.gap_m) < f.z0 + f.margin:
        return
    r = f(s, p)
    assert bool(r.feasible)
    s1 = one_step(s, np.asarray(r.applied_nm))
    assert float(f.barrier(s1)) >= -1e-8
    assert float(s1.gap_m) >= f.z0


def test_stopping_set_is_forward_invariant_at_its_edge() -> None:
    """The hypothesis test above rarely starts near h_s = 0 (a review: one example in 127
    had h < 10 m, and the bound was never active, so letting h_s fall 3 m a step passed it).
    Here every start is within 1 m of the barrier's edge and most push at full throttle."""
    f = FILTERS["stopping"]
    rng = np.random.default_rng(11)
    s = random_states(rng, 4000)
    h = np.asarray(f.barrier(s))
    gap = np.asarray(s.gap_m) - h + rng.uniform(0.0, 1.0, h.shape)  # h_s in [0, 1] m
    ok = gap >= f.z0 + f.margin
    s = _subset(FollowState(gap, *(np.asarray(x) for x in (
        s.v_host_mps, s.v_lead_mps, s.lead_accel_mps2, s.mass_kg, s.grade, s.gear)),
        dt_s=s.dt_s), np.flatnonzero(ok))
    n = len(np.asarray(s.gap_m))
    assert n > 2000
    proposed = np.where(rng.random(n) < 0.7, 1e5, rng.uniform(-3e4, 3e4, n))
    r = f(s, proposed)
    assert np.all(r.feasible)
    s1 = one_step(s, np.asarray(r.applied_nm))
    assert np.all(np.asarray(f.barrier(s1)) >= -1e-8)
    assert np.all(np.asarray(s1.gap_m) >= f.z0)
    active = np.asarray(r.applied_nm) < np.minimum(proposed, r.t_max_nm) - 1.0
    assert active.mean() > 0.3  # the bound does the work, not the truck's own limits


def test_ecbf_feasible_when_lead_does_not_outbrake() -> None:
    """Infeasibility of the ECBF needs states the truck cannot hold: at rest with a gap, it
    is always feasible (the fix for no T_min-only deadlock at standstill)."""
    f = FILTERS["ecbf"]
    s = FollowState(np.linspace(5.1, 100, 50), 0.0, 0.0, 0.0, 9000.0, 0.0, 1)
    assert np.all(f(s, 1e4).feasible)


# ---------------------------------------------------------------- stopping distance
@pytest.mark.parametrize("mass,grade", [(5000.0, 0.0), (10000.0, -0.05), (7300.0, 0.03),
                                        (12000.0, -0.1), (9000.0, -0.15), (4000.0, -0.2),
                                        (12000.0, -0.2), (8000.0, 0.2)])
def test_stopping_distance_bounds_simulated_braking(mass: float, grade: float) -> None:
    """D_h(v) >= the distance the plant needs at T_min, whatever gear the agent asks for."""
    f = FILTERS["stopping"]
    v0 = np.array([2.0, 5.0, 10.0, 20.0, 30.0, 40.0])
    req = np.arange(1, 11)[:, None]  # every gear request, held while braking
    v, dist = np.broadcast_to(v0, (10, 6)).copy(), np.zeros((10, 6))
    gear = np.broadcast_to(req, (10, 6))
    for _ in range(400):
        gear, _ = TM.resolve_gear(v, gear)
        t_min, _ = TM.traction_limits(v, gear, mass)
        v, dx, _ = TM.step(v, gear, mass, grade, t_min, 0.1)
        dist += dx
    assert np.all(v == 0.0)
    d = f.stopping_distance(v0, mass, grade)
    assert np.all(d >= dist), (d, dist)
    assert np.all(d <= dist.max(axis=0) * 1.6 + 3.0)  # and not absurdly conservative
    assert np.all(np.diff(f.stopping_distance(np.linspace(0, 45, 200), mass, grade)) > 0)


def test_barrier_options_and_errors() -> None:
    with pytest.raises(ConfigError):
        make_filter("nope")
    with pytest.raises(ConfigError):
        ECBFFilter(TM, k1=-1.0)
    with pytest.raises(ConfigError):
        make_filter("ecbf", TM, alpha=2.0)
    with pytest.raises(ConfigError):
        StoppingFilter(TM, alpha=0.0)
    # each non-finite setting is named itself (not the first check's alpha)
    for kw, name in (({"alpha": np.inf}, "alpha"), ({"lead_decel_mps2": np.nan}, "lead_decel"),
                     ({"margin_m": np.nan}, "margin")):
        with pytest.raises(ConfigError, match=f"stopping barrier: {name} .* got (inf|nan)"):
            StoppingFilter(TM, **kw)
    f = make_filter("stopping", TM, alpha=2.0, lead_decel_mps2=6.0)
    assert isinstance(f, StoppingFilter) and f.alpha == 2.0 and f.b_l == 6.0
    # gains as arrays: one call serves a gain grid
    g = ECBFFilter(TM, k1=np.array([0.1, 0.2]), k2=np.array([5.0, 5.0]))
    b, _, _ = g.torque_bound(FollowState(20.0, 10.0, 10.0, 0.0, 9000.0, 0.0, 6))
    assert b.shape == (2,) and b[1] > b[0]


def test_batched_many_masses_matches_one_by_one() -> None:
    f = FILTERS["stopping"]
    s = random_states(np.random.default_rng(5), 400)
    p = np.random.default_rng(6).uniform(-3e4, 3e4, 400)
    r = f(s, p)
    for i in range(0, 400, 37):
        si = FollowState(*(float(np.asarray(x)[i]) for x in (
            s.gap_m, s.v_host_mps, s.v_lead_mps, s.lead_accel_mps2, s.mass_kg, s.grade)),
            gear=int(s.gear[i]), dt_s=0.1)
        assert float(f(si, p[i]).applied_nm) == pytest.approx(r.applied_nm[i], abs=1e-6)


# ---------------------------------------------------------------- the wrapper on the env
def _env(**kw: object) -> TruckACCEnv:
    return TruckACCEnv("highway-eval", cycle="artemis_urban", mass_kg=10000.0,
                       initial_gap_m=8.0, v_set_mps=15.0, action_map="fixed", **kw)


@pytest.mark.parametrize("barrier", ["ecbf", "stopping"])
def test_wrapper_reports_info_safety(barrier: str) -> None:
    env = SafetyFilter(_env(), barrier=barrier)
    assert env.unwrapped.torque_filter is not None
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    metrics = EpisodeMetrics(truck=env.unwrapped.truck)
    total_int = 0
    for _ in range(200):
        a = np.array([1.0, rng.uniform(-1, 1)], dtype=np.float32)  # full throttle
        _, r, term, trunc, info = env.step(a)
        metrics.update(info, r)
        saf = info["safety"]
        for key in ("proposed_torque_nm", "applied_torque_nm", "intervened", "interventions",
                    "infeasible", "h", "bound_nm", "feasible", "applied_action",
                    "physics_steps", "barrier"):
            assert key in saf
        assert saf["physics_steps"] == info["sim_steps"] == len(env.records)
        assert saf["intervened"] == (saf["interventions"] > 0)
        assert saf["applied_torque_nm"] == pytest.approx(info["traction_torque_nm"])
        assert saf["applied_action"] == pytest.approx(
            float(env.unwrapped.torque_to_action(saf["applied_torque_nm"])))
        assert info["violations"] == 0
        total_int += saf["interventions"]
        if term or trunc:
            break
    assert total_int > 0 and metrics.interventions == total_int


def test_wrapper_nan_actions_and_the_filter_keyword() -> None:
    env = SafetyFilter(_env())
    env.reset(seed=1)
    same = _env(filter="ecbf")  # the filter as an env setting: the same steps
    same.reset(seed=1)
    for a in ([np.nan, 0.0], [np.inf, 0.0], [-np.inf, np.nan], [0.3, 0.0]):
        _, r, _, _, info = env.step(np.array(a, dtype=np.float32))
        _, r2, _, _, info2 = same.step(np.array(a, dtype=np.float32))
        saf = info["safety"]
        assert math.isfinite(saf["applied_torque_nm"])
        assert r == r2 and str(saf) == str(info2["safety"])  # str: NaN proposals compare
        if not math.isfinite(a[0]):
            assert saf["intervened"] and saf["interventions"] == saf["physics_steps"]
    with pytest.raises(ConfigError):
        _env(filter="nonsense")


def test_wrapper_no_intervention_when_far() -> None:
    env = SafetyFilter(TruckACCEnv("highway-eval", cycle="hwfet", mass_kg=9000.0,
                                   initial_gap_m=1500.0, v_set_mps=25.0))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.2, 0.0], dtype=np.float32))
    saf = info["safety"]
    assert not saf["intervened"] and saf["interventions"] == 0 and saf["feasible"]
    assert saf["applied_torque_nm"] == pytest.approx(saf["proposed_torque_nm"])


@pytest.mark.parametrize("barrier", ["ecbf", "stopping"])
def test_vector_wrapper_matches_scalar(barrier: str) -> None:
    from safeacc.envs.vector import TruckACCVecEnv
    from safeacc.safety import SafetyFilterVec

    kw = dict(cycle="artemis_urban", mass_kg=10000.0, initial_gap_m=8.0, v_set_mps=15.0)
    vec = SafetyFilterVec(TruckACCVecEnv(3, "highway-eval", **kw), barrier=barrier)
    vec.reset(seed=0)
    one = SafetyFilter(TruckACCEnv("highway-eval", **kw), barrier=barrier)
    one.reset(seed=0)
    rng = np.random.default_rng(2)
    for _ in range(40):
        a = np.array([1.0, rng.uniform(-1, 1)], dtype=np.float32)
        _, _, _, _, iv = vec.step(np.tile(a, (3, 1)))
        _, _, _, _, i1 = one.step(a)
        sv, s1 = iv["safety"], i1["safety"]
        np.testing.assert_allclose(sv["applied_torque_nm"], s1["applied_torque_nm"], atol=1e-6)
        assert np.all(sv["interventions"] == s1["interventions"])
        np.testing.assert_allclose(sv["applied_action"][0], s1["applied_action"], atol=1e-6)
        assert np.all(sv["h"] == pytest.approx(s1["h"], abs=1e-9))
