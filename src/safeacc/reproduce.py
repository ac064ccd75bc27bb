"""`safeacc reproduce`: the paper's evaluation in one command.

Trains HMPO with the ECBF filter and HMPO with reward shaping for each seed (or, with
`--pretrained`, takes the shipped policies), evaluates them and the PID baseline on
highway-eval and urban-eval at 9 t (Table 2) and on highway-eval at 5..10 t (Table 3), and
writes DIR/results.json, DIR/README.md (`safeacc.report`), DIR/training.json and the figures.
Every evaluation unit (controller x seed x scenario, all masses in one vector env) is cached in
DIR/cache and training runs resume, so an interrupted reproduce picks up where it stopped.
"""

from __future__ import annotations

import functools
import hashlib
import json
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from safeacc import __version__
from safeacc.errors import ConfigError
from safeacc.io import atomic_savez, atomic_write_json, atomic_write_text
from safeacc.plots import plot_trace, plot_training
from safeacc.pretrained import (
    RL_ACTION_MAPS,
    RL_CONTROLLERS,
    RL_GEAR_DWELL_S,
    RL_REWARDS,
    RL_SHIFTS,
    sha256_of,
    shipped_policies,
)
from safeacc.report import (
    BOUND,
    BOUND_ECBF,
    EVAL_FILTER,
    MASSES_KG,
    SCENARIOS,
    SWEEP_SCENARIO,
    TABLE2_MASS_KG,
    report,
)
from safeacc.rollout import TRACE_KEYS, run_batch
from safeacc.training.progress import read_progress

if TYPE_CHECKING:
    from safeacc.sweep.grid import TrialSpec


@functools.lru_cache(maxsize=1)
def package_digest() -> str:
    """sha256 over safeacc's code and data (cycles, trucks), so that editing the physics or
    the filter invalidates the cache without anyone having to remember to delete it."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    files = sorted(p for p in root.rglob("*") if p.suffix in (".py", ".csv", ".json")
                   and p.is_file() and "checkpoints" not in p.relative_to(root).parts)
    for path in files:
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


@dataclass(frozen=True)
class PolicySource:
    """A trained policy to evaluate: the shipped one of a seed, or one this command trained."""

    controller: str
    seed: int
    checkpoint: Path
    progress: Path | None
    origin: str  # "shipped" or "trained"


@dataclass(frozen=True)
class Unit:
    """One evaluation batch: a controller (and seed) on a scenario at every mass it needs."""

    controller: str
    seed: int | None
    scenario: str
    masses: tuple[float, ...]
    checkpoint: Path | None = None

    @property
    def key(self) -> str:
        seed = "" if self.seed is None else f"_seed{self.seed}"
        return f"{self.controller}{seed}_{self.scenario}"


@dataclass
class Reproduction:
    """What `safeacc reproduce` computes; `eval_overrides` (e.g. a short `cycle`) are for
    tests and custom studies and are recorded in the output."""

    out: Path
    sources: list[PolicySource]
    eval_overrides: dict[str, Any] = field(default_factory=dict)
    show_progress: bool = True
    jobs: int = 1
    with_bound: bool = True  # the dp-bound rows (shipped results, or computed: minutes)
    recompute_bound: bool = False
    stats: dict[str, int] = field(default_factory=lambda: {"evaluated": 0, "reused": 0})

    # ------------------------------------------------------------------ evaluation
    def units(self) -> list[Unit]:
        todo = []
        for controller, seed, ckpt in [("pid", None, None)] + [
                (s.controller, s.seed, s.checkpoint) for s in self.sources]:
            for scenario in SCENARIOS:
                masses = MASSES_KG if scenario == SWEEP_SCENARIO else (TABLE2_MASS_KG,)
                todo.append(Unit(controller, seed, scenario, masses, ckpt))
        return todo

    def fingerprint(self, unit: Unit) -> dict[str, Any]:
        """What a cached result depends on: a change in any of it recomputes the unit."""
        return {"safeacc_version": __version__, "controller": unit.controller,
                "seed": unit.seed, "scenario": unit.scenario, "masses": list(unit.masses),
                "filter": EVAL_FILTER[unit.controller] or "none",
                "checkpoint_sha256": sha256_of(unit.checkpoint) if unit.checkpoint else None,
                "code_sha256": package_digest(),
                "eval_overrides": {k: str(v) for k, v in self.eval_overrides.items()}}

    def cached(self, unit: Unit) -> tuple[list[dict[str, Any]], dict[str, np.ndarray]] | None:
        """A unit's summaries and Table 2 trace from DIR/cache, if computed for the same
        fingerprint."""
        cache = self.out / "cache" / f"{unit.key}.json"
        trace_path = cache.with_suffix(".npz")
        if not (cache.is_file() and trace_path.is_file()):
            return None
        try:
            saved = json.loads(cache.read_text())
            with np.load(trace_path) as npz:
                trace = {k: npz[k] for k in TRACE_KEYS}
            if not isinstance(saved, dict) or saved.get("fingerprint") != self.fingerprint(unit):
                return None
            # strict JSON wrote non-finite numbers as null: back to NaN, as evaluated
            summaries = [{k: float("nan") if v is None else v for k, v in row.items()}
                         for row in saved["summaries"]]
            if len(summaries) != len(unit.masses) or not all(
                    set(REPORT_KEYS) <= set(row) for row in summaries):
                return None  # a damaged entry: evaluate again
        except (ValueError, KeyError, TypeError, AttributeError, OSError, zipfile.BadZipFile):
            return None  # unreadable or malformed entry: evaluate again
        return summaries, trace

    def store(self, unit: Unit, summaries: list[dict[str, Any]],
              traces: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """Write a unit's result to the cache (trace first: the JSON marks it complete)."""
        cache = self.out / "cache" / f"{unit.key}.json"
        trace = traces[unit.masses.index(TABLE2_MASS_KG)]
        atomic_savez(cache.with_suffix(".npz"), trace)
        atomic_write_json(cache, {"fingerprint": self.fingerprint(unit),
                                  "summaries": summaries})
        return trace

    def run(self) -> list[dict[str, Any]]:
        """Evaluate every unit (`jobs` processes) and write results.json, training.json,
        README.md and the figures."""
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        units = self.units()
        done: dict[str, tuple[list[dict[str, Any]], dict[str, np.ndarray]]] = {}
        for unit in units:
            hit = self.cached(unit)
            if hit is not None:
                done[unit.key] = hit
                self.stats["reused"] += 1
        todo = [u for u in units if u.key not in done]
        with Progress("[bold]evaluate", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      "{task.description}", disable=not self.show_progress) as bar:
            task = bar.add_task("", total=len(units), completed=len(done))
            for u, (summaries, traces) in self._evaluate(todo):
                done[u.key] = summaries, self.store(u, summaries, traces)
                self.stats["evaluated"] += 1
                bar.update(task, advance=1, description=u.key)
        rows = [r for u in units for r in result_rows(u, done[u.key][0])]
        if self.with_bound and not self.eval_overrides:
            rows += bound_result_rows(self.out, self.recompute_bound, self.show_progress)
        traces = {u.key: done[u.key][1] for u in units}
        training = [training_summary(s) for s in self.sources]
        self.out.mkdir(parents=True, exist_ok=True)
        # README.md goes first and comes back last: a kill in between leaves no report that
        # describes an earlier run's results
        (self.out / "README.md").unlink(missing_ok=True)
        atomic_write_json(self.out / "results.json", rows)
        atomic_write_json(self.out / "training.json", training)
        self.figures(traces)
        seeds = {c: sorted(s.seed for s in self.sources if s.controller == c)
                 for c in RL_CONTROLLERS}
        origin = sorted({s.origin for s in self.sources})
        atomic_write_text(self.out / "README.md", report(rows, training, seeds, origin,
                                                         self.eval_overrides))
        return rows

    def _evaluate(self, todo: list[Unit]) -> Iterator[tuple[Unit, Any]]:
        """(unit, evaluate_unit result) as they finish, in `jobs` processes when it pays."""
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from multiprocessing import get_context

        if self.jobs < 2 or len(todo) < 2:
            for u in todo:
                yield u, evaluate_unit(u, self.eval_overrides)
            return
        # spawn, not fork: a forked torch/OpenMP runtime can hang in the child
        with ProcessPoolExecutor(min(self.jobs, len(todo)),
                                 mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(evaluate_unit, u, self.eval_overrides): u for u in todo}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()

    # ------------------------------------------------------------------ figures
    def figures(self, traces: dict[str, dict[str, np.ndarray]]) -> None:
        """Fig. 3 analogue per RL+ECBF seed, training MPG and training violations vs steps."""
        pid = traces.get(Unit("pid", None, SWEEP_SCENARIO, ()).key)
        written = set()
        for s in self.sources:
            if s.controller != "rl-ecbf":
                continue
            rl = traces[Unit(s.controller, s.seed, SWEEP_SCENARIO, ()).key]
            name = f"fig3_highway_seed{s.seed}.png"
            also = " and PID" if pid is not None else ""
            plot_trace(rl, self.out / name, f"highway-eval, 9 t: RL+ECBF (seed {s.seed}){also}",
                       others={"PID": pid} if pid is not None else None,
                       label=f"RL+ECBF seed {s.seed}")
            written.add(name)
        logs = {f"{s.controller} seed {s.seed}": read_progress(s.progress)
                for s in self.sources if s.progress}
        if any(logs.values()):  # no episode logged (a very short run): no empty figures
            plot_training(logs, self.out)
            written |= {"training_mpg.png", "training_violations.png"}
        for pattern in ("fig3_highway_seed*.png", "training_*.png"):  # an earlier run's
            for old in self.out.glob(pattern):
                if old.name not in written:
                    old.unlink()


def evaluate_unit(unit: Unit, overrides: dict[str, Any] | None = None
                  ) -> tuple[list[dict[str, Any]], list[dict[str, np.ndarray]]]:
    """Run the unit's controller at all its masses in one vector env (deterministic eval:
    fixed initial gap, no noise; an RL policy acts with its mean torque and likeliest gear)."""
    from safeacc.envs.vector import TruckACCVecEnv
    from safeacc.evaluate import policy_env_kwargs

    vec = TruckACCVecEnv(len(unit.masses), unit.scenario, filter=EVAL_FILTER[unit.controller],
                         **policy_env_kwargs(unit.checkpoint, overrides))
    core = vec.core
    act: Callable[[np.ndarray, dict[str, Any]], np.ndarray]
    if unit.controller == "pid":
        from safeacc.controllers.pid import PIDController

        pids = [PIDController(core) for _ in unit.masses]

        def act(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
            return np.stack([c.act(o, {}) for c, o in zip(pids, obs, strict=True)])
    else:
        import torch

        from safeacc.agents.policy import load_controller

        # forwards of a few rows: one thread; more only spin and fight other processes
        torch.set_num_threads(1)
        if unit.checkpoint is None:
            raise ConfigError(f"{unit.key}: an RL unit needs a checkpoint")
        act = load_controller(unit.checkpoint).act_batch
    return run_batch(vec, act, seed=0, options={"mass_kg": list(unit.masses)})


REPORT_KEYS = ("mpg", "mean_inrange_gap_m", "violations", "collisions", "min_gap_m",
               "interventions", "infeasible", "shifts", "gear_overrides", "episode_return",
               "fuel_kg", "distance_m", "mean_speed_error_out_of_range_mps", "agent_steps",
               "out_of_range_agent_steps", "mpg_out_of_range", "mpg_in_range",
               "reward_per_step_out_of_range", "reward_per_step_in_range",
               "traction_energy_mj", "braking_energy_mj")


def result_rows(unit: Unit, summaries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """results.json rows of a unit: Table 3 for the mass sweep, Table 2 at 9 t."""
    rows = []
    for mass, s in zip(unit.masses, summaries, strict=True):
        base = {"scenario": unit.scenario, "controller": unit.controller, "mass_kg": mass,
                "seed": unit.seed, "filter": EVAL_FILTER[unit.controller] or "none",
                **{k: s[k] for k in REPORT_KEYS},
                "checkpoint": unit.checkpoint.name if unit.checkpoint else None}
        if unit.scenario == SWEEP_SCENARIO:
            rows.append({"table": "3", **base})
        if mass == TABLE2_MASS_KG:
            rows.append({"table": "2", **base})
    return rows


def training_summary(source: PolicySource) -> dict[str, Any]:
    """Training-log totals of a policy: env steps (of its checkpoint), logged episodes,
    violations, collisions, filter interventions."""
    from safeacc.agents.checkpoint import load_checkpoint

    rows = read_progress(source.progress)
    trainer = load_checkpoint(source.checkpoint).get("trainer", {})
    out: dict[str, Any] = {"controller": source.controller, "seed": source.seed,
                           "origin": source.origin, "checkpoint": source.checkpoint.name,
                           "env_steps": trainer.get("env_steps"),
                           "progress_csv": source.progress.name if source.progress else None,
                           "episodes": len(rows)}
    if rows:
        out.update({"violations": int(sum(r["violations"] for r in rows)),
                    "collisions": int(sum(r["collisions"] for r in rows)),
                    "interventions": int(sum(r["interventions"] for r in rows)),
                    "wall_time_s": rows[-1]["wall_time_s"]})
    return out


# ---------------------------------------------------------------------------- sources
def bound_result_rows(out: Path, recompute: bool = False, show_progress: bool = False
                      ) -> list[dict[str, Any]]:
    """The dp-bound rows of Tables 2 and 3 and the dp-bound-ecbf rows of Table 2
    (`safeacc.boundtable`: shipped when current)."""
    from safeacc.boundtable import bound_rows

    def say(case: str) -> None:
        if show_progress:
            print(f"computing the bound with perfect preview: {case}", flush=True)

    found, _ = bound_rows(out / "cache" / "dp_bound.json", recompute, say)
    rows = []
    for b in found:
        ecbf = b["filter"] == "ecbf"
        base = {"scenario": b["scenario"], "controller": BOUND_ECBF if ecbf else BOUND,
                "mass_kg": b["mass_kg"], "seed": None, "filter": b["filter"],
                **{k: b[k] for k in ("mpg", "mean_inrange_gap_m", "violations", "collisions",
                                     "min_gap_m", "fuel_kg", "distance_m", "resimulated_mpg")},
                "checkpoint": None}
        if b["scenario"] == SWEEP_SCENARIO and not ecbf:
            rows.append({"table": "3", **base})
        if b["mass_kg"] == TABLE2_MASS_KG:
            rows.append({"table": "2", **base})
    return rows


def pretrained_sources(seeds: int | None) -> list[PolicySource]:
    """The shipped policies (the first `seeds` per controller, or all); a controller with none
    shipped is left out of the tables."""
    out = []
    for controller in RL_CONTROLLERS:
        found = shipped_policies(controller)
        if not found:
            continue
        if seeds is not None and len(found) < seeds:
            raise ConfigError(f"--pretrained --seeds {seeds}: only {len(found)} shipped "
                              f"{controller} polic{'y' if len(found) == 1 else 'ies'}")
        for p in found[:seeds]:
            p.verify()
            out.append(PolicySource(controller, p.seed, p.path, p.progress, "shipped"))
    return out


def training_trials(out: Path, profile: str, seeds: int, steps: int | None,
                    controllers: Sequence[str] = tuple(RL_CONTROLLERS)
                    ) -> list[tuple[str, TrialSpec, Path]]:
    """(controller, trial, run dir DIR/runs/<controller>_seed<k>) of every training run of
    `reproduce` without --pretrained, in the order of `controllers`."""
    from safeacc.sweep.grid import TrialSpec, effective_reward
    from safeacc.training.config import PROFILES

    target = steps or PROFILES[profile].steps
    out_list = []
    for controller in controllers:
        safety = RL_CONTROLLERS[controller]
        for seed in range(seeds):
            run = out / "runs" / f"{controller}_seed{seed}"
            spec = TrialSpec(safety, effective_reward(safety, RL_REWARDS[controller]), None,
                             seed, profile, target, dirname=run.name,
                             shift=RL_SHIFTS.get(controller, "agent"),
                             action_map=RL_ACTION_MAPS.get(controller, "truck"),
                             gear_dwell_s=RL_GEAR_DWELL_S.get(controller, 0.0))
            out_list.append((controller, spec, run))
    return out_list


def train_sources(out: Path, profile: str, seeds: int, steps: int | None,
                  show_progress: bool) -> list[PolicySource]:
    """Train (or resume, or reuse finished) runs DIR/runs/<controller>_seed<k>, as the trials
    of a sweep (`safeacc.sweep`: Ray tasks when Ray is installed, else one after another)."""
    from safeacc.sweep.runner import ray_installed, run_trials

    planned = training_trials(out, profile, seeds, steps)
    trials = [(spec, run) for _, spec, run in planned]
    sources = [PolicySource(controller, spec.seed, run / "policy.pt", run / "progress.csv",
                            "trained") for controller, spec, run in planned]
    use_ray = ray_installed()
    if not use_ray and show_progress:
        print("Ray is not installed (pip install -e '.[sweep]'): training the runs one "
              "after another in this process")
    for rec in run_trials(trials, evaluate=False, show_progress=show_progress, use_ray=use_ray):
        if rec.get("error"):
            raise ConfigError(rec["error"])
    return sources
