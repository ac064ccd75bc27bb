"""The paper's Algorithm 1 (SPEC 5): the virtual double integrator eta = [h, h'] under the
ECBF's boundary feedback mu = -k1 h - k2 h', saturated at eq. (11)'s bounds and held over dt,
advanced with the exact discretisation; the ECBF's admissible starts; and the test that makes
its verdict one about all time, not only [0, t_inf].

The paper asks for h > 0 "at infinity" from a finite run. Here a start is safe when h >= 0 on
[0, t_inf] and the state at t_inf is *settled*: the recursion's unsaturated closed loop decays
(two distinct real eigenvalues in (0, 1)) and the exact continuation of h and mu from there,
sums of two geometric sequences, keeps h >= 0 and mu inside [mu_Tmax_xrm, mu_Tmin_xrm] for ever,
so it never saturates again. A start not settled at t_inf is undecided and not certified (a run
certified over 60 s used to fail over 600 s)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import expm

from safeacc.constants import DT_SIM_S
from safeacc.errors import ConfigError
from safeacc.safety.certificate import ALG1_SAMPLE_BUDGET, T_INF_MAX_S, check_duration, check_work

REPEATED_ROOT_RTOL = 1e-6  # roots closer than this (relative) use the repeated-root formula


def double_integrator_zoh(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{F dt}, int_0^dt e^{F tau} dtau G) for F = [[0, 1], [0, 0]], G = [0, 1]."""
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0  # F
    aug[1, 2] = 1.0  # G
    e = expm(aug * dt)
    return e[:2, :2], e[:2, 2]


@dataclass
class Alg1Result:
    """Rollouts of Algorithm 1 (arrays broadcast over gains and initial states, time last)."""

    t_s: np.ndarray
    h_m: np.ndarray
    h_dot_mps: np.ndarray
    mu_mps2: np.ndarray

    @property
    def min_h_m(self) -> np.ndarray:
        """Minimum of h over the rollout [m]."""
        return self.h_m.min(axis=-1)

    @property
    def h_final_m(self) -> np.ndarray:
        """h at t_inf (the paper's criterion: positive at infinity) [m]."""
        return self.h_m[..., -1]


def algorithm1(k1: Any, k2: Any, h0: Any, h_dot0: Any, mu_tmax_xrm: float,
               mu_tmin_xrm: float, dt: float = DT_SIM_S, t_inf: float = 60.0) -> Alg1Result:
    """The paper's Algorithm 1, batched: saturate mu, advance the exact ZOH step, mu = -K eta.

    mu starts at -K eta0 (mu_0); h and h' are recorded from t = 0 to t_inf."""
    if not mu_tmax_xrm <= mu_tmin_xrm:
        raise ConfigError(f"need mu_Tmax_xrm <= mu_Tmin_xrm, got {mu_tmax_xrm} > {mu_tmin_xrm}")
    if not (dt > 0 and t_inf >= dt):  # t_inf < dt simulated nothing and certified anything
        raise ConfigError(f"need dt > 0 and t_inf >= dt, got dt {dt:g} s, t_inf {t_inf:g} s")
    check_duration(t_inf, T_INF_MAX_S, "t_inf")
    k1, k2, h, hd = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (k1, k2, h0, h_dot0)))
    phi, gam = double_integrator_zoh(dt)
    n = int(math.ceil(t_inf / dt - 1e-9))
    check_work(float(h.size) * (n + 1), ALG1_SAMPLE_BUDGET, "Algorithm 1 samples (gains x "
               "grid points x time steps)", "a coarser grid, a longer dt or a shorter t_inf")
    hs, hds, mus = [h.copy()], [hd.copy()], []
    mu = -k1 * h - k2 * hd  # mu_0
    for _ in range(n):
        mu = np.clip(mu, mu_tmax_xrm, mu_tmin_xrm)  # the paper's if / elif saturation
        h, hd = (phi[0, 0] * h + phi[0, 1] * hd + gam[0] * mu,
                 phi[1, 0] * h + phi[1, 1] * hd + gam[1] * mu)
        mus.append(mu)
        hs.append(h)
        hds.append(hd)
        mu = -k1 * h - k2 * hd
    mus.append(np.clip(mu, mu_tmax_xrm, mu_tmin_xrm))
    return Alg1Result(np.arange(n + 1) * dt, np.stack(hs, -1), np.stack(hds, -1),
                      np.stack(mus, -1))


def safe_for_all_time(result: Alg1Result, k1: Any, k2: Any, mu_tmax_xrm: float,
                      mu_tmin_xrm: float, dt: float = DT_SIM_S, tol: float = 1e-9
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(safe, settled): h >= -tol up to t_inf and settled there (`settled`), per start."""
    done = settled(k1, k2, result.h_final_m, result.h_dot_mps[..., -1], mu_tmax_xrm,
                   mu_tmin_xrm, dt)
    return (result.min_h_m >= -tol) & done, done


def ecbf_fast_root(k1: Any, k2: Any) -> np.ndarray:
    """p = (k2 + sqrt(k2^2 - 4 k1)) / 2, the magnitude of the faster real root of
    s^2 + k2 s + k1, NaN where the roots are complex: the slope of the ECBF's admissible cone."""
    k1, k2 = np.broadcast_arrays(np.asarray(k1, dtype=float), np.asarray(k2, dtype=float))
    disc = k2**2 - 4.0 * k1
    return np.where(disc >= 0, 0.5 * (k2 + np.sqrt(np.maximum(disc, 0.0))), np.nan)


def ecbf_admissible(k1: Any, k2: Any, h0: Any, h_dot0: Any) -> np.ndarray:
    """Initial states the certificate tests: h0 >= 0 and h0' + p h0 >= 0 (p the faster real
    root of s^2 + k2 s + k1), where the ECBF guarantee starts. With complex roots it covers no
    start, and all of h0 >= 0 are tested (a stricter set, so such gains never pass by an
    empty one)."""
    k1, k2, h0, h_dot0 = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                               for x in (k1, k2, h0, h_dot0)))
    p_fast = ecbf_fast_root(k1, k2)
    cascade = np.isnan(p_fast) | (h_dot0 + p_fast * h0 >= -1e-12)
    return (h0 >= 0) & cascade


def _extremes(a: np.ndarray, pa: np.ndarray, b: np.ndarray, pb: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """(inf, sup) over t >= 0 of f(t) = a e^{-pa t} + b e^{-pb t} (pa, pb > 0), the limit 0
    included: f(0), 0 and the one interior stationary point where there is one."""
    f0 = a + b
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # f'(t) = 0 <=> e^{(pb - pa) t} = -(pb b) / (pa a)
        r = -(pb * b) / (pa * a)
        t = np.log(r) / (pb - pa)
        ok = (a != 0) & (r > 0) & np.isfinite(t) & (t > 0)
        ft = np.where(ok, a * np.exp(-pa * np.where(ok, t, 0.0))
                      + b * np.exp(-pb * np.where(ok, t, 0.0)), 0.0)
    return np.minimum(np.minimum(f0, 0.0), ft), np.maximum(np.maximum(f0, 0.0), ft)


def settled(k1: Any, k2: Any, h: Any, h_dot: Any, mu_tmax_xrm: float, mu_tmin_xrm: float,
            dt: float = DT_SIM_S, tol: float = 1e-9) -> np.ndarray:
    """Whether from (h, h') Algorithm 1's own recursion never saturates again and keeps h >= 0
    for ever: the unsaturated closed loop eta(k+1) = (e^{F dt} - Gamma K) eta(k) has two
    distinct real eigenvalues in (0, 1), so h_k and mu_k = -K eta_k are sums of two decaying
    geometric sequences; their continuous extensions a e^{-p1 t} + b e^{-p2 t} (t = k dt)
    bound them, and their exact extremes over t >= 0 must keep h >= 0 and mu inside
    [mu_Tmax_xrm, mu_Tmin_xrm]. Sound, slightly conservative between samples; complex,
    negative, repeated or unstable eigenvalues settle only at the rest state."""
    k1, k2, h, hd = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (k1, k2, h, h_dot)))
    phi, gam = double_integrator_zoh(dt)
    a = np.empty(k1.shape + (2, 2))
    a[..., 0, 0] = phi[0, 0] - gam[0] * k1
    a[..., 0, 1] = phi[0, 1] - gam[0] * k2
    a[..., 1, 0] = phi[1, 0] - gam[1] * k1
    a[..., 1, 1] = phi[1, 1] - gam[1] * k2
    lam, vec = np.linalg.eig(a)
    real = np.all(np.abs(np.imag(lam)) <= 1e-12, axis=-1)
    lam, vec = np.real(lam), np.real(vec)
    l1, l2 = lam[..., 0], lam[..., 1]
    ok = real & (l1 > 0) & (l1 < 1) & (l2 > 0) & (l2 < 1) \
        & (np.abs(l1 - l2) > REPEATED_ROOT_RTOL * np.maximum(l1, l2))
    vec = np.where(ok[..., None, None], vec, np.eye(2))  # a solvable basis where not used
    eta = np.stack([h, hd], axis=-1)[..., None]
    c = np.linalg.solve(vec, eta)[..., 0]  # eta = c1 v1 + c2 v2
    coef_h = c * vec[..., 0, :]  # h_k = sum_i coef_h_i lambda_i^k
    coef_mu = -c * (k1[..., None] * vec[..., 0, :] + k2[..., None] * vec[..., 1, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        p1 = -np.log(np.where(ok, l1, 0.5)) / dt
        p2 = -np.log(np.where(ok, l2, 0.5)) / dt
    h_lo, _ = _extremes(coef_h[..., 0], p1, coef_h[..., 1], p2)
    mu_lo, mu_hi = _extremes(coef_mu[..., 0], p1, coef_mu[..., 1], p2)
    in_bounds = (h_lo >= -tol) & (mu_lo >= mu_tmax_xrm - tol) & (mu_hi <= mu_tmin_xrm + tol)
    # exactly at rest (a tolerance would be unsound: an unstable loop grows from 1e-146)
    rest = (h == 0.0) & (hd == 0.0) & (mu_tmax_xrm <= 0.0) & (0.0 <= mu_tmin_xrm)
    return (ok & in_bounds) | rest
