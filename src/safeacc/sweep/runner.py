"""Run a sweep's trials as Ray tasks (no scheduler of ours): one task per trial, `cpus_per_trial`
CPUs each, so a local Ray runs one trial per free core; `address` joins an existing cluster.

Fault tolerance is Ray's task retry: a task whose worker dies (kill -9, OOM) or that raises is
run again, up to `max_retries` times, and a trial always resumes from its run directory's
newest checkpoint (`safeacc.sweep.trial`). Bad input comes back as a value, not an exception,
so it is not retried. A driver run again after it was killed resumes every unfinished trial
and skips the finished ones, which are recognised by their done.json and eval.json.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from safeacc.errors import ConfigError
from safeacc.sweep.grid import TrialSpec
from safeacc.sweep.status import render_rich, render_text, trial_status
from safeacc.sweep.trial import FAULT_ENV, check_trial, completed, parse_fault, run_trial

RAY_MISSING = "safeacc sweep needs Ray, an optional extra: pip install -e '.[sweep]'"
POLL_S = 2.0


class RayMissingError(ConfigError):
    """Ray is not installed (the `sweep` extra)."""


def import_ray() -> Any:
    """The ray module, or RayMissingError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise RayMissingError(RAY_MISSING) from None
    return ray


def ray_installed() -> bool:
    """Whether the `sweep` extra (Ray) can be imported."""
    try:
        import_ray()
    except RayMissingError:
        return False
    return True


def local_cpus() -> int:
    """The cores this process may use (its affinity mask, else the CPU count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _probe_address(address: str) -> None:
    """A HOST:PORT that accepts no TCP connection is one line now, not minutes of Ray retries
    ("auto" and ray:// addresses are left to Ray)."""
    import socket

    host, sep, port = address.rpartition(":")
    if address == "auto" or "://" in address or not sep:
        return
    if not port.isdigit():
        raise ConfigError(f"--address {address}: expected auto or HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        raise ConfigError(f"--address {address}: no Ray head node answers there "
                          f"({exc.strerror or type(exc).__name__}; start one with "
                          "`ray start --head`)") from None


def _init_ray(ray: Any, address: str | None) -> bool:
    """Start a local Ray (address None) or join a cluster; True if this call started it."""
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"log_to_driver": False, "logging_level": "warning",
                          "configure_logging": True}
    if address is None:
        ray.init(address="local", num_cpus=local_cpus(), include_dashboard=False, **kw)
    else:
        _probe_address(address)
        try:
            ray.init(address=address, **kw)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise ConfigError(f"--address {address}: cannot connect to a Ray cluster "
                              f"({' '.join(str(exc).split())[:200]})") from None
    return True


class _Display:
    """The progress table: a live rich table on a terminal, else plain text on change."""

    def __init__(self, trials: Sequence[tuple[TrialSpec, Path]], show: bool) -> None:
        from rich.console import Console

        self.trials, self.show = trials, show
        self.console = Console(stderr=True)
        self.live: Any = None
        self.last_text = ""
        self.failed: dict[str, str] = {}
        if show and self.console.is_terminal:
            from rich.live import Live

            self.live = Live(render_rich(self.rows()), console=self.console,
                             refresh_per_second=1)
            self.live.start()

    def rows(self) -> list[dict[str, Any]]:
        return [trial_status(s, r, self.failed.get(s.name)) for s, r in self.trials]

    def update(self, final: bool = False) -> None:
        if not self.show:
            return
        rows = self.rows()
        if self.live is not None:
            self.live.update(render_rich(rows))
            if final:
                self.live.stop()
            return
        text = render_text(rows)
        states = [r["state"] for r in rows]
        if final or states != getattr(self, "_states", None):
            print(text, file=sys.stderr, flush=True)
            self._states = states
        self.last_text = text


def run_trials(trials: Sequence[tuple[TrialSpec, Path]], *, address: str | None = None,
               cpus_per_trial: int = 1, evaluate: bool = True, episodes: int = 3,
               eval_overrides: Mapping[str, Any] | None = None, max_retries: int = 3,
               show_progress: bool = True, use_ray: bool = True) -> list[dict[str, Any]]:
    """Run every trial (Ray tasks, or one after another in this process without `use_ray`)
    and return their records in order; a trial that failed after its retries has "error"."""
    fault = os.environ.get(FAULT_ENV)
    parse_fault(fault)
    for spec, run in trials:  # bad settings: one error before anything starts
        check_trial(spec, run)
    kw: dict[str, Any] = {"evaluate": evaluate, "episodes": episodes, "fault": fault,
                          "eval_overrides": dict(eval_overrides or {})}
    results: dict[int, dict[str, Any]] = {}
    for i, (spec, run) in enumerate(trials):  # finished trials need no worker (nor Ray)
        rec = completed(spec, run, evaluate, episodes, eval_overrides)
        if rec is not None:
            results[i] = rec
    todo = [i for i in range(len(trials)) if i not in results]
    if not todo:
        return [results[i] for i in range(len(trials))]
    if not use_ray:
        for i in todo:
            s, r = trials[i]
            results[i] = run_trial(s, r, threads=cpus_per_trial, show_progress=show_progress,
                                   **kw)
        return [results[i] for i in range(len(trials))]
    ray = import_ray()
    started = _init_ray(ray, address)
    display = _Display(trials, show_progress)
    try:
        task = ray.remote(num_cpus=cpus_per_trial, max_retries=max_retries,
                          retry_exceptions=True)(run_trial)
        refs = {task.remote(*trials[i], cpus_per_trial, **kw): i for i in todo}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=POLL_S)
            for ref in ready:
                i = refs[ref]
                try:
                    results[i] = ray.get(ref)
                except Exception as exc:  # retries exhausted: the trial failed (others go on)
                    msg = " ".join(str(exc).split())
                    results[i] = {"name": trials[i][0].name,
                                  "error": f"trial {trials[i][0].name}: {msg[-300:]}"}
                    display.failed[trials[i][0].name] = msg
            display.update()
        display.update(final=True)
    finally:
        if display.live is not None and display.live.is_started:
            display.live.stop()
        if started:
            ray.shutdown()
    return [results[i] for i in range(len(trials))]

