"""Drive a controller through an env to the end of its episode(s), collecting metrics and traces.

`run_episode` for one `TruckACCEnv`, `run_batch` for every row of a `TruckACCVecEnv` with one
batched policy call per step (an RL policy's forward); both return `EpisodeMetrics` summaries
and per-agent-step traces (`TRACE_KEYS`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from safeacc.controllers import Controller
from safeacc.errors import ConfigError
from safeacc.metrics import EpisodeMetrics

TRACE_KEYS = ("time_s", "gap", "v_host", "v_lead", "v_set", "gear", "in_range",
              "traction_torque_nm", "fuel_rate_g_s", "engine_speed_rpm")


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


def run_batch(vec: Any, act: Callable[[np.ndarray, dict[str, Any]], np.ndarray], *,
              seed: int = 0, options: dict[str, Any] | None = None
              ) -> tuple[list[dict[str, Any]], list[dict[str, np.ndarray]]]:
    """Run every row of a `TruckACCVecEnv` to the end of its episode, one `act(obs, info)`
    call per step for all rows (a batched policy forward; info carries the gear masks);
    returns per-row summaries and traces."""
    obs, info = vec.reset(seed=seed, options=options)
    n = vec.num_envs
    metrics = [EpisodeMetrics(truck=vec.core.truck) for _ in range(n)]
    traces: list[dict[str, list[float]]] = [{k: [] for k in TRACE_KEYS} for _ in range(n)]
    live = np.ones(n, dtype=bool)
    while live.any():
        actions = np.asarray(act(obs, info), dtype=np.float32)
        if not np.all(np.isfinite(actions[live])):
            raise ConfigError("controller returned a non-finite action")
        obs, reward, terminated, truncated, info = vec.step(actions)
        for i in np.flatnonzero(live):
            row = row_of(info, i)
            metrics[i].update(row, float(reward[i]))
            for k in TRACE_KEYS:
                traces[i][k].append(float(row[k]))
        live &= ~(terminated | truncated)
    return ([m.summary() for m in metrics],
            [{k: np.asarray(v) for k, v in tr.items()} for tr in traces])


def row_of(info: dict[str, Any], i: int | np.integer[Any]) -> dict[str, Any]:
    """Row i of a vector env's info (nested dicts such as info["safety"] included)."""
    return {k: (v[i] if isinstance(v, np.ndarray) and v.ndim else
                row_of(v, i) if isinstance(v, dict) else v) for k, v in info.items()}
