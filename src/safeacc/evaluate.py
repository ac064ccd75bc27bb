"""`safeacc evaluate`: run a controller over a scenario or cycle, report the paper's metrics."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.controllers import Controller
from safeacc.cycles import load_cycle
from safeacc.envs.acc import SCENARIOS, TruckACCEnv
from safeacc.errors import ConfigError
from safeacc.io import atomic_savefig, atomic_write_text
from safeacc.metrics import EpisodeMetrics

TRACE_KEYS = ("time_s", "gap", "v_host", "v_lead", "v_set", "gear", "in_range",
              "traction_torque_nm", "fuel_rate_g_s", "engine_speed_rpm")

# controller name -> factory(env, args); filled by the modules that provide controllers
CONTROLLERS: dict[str, Callable[[Any, argparse.Namespace], Controller]] = {}


def _pid(env: Any, args: argparse.Namespace) -> Controller:
    from safeacc.controllers.pid import PIDController
    return PIDController(env.unwrapped)


CONTROLLERS["pid"] = _pid


def run_episode(env: Any, controller: Controller, seed: int | None = 0,
                on_step: Callable[[dict[str, Any]], None] | None = None
                ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Drive one episode; returns (metrics summary, per-agent-step trace arrays).

    `on_step(info)`, if given, sees every step's full info (for analyses beyond the trace)."""
    obs, info = env.reset(seed=seed)
    controller.reset(obs, info)
    metrics = EpisodeMetrics(truck=env.unwrapped.truck)
    trace: dict[str, list[float]] = {k: [] for k in TRACE_KEYS}
    done = False
    while not done:
        action = np.asarray(controller.act(obs, info), dtype=np.float32)
        if not np.all(np.isfinite(action)):
            raise ConfigError(f"controller returned a non-finite action {action.tolist()}")
        obs, reward, terminated, truncated, info = env.step(action)
        metrics.update(info, reward)
        for k in TRACE_KEYS:
            trace[k].append(float(info[k]))
        if on_step is not None:
            on_step(info)
        done = terminated or truncated
    return metrics.summary(), {k: np.asarray(v) for k, v in trace.items()}


def run_batch(vec: Any, act: Callable[[np.ndarray], np.ndarray], *, seed: int = 0,
              options: dict[str, Any] | None = None
              ) -> tuple[list[dict[str, Any]], list[dict[str, np.ndarray]]]:
    """Run every row of a `TruckACCVecEnv` to the end of its episode, one `act` call per step
    for all rows (a batched policy forward); returns per-row summaries and traces."""
    obs, _ = vec.reset(seed=seed, options=options)
    n = vec.num_envs
    metrics = [EpisodeMetrics(truck=vec.core.truck) for _ in range(n)]
    traces: list[dict[str, list[float]]] = [{k: [] for k in TRACE_KEYS} for _ in range(n)]
    live = np.ones(n, dtype=bool)
    while live.any():
        actions = np.asarray(act(obs), dtype=np.float32)
        if not np.all(np.isfinite(actions[live])):
            raise ConfigError("controller returned a non-finite action")
        obs, reward, terminated, truncated, info = vec.step(actions)
        for i in np.flatnonzero(live):
            row = _row_of(info, i)
            metrics[i].update(row, float(reward[i]))
            for k in TRACE_KEYS:
                traces[i][k].append(float(row[k]))
        live &= ~(terminated | truncated)
    return ([m.summary() for m in metrics],
            [{k: np.asarray(v) for k, v in tr.items()} for tr in traces])


def _row_of(info: dict[str, Any], i: int) -> dict[str, Any]:
    """Row i of a vector env's info (nested dicts such as info["safety"] included)."""
    return {k: (v[i] if isinstance(v, np.ndarray) and v.ndim else
                _row_of(v, i) if isinstance(v, dict) else v) for k, v in info.items()}


def plot_trace(trace: dict[str, np.ndarray], path: str | Path, title: str,
               others: dict[str, dict[str, np.ndarray]] | None = None, z_sr: float = 350.0,
               label: str = "host") -> None:
    """Gap, host/lead speed with v_set, and gear over time, like the paper's Fig. 3.

    `others` adds more controllers' traces (label -> trace) to the same axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {label: trace, **(others or {})}
    fig, ax = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    t = trace["time_s"]
    for k, (label, tr) in enumerate(runs.items()):
        c = f"C{k}"
        ax[0].plot(tr["time_s"], tr["gap"], c, lw=1, label=label)
        ax[1].plot(tr["time_s"], tr["v_host"], c, lw=1, label=label)
        ax[2].step(tr["time_s"], tr["gear"], c, lw=1, where="post", label=label)
    ax[0].axhline(z_sr, color="grey", ls=":", lw=1, label="sensor range")
    ax[0].set_ylabel("gap z [m]")
    ax[0].set_yscale("log")
    ax[1].plot(t, trace["v_lead"], "k", lw=0.8, alpha=0.7, label="lead")
    ax[1].plot(t, trace["v_set"], "k--", lw=0.8, label="v_set")
    ax[1].set_ylabel("speed [m/s]")
    ax[2].set_ylabel("gear")
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    ax[0].set_title(title)
    fig.tight_layout()
    atomic_savefig(fig, path)
    plt.close(fig)


def make_env(args: argparse.Namespace) -> TruckACCEnv:
    """The env an `evaluate`-style command asked for (scenario, or cycles plus overrides)."""
    if args.mass is not None and not args.mass > 0:
        raise ConfigError(f"--mass must be > 0 kg, got {args.mass:g}")
    if args.cycle:
        load_cycle("+".join(args.cycle))  # fail early, naming the bad cycle
        base = args.scenario or "highway-eval"
        env = TruckACCEnv(base, cycle="+".join(args.cycle), **_overrides(args))
        env.scenario_name = "+".join(args.cycle)
        return env
    if not args.scenario:
        raise ConfigError("give --scenario NAME or at least one --cycle NAME_OR_CSV")
    return TruckACCEnv(args.scenario, **_overrides(args))


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    kw: dict[str, Any] = {}
    if args.v_set is not None:
        kw["v_set_mps"] = args.v_set
    if args.mass is not None:
        kw["mass_kg"] = args.mass
    if args.initial_gap is not None:
        kw["initial_gap_m"] = args.initial_gap
    if args.grade is not None:
        kw["grade"] = args.grade
    return kw


def print_table(rows: list[dict[str, Any]], title: str) -> None:
    """Metrics as rows, runs as columns: stays readable in an 80-column terminal."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("metric")
    for r in rows:
        table.add_column(f"{r['controller']}\n{r['scenario']}", justify="right")
    for key in TABLE_KEYS:
        cells = [r.get(key, "") for r in rows]
        table.add_row(key, *[f"{c:.4g}" if isinstance(c, float) else str(c) for c in cells])
    Console().print(table)


TABLE_KEYS = ("mass_kg", "filter", "mpg", "mean_inrange_gap_m", "min_gap_m", "violations",
              "collisions", "interventions", "infeasible", "shifts", "distance_m", "fuel_kg",
              "steps", "mean_speed_error_out_of_range_mps")


def _finite_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not np.isfinite(x):
        raise argparse.ArgumentTypeError(f"'{text}' is not finite")
    return x


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (counts of steps, seeds, processes)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got '{text}'") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def add_env_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that builds an evaluation env."""
    p.add_argument("--scenario", choices=sorted(SCENARIOS), help="named scenario")
    p.add_argument("--cycle", action="append", metavar="NAME_OR_CSV",
                   help="lead drive cycle (repeat to concatenate)")
    p.add_argument("--v-set", type=_finite_float, metavar="M_S", help="driver set speed")
    p.add_argument("--mass", type=_finite_float, metavar="KG", help="truck mass")
    p.add_argument("--initial-gap", type=_finite_float, metavar="M", help="initial gap")
    p.add_argument("--grade", type=_finite_float, metavar="G", help="road grade (rise/run)")
    p.add_argument("--seed", type=int, default=0)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="run a controller on a scenario and report metrics")
    p.add_argument("--controller", default="pid",
                   help="controller: pid, rl (with --checkpoint), rl-ecbf, rl-reward-shaping")
    p.add_argument("--checkpoint", metavar="PATH",
                   help="policy checkpoint (rl controllers; rl-ecbf and rl-reward-shaping "
                   "default to the shipped policies)")
    p.add_argument("--filter", choices=("none", "ecbf", "stopping"), default=None,
                   help="safety filter at every physics step (default: ecbf for rl "
                   "controllers, none for pid)")
    add_env_arguments(p)
    p.add_argument("--json", metavar="OUT.json", help="write the metrics as one JSON object")
    p.add_argument("--plot", metavar="OUT.png", help="plot gap, speeds and gear over time")
    p.set_defaults(func=main)


def wrap_filter(env: Any, name: str | None) -> Any:
    if not name or name == "none":
        return env
    from safeacc.safety import SafetyFilter
    return SafetyFilter(env, barrier=name)


def main(args: argparse.Namespace) -> int:
    if args.controller not in CONTROLLERS:
        _load_rl_controllers()
    if args.controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller '{args.controller}' "
                          f"(known: {', '.join(CONTROLLERS)})")
    env = make_env(args)
    filt = args.filter if args.filter is not None else default_filter(args.controller)
    env = wrap_filter(env, filt)
    controller = CONTROLLERS[args.controller](env, args)
    summary, trace = run_episode(env, controller, seed=args.seed)
    sc = env.unwrapped.scenario
    row = {"scenario": env.unwrapped.scenario_name, "controller": args.controller,
           "filter": filt or "none",
           "mass_kg": sc.mass_kg if not isinstance(sc.mass_kg, tuple) else list(sc.mass_kg),
           "seed": args.seed, **summary}
    print_table([row], f"safeacc evaluate: {row['controller']} on {row['scenario']}")
    if args.json:
        atomic_write_text(args.json, json.dumps(row, indent=2) + "\n")
    if args.plot:
        plot_trace(trace, args.plot, f"{args.controller} on {row['scenario']}",
                   z_sr=env.unwrapped.z_sr)
    return 0


def default_filter(controller: str) -> str | None:
    return "ecbf" if controller.endswith("ecbf") or controller == "rl" else None


def _load_rl_controllers() -> None:
    """RL controllers register lazily: importing torch costs a second. `rl` needs
    --checkpoint; `rl-ecbf` and `rl-reward-shaping` default to the shipped policies."""
    try:
        from safeacc.agents.hmpo import load_controller
    except ImportError:  # torch missing: only the PID is available
        return
    import torch

    from safeacc.pretrained import RL_CONTROLLERS, default_checkpoint

    torch.set_num_threads(1)  # one observation per forward: extra threads only spin

    def factory(name: str) -> Callable[[Any, argparse.Namespace], Controller]:
        def make(env: Any, args: argparse.Namespace) -> Controller:
            path = getattr(args, "checkpoint", None)
            if not path and name == "rl":
                raise ConfigError("--controller rl needs --checkpoint PATH (a train run's "
                                  "policy.pt or checkpoint_*.pt)")
            return load_controller(path or default_checkpoint(name))
        return make

    for name in ("rl", *RL_CONTROLLERS):
        CONTROLLERS.setdefault(name, factory(name))
