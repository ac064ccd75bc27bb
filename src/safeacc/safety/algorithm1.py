"""The paper's Algorithm 1 (SPEC 5): the virtual double integrator eta = [h, h'] under the
ECBF's boundary feedback mu = -k1 h - k2 h', saturated at eq. (11)'s bounds and held over dt,
advanced with the exact discretisation; the ECBF's admissible starts; and the test that makes
its verdict one about all time, not only [0, t_inf].

The paper asks for h > 0 "at infinity" from a finite run. Here a start is safe when h >= 0 on
[0, t_inf] and the state at t_inf is *settled*: inside the cone h >= 0, h' + p h >= 0 (p the
faster real root of s^2 + k2 s + k1), where the unsaturated linear dynamics keep h >= 0 for
ever, and with mu along that exact continuation never leaving [mu_Tmax_xrm, mu_Tmin_xrm], so
the dynamics stay unsaturated. A start still saturated at t_inf is undecided and not certified
(a run certified over 60 s used to fail over 600 s)."""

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


def ecbf_admissible(k1: Any, k2: Any, h0: Any, h_dot0: Any) -> np.ndarray:
    """Initial states the certificate tests: h0 >= 0 and h0' + p h0 >= 0 (p the faster real
    root of s^2 + k2 s + k1), where the ECBF guarantee starts. With complex roots it covers no
    start, and all of h0 >= 0 are tested (a stricter set, so such gains never pass by an
    empty one)."""
    k1, k2, h0, h_dot0 = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                               for x in (k1, k2, h0, h_dot0)))
    disc = k2**2 - 4.0 * k1
    real = disc >= 0
    p_fast = 0.5 * (k2 + np.sqrt(np.maximum(disc, 0.0)))
    cascade = ~real | (h_dot0 + p_fast * h0 >= -1e-12)
    return (h0 >= 0) & cascade


def _extremes(a: np.ndarray, pa: np.ndarray, b: np.ndarray, pb: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """(inf, sup) over t >= 0 of f(t) = a e^{-pa t} + b e^{-pb t} (pa, pb > 0), the limit 0
    included: f(0), 0 and the one interior stationary point where there is one."""
    f0 = a + b
    with np.errstate(divide="ignore", invalid="ignore"):
        # f'(t) = 0 <=> e^{(pb - pa) t} = -(pb b) / (pa a)
        r = -(pb * b) / (pa * a)
        t = np.log(r) / (pb - pa)
        ok = (a != 0) & (r > 0) & np.isfinite(t) & (t > 0)
        ft = np.where(ok, a * np.exp(-pa * np.where(ok, t, 0.0))
                      + b * np.exp(-pb * np.where(ok, t, 0.0)), 0.0)
    return np.minimum(np.minimum(f0, 0.0), ft), np.maximum(np.maximum(f0, 0.0), ft)


def settled(k1: Any, k2: Any, h: Any, h_dot: Any, mu_tmax_xrm: float, mu_tmin_xrm: float,
            tol: float = 1e-9) -> np.ndarray:
    """Whether from (h, h') the unsaturated closed loop h'' = -k1 h - k2 h' keeps h >= 0 for
    ever and its mu never leaves [mu_Tmax_xrm, mu_Tmin_xrm] (so it is the true continuation of
    Algorithm 1): real roots p1 >= p2 > 0, the state in the cone h >= 0, h' + p1 h >= 0, and
    the exact extremes of mu(t) over t >= 0 inside the bounds. Complex roots: only the rest
    state settles (h oscillates through 0 otherwise)."""
    k1, k2, h, hd = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (k1, k2, h, h_dot)))
    disc = k2**2 - 4.0 * k1
    sq = np.sqrt(np.maximum(disc, 0.0))
    p1, p2 = 0.5 * (k2 + sq), 0.5 * (k2 - sq)
    real = (disc >= 0) & (p2 > 0)
    cone = (h >= -tol) & (hd + p1 * h >= -tol)
    repeated = (p1 - p2) <= REPEATED_ROOT_RTOL * p1
    with np.errstate(divide="ignore", invalid="ignore"):
        # distinct roots: w1 = h' + p1 h ~ e^{-p2 t}, w2 = h' + p2 h ~ e^{-p1 t} and
        # mu = h'' = (p2^2 w1 e^{-p2 t} - p1^2 w2 e^{-p1 t}) / (p1 - p2)
        w1, w2 = hd + p1 * h, hd + p2 * h
        d = np.where(repeated, 1.0, p1 - p2)
        lo_d, hi_d = _extremes(p2**2 * w1 / d, p2, -(p1**2) * w2 / d, p1)
    # repeated root p: h = (h0 + w t) e^{-pt}, w = h0' + p h0, mu = (a + b t) e^{-pt} with
    # a = p^2 h0 - 2 p w, b = p^2 w; its stationary point is t* = 1/p - a/b
    p = np.where(p1 > 0, p1, 1.0)
    w = hd + p * h
    a, b = p**2 * h - 2.0 * p * w, p**2 * w
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = np.where(b != 0, 1.0 / p - a / b, -1.0)
        ft = np.where(ts > 0, (a + b * np.maximum(ts, 0.0)) * np.exp(-p * np.maximum(ts, 0.0)),
                      0.0)
    lo_r = np.minimum(np.minimum(a, 0.0), ft)
    hi_r = np.maximum(np.maximum(a, 0.0), ft)
    lo, hi = np.where(repeated, lo_r, lo_d), np.where(repeated, hi_r, hi_d)
    in_bounds = (lo >= mu_tmax_xrm - tol) & (hi <= mu_tmin_xrm + tol)
    rest = (np.abs(h) <= tol) & (np.abs(hd) <= tol) & (mu_tmax_xrm <= 0.0) & (0.0 <= mu_tmin_xrm)
    return (real & cone & in_bounds) | rest
