"""Stress test of the safety layer: a random explorer drives `TruckACCEnv` over many cycles and
masses and we count every 0.1 s physics step with a gap below z0 (SPEC 5, 8).

One task = one episode of one (cycle, mass): the env draws a random initial gap, the policy
proposes uniformly random torque and gear actions (`random`) or full traction with random gears
(`throttle`, the harshest explorer: it rides the barrier), and the episode runs until the cycle
ends or a collision terminates it. Tasks are seeded from (seed, cycle, mass, episode), so
results do not depend on the number of worker processes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from safeacc.constants import (
    INITIAL_GAP_MAX_M,
    K1,
    K2,
    V_SET_HIGHWAY_MPS,
    V_SET_URBAN_MPS,
    Z0_M,
)
from safeacc.cycles import SHIPPED
from safeacc.envs.acc import TruckACCEnv
from safeacc.envs.scenarios import check_mass
from safeacc.errors import ConfigError
from safeacc.safety.barriers import BARRIERS, FilterResult, make_filter
from safeacc.truck import load_truck

POLICIES = ("random", "throttle")
FILTERS = ("ecbf", "stopping", "none")
DEFAULT_MASSES = tuple(float(m) for m in range(5000, 10001, 1000))
URBAN_CYCLES = ("udds", "artemis_urban", "ftp75")
MAX_EXAMPLES = 10


def v_set_for(cycle: str) -> float:
    """The paper's urban v_set (15 m/s) for urban cycles, its highway one (25 m/s) otherwise."""
    parts = [p.strip().lower() for p in str(cycle).split("+")]
    return V_SET_URBAN_MPS if all(p in URBAN_CYCLES for p in parts) else V_SET_HIGHWAY_MPS


@dataclass(frozen=True)
class StressConfig:
    """What to run; `filter` "ecbf" uses `barrier`, "stopping" is short for the stopping barrier."""

    filter: str = "ecbf"
    barrier: str = "ecbf"
    policy: str = "random"
    episodes: int = 1
    seed: int = 0
    cycles: tuple[str, ...] = SHIPPED
    masses: tuple[float, ...] = DEFAULT_MASSES
    gap_range_m: tuple[float, float] = (5.5, 300.0)
    k1: float = K1
    k2: float = K2
    barrier_kwargs: dict[str, float] = field(default_factory=dict)
    max_env_steps: int | None = None
    z0_m: float = Z0_M
    truck: str = "clemson_amt"  # preset name or JSON file (`safeacc.truck.load_truck`)

    def __post_init__(self) -> None:
        if self.filter not in FILTERS:
            raise ConfigError(f"filter must be one of {', '.join(FILTERS)}, got '{self.filter}'")
        if self.barrier not in BARRIERS:
            raise ConfigError(f"barrier must be one of {', '.join(BARRIERS)}, "
                              f"got '{self.barrier}'")
        if self.policy not in POLICIES:
            raise ConfigError(f"policy must be one of {', '.join(POLICIES)}, got '{self.policy}'")
        if self.episodes < 1:
            raise ConfigError(f"episodes must be >= 1, got {self.episodes}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ConfigError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not self.cycles or not self.masses:
            raise ConfigError("need at least one cycle and one mass")
        truck = load_truck(self.truck)  # the stress env's truck
        for m in self.masses:
            check_mass(truck, m)
        lo, hi = self.gap_range_m
        if not (np.isfinite([lo, hi]).all() and 0 < lo <= hi <= INITIAL_GAP_MAX_M):
            raise ConfigError(f"gap range must be 0 < low <= high <= {INITIAL_GAP_MAX_M:g} m, "
                              f"got {self.gap_range_m}")
        if self.max_env_steps is not None and self.max_env_steps < 1:
            raise ConfigError("max_env_steps must be >= 1")
        if self.effective_barrier is not None:  # a bad gain or option fails here, not in a worker
            try:
                make_filter(self.effective_barrier, None, self.z0_m, self.k1, self.k2,
                            **self.barrier_kwargs)
            except TypeError as exc:
                raise ConfigError(f"barrier options {self.barrier_kwargs}: {exc}") from None

    @property
    def effective_barrier(self) -> str | None:
        if self.filter == "none":
            return None
        return "stopping" if self.filter == "stopping" else self.barrier


@dataclass
class EpisodeStats:
    """Counts of one episode (per physics step where the name says so)."""

    task: int
    cycle: str
    mass_kg: float
    initial_gap_m: float = 0.0
    sim_steps: int = 0
    env_steps: int = 0
    violations: int = 0
    collisions: int = 0
    interventions: int = 0
    infeasible: int = 0
    min_gap_m: float = float("inf")
    examples: list[dict[str, Any]] = field(default_factory=list)


def _tasks(cfg: StressConfig) -> list[tuple[int, str, float, int]]:
    out: list[tuple[int, str, float, int]] = []
    for ci, cyc in enumerate(cfg.cycles):
        for mi, m in enumerate(cfg.masses):
            for ep in range(cfg.episodes):
                out.append((len(out), cyc, float(m), ci * 1_000_000 + mi * 1000 + ep))
    return out


def _f(x: Any) -> float:
    """The single value of a scalar or a one-row array."""
    return float(np.asarray(x).reshape(-1)[0])


def _example(rec: FilterResult, gap_after: float) -> dict[str, Any]:
    s = rec.state
    assert s is not None
    return {"gap_m": _f(s.gap_m), "gap_after_m": float(gap_after),
            "v_host_mps": _f(s.v_host_mps), "v_lead_mps": _f(s.v_lead_mps),
            "a_lead_mps2": _f(s.lead_accel_mps2), "mass_kg": _f(s.mass_kg),
            "gear": int(_f(s.gear)), "grade": _f(s.grade), "h": _f(rec.h),
            "bound_nm": _f(rec.bound_nm), "t_min_nm": _f(rec.t_min_nm),
            "proposed_nm": _f(rec.proposed_nm), "applied_nm": _f(rec.applied_nm),
            "feasible": bool(_f(rec.feasible))}


def run_episode(cfg: StressConfig, task: tuple[int, str, float, int]) -> EpisodeStats:
    """One seeded episode of the stress run."""
    tid, cycle, mass, key = task
    barrier = cfg.effective_barrier
    env = TruckACCEnv("highway-eval", cycle=cycle, mass_kg=mass, initial_gap_m=cfg.gap_range_m,
                      v_set_mps=v_set_for(cycle), lead_noise_std_mps=0.0, z0_m=cfg.z0_m,
                      truck=cfg.truck)
    if barrier is not None:
        env.torque_filter = make_filter(barrier, env.truck, env.z0, cfg.k1, cfg.k2,
                                        **cfg.barrier_kwargs)
    ss = np.random.SeedSequence([int(cfg.seed), int(key)])
    env_seed, pol_seed = ss.generate_state(2)
    rng = np.random.default_rng(int(pol_seed))
    _, info = env.reset(seed=int(env_seed))
    st = EpisodeStats(tid, cycle, mass, initial_gap_m=float(info["gap"]))
    z0 = env.z0
    while True:
        a = rng.uniform(-1.0, 1.0, 2)
        if cfg.policy == "throttle":
            a[0] = 1.0
        _, _, terminated, truncated, info = env.step(a.astype(np.float32))
        st.env_steps += 1
        st.sim_steps += int(info["sim_steps"])
        st.violations += int(info["violations"])
        st.collisions += int(info["collision"])
        st.min_gap_m = min(st.min_gap_m, float(info["min_gap_m"]))
        saf = info.get("safety")
        if saf:
            st.interventions += saf["interventions"]
            st.infeasible += saf["infeasible"]
        if info["violations"] and len(st.examples) < MAX_EXAMPLES:
            st.examples.append(_violation_example(env.core.step_results, info, z0))
        if terminated or truncated or (cfg.max_env_steps and st.env_steps >= cfg.max_env_steps):
            break
    return st


def _violation_example(recs: list[FilterResult], info: dict[str, Any], z0: float
                       ) -> dict[str, Any]:
    """The physics step that first took the gap below z0 in this env step."""
    if not recs:
        return {"gap_after_m": float(info["gap"]), "v_host_mps": float(info["v_host"]),
                "v_lead_mps": float(info["v_lead"]), "a_lead_mps2": float(info["a_lead"]),
                "mass_kg": float(info["mass_kg"]), "gear": int(info["gear"]),
                "time_s": float(info["time_s"])}
    after = [_f(r.state.gap_m) for r in recs[1:] if r.state is not None] + [float(info["gap"])]
    k = next((i for i, g in enumerate(after) if g < z0), len(recs) - 1)
    ex = _example(recs[k], after[k])
    s = recs[k].state
    assert s is not None  # as _example has checked
    ex["time_s"] = float(info["time_s"]) - s.dt_s * (len(recs) - 1 - k)  # gap < z0
    return ex


def _run_tasks(cfg: StressConfig, tasks: list[tuple[int, str, float, int]]
               ) -> list[EpisodeStats]:
    return [run_episode(cfg, t) for t in tasks]


def run_stress(cfg: StressConfig, workers: int = 1,
               progress: Callable[[EpisodeStats], None] | None = None) -> dict[str, Any]:
    """Run every task (in `workers` processes if > 1) and aggregate a JSON-able summary."""
    tasks = _tasks(cfg)
    t0 = time.perf_counter()
    results: list[EpisodeStats] = []
    workers = min(workers, len(tasks))  # more processes than tasks would only idle
    if workers > 1 and len(tasks) > 1:
        import multiprocessing as mp

        ctx = mp.get_context("spawn" if mp.get_start_method(True) == "spawn" else "fork")
        with ctx.Pool(workers) as pool:
            for st in pool.imap_unordered(_episode_entry, [(cfg, t) for t in tasks]):
                results.append(st)
                if progress:
                    progress(st)
    else:
        for t in tasks:
            st = run_episode(cfg, t)
            results.append(st)
            if progress:
                progress(st)
    wall = time.perf_counter() - t0
    results.sort(key=lambda s: s.task)
    return summarise(cfg, results, wall)


def _episode_entry(args: tuple[StressConfig, tuple[int, str, float, int]]) -> EpisodeStats:
    return run_episode(*args)


def summarise(cfg: StressConfig, results: Sequence[EpisodeStats], wall_s: float
              ) -> dict[str, Any]:
    """Totals, per-cycle and per-mass breakdowns and the first violation examples."""
    keys = ("sim_steps", "env_steps", "violations", "collisions", "interventions", "infeasible")

    def total(rs: Sequence[EpisodeStats]) -> dict[str, Any]:
        d: dict[str, Any] = {k: int(sum(getattr(r, k) for r in rs)) for k in keys}
        d["min_gap_m"] = float(min((r.min_gap_m for r in rs), default=float("inf")))
        d["episodes"] = len(rs)
        return d

    out: dict[str, Any] = {"config": {k: v for k, v in asdict(cfg).items()},
                           "truck": {"name": cfg.truck, "sha256": load_truck(cfg.truck).sha256},
                           "barrier": cfg.effective_barrier, **total(results)}
    out["wall_time_s"] = wall_s
    out["sim_steps_per_s"] = out["sim_steps"] / wall_s if wall_s > 0 else float("nan")
    out["per_cycle"] = {c: total([r for r in results if r.cycle == c]) for c in cfg.cycles}
    out["per_mass"] = {f"{m:g}": total([r for r in results if r.mass_kg == m])
                       for m in cfg.masses}
    ex = []
    for r in results:
        for e in r.examples:
            ex.append({"cycle": r.cycle, "episode_task": r.task, **e})
    out["violation_examples"] = ex[:50]
    return out
