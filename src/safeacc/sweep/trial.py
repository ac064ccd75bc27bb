"""One trial of a sweep, run in the calling process: an ordinary `safeacc train` run directory
(started, or resumed from its newest checkpoint), then done.json, then its evaluation
(eval.json). Finished work is skipped, so running a trial again is always safe.

A lock file next to the run directory (`.<name>.lock`, flock) keeps two processes from
training the same run at once, e.g. an orphaned worker of a killed driver and the re-run.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import signal
from collections.abc import Iterator, Mapping
from dataclasses import replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from safeacc.errors import ConfigError, SafeACCError
from safeacc.io import atomic_write_json
from safeacc.sweep.grid import TrialSpec
from safeacc.training.config import PROFILES, RUNTIME_KEYS
from safeacc.training.progress import list_checkpoints
from safeacc.training.runs import RunPlan, plan_run
from safeacc.training.trainer import Trainer

DONE_FILE = "done.json"
EVAL_FILE = "eval.json"
# test hook: "kill:<dir>" or "raise:<dir>" makes each trial SIGKILL its own process (or raise)
# once, on the first episode logged after its first checkpoint; <dir>/<trial>.fault marks it
FAULT_ENV = "SAFEACC_SWEEP_FAULT"


def target_steps(spec: TrialSpec) -> int:
    """The env steps a trial trains for (its --steps or its profile's)."""
    return spec.steps or PROFILES[spec.profile].steps


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object file, or None if it is missing or unreadable (a half-finished trial)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def finished(run: Path, spec: TrialSpec) -> dict[str, Any] | None:
    """The trial's done.json if it trained to its target steps, else None."""
    done = read_json(run / DONE_FILE)
    try:
        return done if done is not None and int(done["env_steps"]) >= target_steps(spec) else None
    except (KeyError, TypeError, ValueError):
        return None


def _target_of(trial: Mapping[str, Any]) -> int | None:
    """The target env steps a done.json's trial record was trained for (None if unreadable)."""
    try:
        return int(trial.get("steps") or PROFILES[str(trial["profile"])].steps)
    except (KeyError, TypeError, ValueError):
        return None


def _with_mass(plan: RunPlan, mass_kg: float) -> RunPlan:
    """The plan with every training scenario at a fixed truck mass (no mass changes)."""
    scenarios = {n: replace(sc, mass_kg=float(mass_kg), mass_change_interval_s=0.0)
                 for n, sc in plan.env.scenarios.items()}
    plan.env = replace(plan.env, scenarios=MappingProxyType(scenarios))
    plan.env.block()  # an implausible mass fails here, naming the field
    return plan


def trial_plan(spec: TrialSpec, run: Path, threads: int | None = None) -> RunPlan:
    """The RunPlan of a trial: a new run, or (checkpoints in `run`) its resumption, which
    refuses any setting that differs from the run's own (safeacc.training.runs.plan_run)."""
    resume = run.is_dir() and bool(list_checkpoints(run))
    sets = [*spec.sets, *([f"torch_threads={threads}"] if threads else [])]
    try:
        plan = plan_run(run, resume=resume, safety=spec.safety, profile=spec.profile,
                        seed=spec.seed, scenarios=spec.scenarios, steps=target_steps(spec),
                        checkpoint_every=spec.checkpoint_every, sets=sets, reward=spec.reward,
                        reward_sets=spec.reward_sets, filter_sets=spec.filter_sets,
                        gear_dwell_s=spec.gear_dwell_s, shift=spec.shift,
                        action_map=spec.action_map, obs_extras=spec.obs_extras or None,
                        truck=spec.truck)
    except ConfigError as exc:  # a sweep re-run resumes its trials: say which, not "--resume"
        if not resume:
            raise
        why = str(exc).removeprefix("--resume: ")
        raise ConfigError(f"trial {spec.name} (resumed from {run}, trained before with other "
                          f"settings): {why}; use another --out, or delete that trial's "
                          "directory to train it afresh") from None
    if not resume:
        return plan if spec.mass_kg is None else _with_mass(plan, spec.mass_kg)
    for name, sc in plan.env.scenarios.items():
        if spec.mass_kg is not None and sc.mass_kg != spec.mass_kg:
            raise ConfigError(f"trial {spec.name}: {run} trains {name} at mass {sc.mass_kg}, "
                              f"not the sweep's {spec.mass_kg:g} kg (another --out, or delete "
                              "that trial's directory)")
    # plan_run compares only the options given; a trial states all of its settings, so a
    # key left out of a re-run (its default) must match the run too, or the run is not it
    fresh = trial_plan(spec, run.with_name(f".{run.name}.check"), threads)
    differ = [k for k in ("safety", "profile", "seed", "scenarios")
              if getattr(fresh.settings, k) != getattr(plan.settings, k)]
    for what, a, b in (("env", fresh.env.block(), plan.env.block()),
                       ("agent", fresh.agent.to_dict(), plan.agent.to_dict()),
                       ("loop", fresh.loop.to_dict(), plan.loop.to_dict())):
        differ += [f"{what}.{k}" for k in dict.fromkeys([*a, *b])  # a key only one of them has
                   if a.get(k) != b.get(k) and not (what == "loop" and k in RUNTIME_KEYS)]
    if differ:
        raise ConfigError(f"{run} was trained with other settings than trial {spec.name} "
                          f"({', '.join(differ)} differ): give the sweep its first settings, "
                          "or another --out")
    return plan


def check_trial(spec: TrialSpec, run: Path) -> None:
    """Raise the ConfigError a trial would raise, before anything starts (driver side); a
    finished trial too is checked against its run (a re-run with another profile, seed or
    mass is refused, not silently served the old results)."""
    done = read_json(run / DONE_FILE)
    if done is not None and isinstance(done.get("trial"), dict):
        asked, had = target_steps(spec), _target_of(done["trial"])
        if had is not None and had > asked:
            raise ConfigError(f"trial {spec.name} was trained to {had} env steps, more than the "
                              f"{asked} asked: give --steps {had}, or another --out")
    if run.is_dir() and list_checkpoints(run):
        trial_plan(spec, run)
    else:  # a path that does not exist: plan_run checks settings and envs, writes nothing
        probe = run.with_name(f".{run.name}.check")
        trial_plan(spec, probe)


class _SweepTrainer(Trainer):
    """A Trainer with the FAULT_ENV test hook (one injected death or error per trial)."""

    fault: tuple[str, Path] | None = None
    _checkpointed = False

    def checkpoint(self) -> Path:
        path = super().checkpoint()
        self._checkpointed = True
        return path

    def log_episode(self, f: Any) -> None:
        super().log_episode(f)
        if self.fault is None or not self._checkpointed:
            return
        kind, marks = self.fault
        mark = marks / f"{self.out.name}.fault"
        if mark.exists():
            return
        marks.mkdir(parents=True, exist_ok=True)
        mark.write_text(f"{kind} at step {self.env_steps}\n")
        if kind == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        raise RuntimeError(f"injected fault ({FAULT_ENV}) at step {self.env_steps}")


def parse_fault(text: str | None) -> tuple[str, Path] | None:
    """FAULT_ENV's value as (kind, marker dir), or None."""
    if not text:
        return None
    kind, _, where = text.partition(":")
    if kind not in ("kill", "raise") or not where:
        raise ConfigError(f"{FAULT_ENV} must be kill:<dir> or raise:<dir>, got {text!r}")
    return kind, Path(where)


@contextlib.contextmanager
def trial_lock(run: Path) -> Iterator[None]:
    """Hold an exclusive flock on `.<run>.lock` beside the run (waits for another holder)."""
    run.parent.mkdir(parents=True, exist_ok=True)
    with open(run.with_name(f".{run.name}.lock"), "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        fh.write(f"{os.getpid()}\n")  # one line per attempt (the progress table counts them)
        fh.flush()
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _stamp(done: Mapping[str, Any], episodes: int,
           overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """What an eval.json was computed for: the trained steps and the validation settings."""
    return {"env_steps": done["env_steps"], "episodes": episodes,
            "overrides": {k: str(v) for k, v in (overrides or {}).items()}}


def _current(ev: Mapping[str, Any] | None, done: Mapping[str, Any], episodes: int,
             overrides: Mapping[str, Any] | None) -> bool:
    return ev is not None and all(ev.get(k) == v
                                  for k, v in _stamp(done, episodes, overrides).items())


def completed(spec: TrialSpec, run: Path, evaluate: bool = True, episodes: int = 3,
              eval_overrides: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """The record of a trial with nothing left to do (trained and, if asked, evaluated with
    these settings), read from its files; None if it still has work."""
    done = finished(run, spec)
    if done is None:
        return None
    ev = read_json(run / EVAL_FILE) if evaluate else None
    if evaluate and not _current(ev, done, episodes, eval_overrides):
        return None
    return {"name": spec.name, "done": done, "eval": ev}


def run_trial(spec: TrialSpec, run: Path, threads: int = 1, evaluate: bool = True,
              eval_overrides: Mapping[str, Any] | None = None, episodes: int = 3,
              fault: str | None = None, show_progress: bool = False) -> dict[str, Any]:
    """Train (or resume, or skip if finished) and evaluate one trial; returns its record
    ({"name", "done", "eval"}), or {"name", "error"} for bad input (not worth a retry)."""
    import torch

    torch.set_num_threads(threads)
    try:
        with trial_lock(run):
            done = finished(run, spec)
            if done is None:
                if run.exists() and not list_checkpoints(run):  # killed before a checkpoint
                    shutil.rmtree(run)
                plan = trial_plan(spec, run, threads)
                trainer = _SweepTrainer(plan.out, plan.settings, plan.agent, plan.loop,
                                        plan.env, resume=plan.resume,
                                        show_progress=show_progress)
                trainer.fault = parse_fault(fault)
                resumed_from = trainer.env_steps  # 0: started from scratch
                result = trainer.run()
                done = {**result, "trial": spec.to_dict(), "finished": True,
                        "resumed_from": resumed_from}
                atomic_write_json(run / DONE_FILE, done)
            ev = read_json(run / EVAL_FILE) if evaluate else None
            if evaluate and not _current(ev, done, episodes, eval_overrides):
                from safeacc.sweep.evaluation import evaluate_trial

                ev = {**evaluate_trial(run, spec.mass_kg, episodes, overrides=eval_overrides),
                      **_stamp(done, episodes, eval_overrides)}
                atomic_write_json(run / EVAL_FILE, ev)
    except SafeACCError as exc:
        return {"name": spec.name, "error": f"trial {spec.name}: {exc}"}
    return {"name": spec.name, "done": done, "eval": ev}
