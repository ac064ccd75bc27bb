"""`safeacc reproduce`: the paper's evaluation in one command.

Trains HMPO with the ECBF filter and HMPO with reward shaping for each seed (or, with
`--pretrained`, takes the shipped policies), evaluates them and the PID baseline on
highway-eval and urban-eval at 9 t (Table 2) and on highway-eval at 5..10 t (Table 3), and
writes DIR/results.json, DIR/README.md (measured next to the paper), DIR/training.json and the
figures. Every evaluation unit (controller x seed x scenario, all masses in one vector env) is
cached in DIR/cache and training runs resume, so an interrupted reproduce picks up where it
stopped.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import json
import math
import os
import shutil
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from safeacc import __version__
from safeacc.errors import ConfigError
from safeacc.evaluate import TRACE_KEYS, plot_trace, positive_int, run_batch
from safeacc.io import atomic_savefig, atomic_write_text
from safeacc.pretrained import RL_CONTROLLERS, sha256_of, shipped_policies

CONTROLLERS = ("pid", *RL_CONTROLLERS)
# evaluation safety layer per controller, as in the paper's Table 2 ("Safety layer" row)
EVAL_FILTER: dict[str, str | None] = {"pid": None, "rl-ecbf": "ecbf", "rl-reward-shaping": None}
SCENARIOS = ("highway-eval", "urban-eval")
TABLE2_MASS_KG = 9000.0
MASSES_KG = (5000.0, 6000.0, 7000.0, 8000.0, 9000.0, 10000.0)
SWEEP_SCENARIO = "highway-eval"  # the paper's Table 3 (its 9 t column is Table 2's highway)

# the paper's numbers: (MPG, mean in-range gap [m])
PAPER_TABLE2 = {
    ("highway-eval", "pid"): (8.6, 95.0), ("highway-eval", "rl-ecbf"): (9.3, 74.0),
    ("highway-eval", "rl-reward-shaping"): (9.31, 73.0),
    ("urban-eval", "pid"): (6.8, 42.0), ("urban-eval", "rl-ecbf"): (7.35, 39.0),
    ("urban-eval", "rl-reward-shaping"): (7.38, 38.0),
}
# the paper's stated MPG gains over its PID [%] (they differ slightly from the ratios of its
# rounded MPG values, e.g. 9.3 / 8.6 = +8.1 % is printed as +8.31 %); quoted as printed
PAPER_GAIN2 = {("highway-eval", "rl-ecbf"): 8.31, ("highway-eval", "rl-reward-shaping"): 8.37,
               ("urban-eval", "rl-ecbf"): 7.9, ("urban-eval", "rl-reward-shaping"): 8.4}
PAPER_GAIN3 = dict(zip(MASSES_KG, (10.9, 11.6, 9.6, 8.3, 8.31, 7.6), strict=True))
PAPER_TABLE3 = {
    "rl-ecbf": dict(zip(MASSES_KG, ((10.58, 67.0), (10.38, 69.0), (9.99, 73.0), (9.61, 75.0),
                                    (9.3, 74.0), (8.95, 77.0)), strict=True)),
    "pid": dict(zip(MASSES_KG, ((9.54, 95.0), (9.3, 95.0), (9.11, 94.0), (8.87, 95.0),
                                (8.6, 95.0), (8.32, 96.0)), strict=True)),
}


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
        except (ValueError, KeyError, OSError):
            return None  # unreadable entry: evaluate again
        if saved.get("fingerprint") != self.fingerprint(unit):
            return None
        return saved["summaries"], trace

    def store(self, unit: Unit, summaries: list[dict[str, Any]],
              traces: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """Write a unit's result to the cache (trace first: the JSON marks it complete)."""
        cache = self.out / "cache" / f"{unit.key}.json"
        trace = traces[unit.masses.index(TABLE2_MASS_KG)]
        _atomic_savez(cache.with_suffix(".npz"), trace)
        atomic_write_text(cache, json.dumps({"fingerprint": self.fingerprint(unit),
                                             "summaries": summaries}, indent=1,
                                            default=_json_default) + "\n")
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
        traces = {u.key: done[u.key][1] for u in units}
        training = [training_summary(s) for s in self.sources]
        self.out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.out / "results.json",
                          json.dumps(rows, indent=1, default=_json_default) + "\n")
        atomic_write_text(self.out / "training.json",
                          json.dumps(training, indent=1, default=_json_default) + "\n")
        self.figures(traces)
        atomic_write_text(self.out / "README.md", report(rows, training, self.sources,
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
        for s in self.sources:
            if s.controller != "rl-ecbf":
                continue
            rl = traces[Unit(s.controller, s.seed, SWEEP_SCENARIO, ()).key]
            plot_trace(rl, self.out / f"fig3_highway_seed{s.seed}.png",
                       f"highway-eval, 9 t: RL+ECBF (seed {s.seed}) and PID",
                       others={"PID": pid} if pid is not None else None,
                       label=f"RL+ECBF seed {s.seed}")
        logs = {s: read_progress(s.progress) for s in self.sources if s.progress}
        if logs:
            plot_training(logs, self.out)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def evaluate_unit(unit: Unit, overrides: dict[str, Any] | None = None
                  ) -> tuple[list[dict[str, Any]], list[dict[str, np.ndarray]]]:
    """Run the unit's controller at all its masses in one vector env (deterministic eval:
    fixed initial gap, no noise; an RL policy acts with its mean torque and likeliest gear)."""
    from safeacc.envs.vector import TruckACCVecEnv

    vec: Any = TruckACCVecEnv(len(unit.masses), unit.scenario, **(overrides or {}))
    core = vec.core
    if EVAL_FILTER[unit.controller]:
        from safeacc.safety import SafetyFilterVec

        vec = SafetyFilterVec(vec, barrier=EVAL_FILTER[unit.controller])
    act: Callable[[np.ndarray], np.ndarray]
    if unit.controller == "pid":
        from safeacc.controllers.pid import PIDController

        pids = [PIDController(core) for _ in unit.masses]

        def act(obs: np.ndarray) -> np.ndarray:
            return np.stack([c.act(o, {}) for c, o in zip(pids, obs, strict=True)])
    else:
        import torch

        from safeacc.agents.hmpo import load_controller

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


# ---------------------------------------------------------------------------- training logs
def read_progress(path: Path | None) -> list[dict[str, Any]]:
    """progress.csv rows of a training run (numbers parsed; empty if there is no log)."""
    if path is None or not path.is_file():
        return []
    out = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            out.append({k: _number(v) for k, v in row.items()})
    return out


def _number(text: str | None) -> Any:
    try:
        x = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return text
    return int(x) if x.is_integer() and "." not in str(text) else x


def training_summary(source: PolicySource) -> dict[str, Any]:
    """Training-log totals of a policy: env steps (of its checkpoint), logged episodes,
    violations, collisions, filter interventions."""
    from safeacc.agents.hmpo import load_checkpoint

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


def plot_training(logs: dict[PolicySource, list[dict[str, Any]]], out: Path) -> None:
    """training_mpg.png (episode MPG vs env steps per training scenario) and
    training_violations.png (cumulative violations and collisions vs env steps)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = sorted({r["scenario"] for rows in logs.values() for r in rows})
    fig, axes = plt.subplots(1, max(len(scenarios), 1), figsize=(11, 4), squeeze=False)
    for k, (src, rows) in enumerate(logs.items()):
        for ax, sc in zip(axes[0], scenarios, strict=False):
            pts = [(r["step"], r["mpg"]) for r in rows if r["scenario"] == sc
                   and isinstance(r["mpg"], float | int) and math.isfinite(r["mpg"])]
            if not pts:
                continue
            x, y = np.array(pts).T
            w = max(1, min(10, len(y) // 5))
            smooth = np.convolve(y, np.ones(w) / w, mode="valid")
            ax.plot(x, y, ".", color=f"C{k}", alpha=0.25, ms=3)
            ax.plot(x[w - 1:], smooth, color=f"C{k}", lw=1.5,
                    label=f"{src.controller} seed {src.seed}")
            ax.set_title(f"training episodes: {sc}")
    for ax in axes[0]:
        ax.set_xlabel("env steps")
        ax.set_ylabel("episode MPG")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, out / "training_mpg.png")
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for k, (src, rows) in enumerate(logs.items()):
        if not rows:
            continue
        steps = np.array([r["step"] for r in rows])
        for ax, key in zip(axes, ("violations", "collisions"), strict=True):
            ax.step(steps, np.cumsum([r[key] for r in rows]), where="post", color=f"C{k}",
                    label=f"{src.controller} seed {src.seed}")
    for ax, key in zip(axes, ("violations (sim steps with z < z0)", "collisions"), strict=True):
        ax.set_xlabel("env steps")
        ax.set_ylabel(f"cumulative {key}")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_title("safety while training")
    fig.tight_layout()
    atomic_savefig(fig, out / "training_violations.png")
    plt.close(fig)


# ---------------------------------------------------------------------------- report
def _stats(values: Iterable[float]) -> tuple[float, float, int]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0, int(v.size)


def _fmt(mean: float, std: float, n: int, digits: int = 2) -> str:
    if n == 0:
        return "n/a"
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if n > 1 else "")


def _pick(rows: list[dict[str, Any]], table: str, controller: str, scenario: str,
          mass: float) -> list[dict[str, Any]]:
    return [r for r in rows if r["table"] == table and r["controller"] == controller
            and r["scenario"] == scenario and r["mass_kg"] == mass]


def gains(rows: list[dict[str, Any]], table: str = "2") -> dict[tuple[str, str, float], float]:
    """Measured MPG gain [%] of each RL controller's seed mean over the PID, by
    (controller, scenario, mass)."""
    out = {}
    for r in rows:
        if r["table"] != table or r["controller"] == "pid":
            continue
        key = (r["controller"], r["scenario"], r["mass_kg"])
        if key in out:
            continue
        pid = _pick(rows, table, "pid", r["scenario"], r["mass_kg"])
        rl = _pick(rows, table, r["controller"], r["scenario"], r["mass_kg"])
        if pid:
            out[key] = 100.0 * (_stats(x["mpg"] for x in rl)[0] / pid[0]["mpg"] - 1.0)
    return out


def report(rows: list[dict[str, Any]], training: list[dict[str, Any]],
           sources: list[PolicySource], overrides: dict[str, Any]) -> str:
    """DIR/README.md: Tables 2 and 3 measured (mean ± std over seeds) next to the paper's."""
    seeds = {c: sorted(s.seed for s in sources if s.controller == c) for c in RL_CONTROLLERS}
    origin = sorted({s.origin for s in sources}) or ["none"]
    g2, g3 = gains(rows, "2"), gains(rows, "3")
    lines = [
        "# safeacc reproduce: results",
        "",
        f"Written {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC by safeacc {__version__}; "
        f"policies: {', '.join(origin)}; seeds: "
        + "; ".join(f"{c} {v}" for c, v in seeds.items()) + ".",
        "Evaluation is deterministic (initial gap 1500 m, host and lead at standstill, no "
        "noise; RL acts with its mean torque and likeliest gear). RL+ECBF is evaluated with "
        "the ECBF filter, PID and RL with reward shaping without one, as in the paper's "
        "Table 2. Cells: measured (paper); mean ± std over seeds.",
    ]
    if overrides:
        lines.append(f"\n**Custom evaluation overrides** {overrides}: not the paper's "
                     "scenarios, so the paper columns do not apply.")
    lines += ["", "## Table 2: 9 t truck", "",
              "| controller | safety layer | highway MPG | gain vs PID | highway Z_ir [m] | "
              "urban MPG | gain vs PID | urban Z_ir [m] | violations | collisions |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for c in CONTROLLERS:
        cells = [c, EVAL_FILTER[c] or "-"]
        viol = coll = 0
        for sc in SCENARIOS:
            sel = _pick(rows, "2", c, sc, TABLE2_MASS_KG)
            viol += sum(r["violations"] for r in sel)
            coll += sum(r["collisions"] for r in sel)
            p_mpg, p_z = PAPER_TABLE2[(sc, c)]
            cells.append(f"{_fmt(*_stats(r['mpg'] for r in sel))} ({p_mpg:g})")
            if c == "pid":
                cells.append("-")
            else:
                p_gain = PAPER_GAIN2[(sc, c)]
                cells.append(f"{g2.get((c, sc, TABLE2_MASS_KG), float('nan')):+.1f} % "
                             f"({p_gain:+.1f} %)")
            cells.append(f"{_fmt(*_stats(r['mean_inrange_gap_m'] for r in sel), 0)} "
                         f"({p_z:g})")
        cells += [str(viol), str(coll)]
        lines.append("| " + " | ".join(cells) + " |")

    lines += ["", "## Where the fuel goes: Table 2 split by sensor range", "",
              "Out of range (gap > 350 m) every controller should cruise at v_set; in range it "
              "follows. Reward per agent step is the paper's (the shaping penalties included "
              "for reward shaping). Wheel energy (whole episode): what the powertrain put in "
              "and what the brakes (engine and service) took out again.", "",
              "| controller | scenario | time out of range | MPG out of range | MPG in range | "
              "reward/step out of range | reward/step in range | wheel energy in / braked MJ |",
              "|---|---|---|---|---|---|---|---|"]
    for c in CONTROLLERS:
        for sc in SCENARIOS:
            sel = _pick(rows, "2", c, sc, TABLE2_MASS_KG)
            if not sel:
                continue
            frac = _stats(100 * r["out_of_range_agent_steps"] / max(r["agent_steps"], 1)
                          for r in sel)
            cells = [c, sc, _fmt(*frac, 0) + " %"] + [
                _fmt(*_stats(r[k] for r in sel), d) for k, d in (
                    ("mpg_out_of_range", 2), ("mpg_in_range", 2),
                    ("reward_per_step_out_of_range", 3), ("reward_per_step_in_range", 3))]
            cells.append(" / ".join(_fmt(*_stats(r[k] for r in sel), 1)
                                    for k in ("traction_energy_mj", "braking_energy_mj")))
            lines.append("| " + " | ".join(cells) + " |")

    lines += ["", "## Table 3: highway-eval, mass sweep", "",
              "| controller | | " + " | ".join(f"{m / 1000:g} t" for m in MASSES_KG) + " |",
              "|---|---|" + "---|" * len(MASSES_KG)]
    for c in CONTROLLERS:
        paper = PAPER_TABLE3.get(c, {})
        mpg_cells, z_cells = [], []
        for m in MASSES_KG:
            sel = _pick(rows, "3", c, SWEEP_SCENARIO, m)
            p = paper.get(m)
            gain = "" if c == "pid" else f", {g3.get((c, SWEEP_SCENARIO, m), float('nan')):+.1f} %"
            p_gain = f", {PAPER_GAIN3[m]:+g} %" if c == "rl-ecbf" else ""
            mpg_cells.append(f"{_fmt(*_stats(r['mpg'] for r in sel))}{gain}"
                             + (f" ({p[0]:g}{p_gain})" if p else ""))
            z_cells.append(f"{_fmt(*_stats(r['mean_inrange_gap_m'] for r in sel), 0)}"
                           + (f" ({p[1]:g})" if p else ""))
        lines.append(f"| {c} | MPG | " + " | ".join(mpg_cells) + " |")
        lines.append(f"| {c} | Z_ir [m] | " + " | ".join(z_cells) + " |")

    lines += ["", "## Safety while training (training logs)", "",
              "| controller | seed | policy | env steps | episodes | violations | collisions | "
              "filter interventions |", "|---|---|---|---|---|---|---|---|"]
    for t in training:
        lines.append(f"| {t['controller']} | {t['seed']} | {t['checkpoint']} | "
                     f"{t.get('env_steps', 'n/a')} | {t['episodes']} | "
                     f"{t.get('violations', 'n/a')} | {t.get('collisions', 'n/a')} | "
                     f"{t.get('interventions', 'n/a')} |")

    lines += ["", "## Against the paper", ""] + comparison(rows, g2, g3)
    lines += ["", "## Files", "",
              "- `results.json`: one row per (table, scenario, controller, mass, seed).",
              "- `training.json`: the training-log totals above.",
              "- `fig3_highway_seed*.png`: gap, speeds and gear of RL+ECBF and PID on "
              "highway-eval at 9 t (the paper's Fig. 3).",
              "- `training_mpg.png`, `training_violations.png`: training curves.", ""]
    return "\n".join(lines)


def comparison(rows: list[dict[str, Any]], g2: dict[tuple[str, str, float], float],
               g3: dict[tuple[str, str, float], float]) -> list[str]:
    """Measured statements on how the results differ from the paper's, and why."""
    out = []
    for sc in SCENARIOS:
        pid = _pick(rows, "2", "pid", sc, TABLE2_MASS_KG)
        p_mpg = PAPER_TABLE2[(sc, "pid")][0]
        if pid:
            out.append(f"- PID on {sc}: {pid[0]['mpg']:.2f} MPG vs the paper's {p_mpg:g} "
                       f"({100 * (pid[0]['mpg'] / p_mpg - 1):+.1f} %), Z_ir "
                       f"{pid[0]['mean_inrange_gap_m']:.0f} m vs "
                       f"{PAPER_TABLE2[(sc, 'pid')][1]:g} m.")
        for c in RL_CONTROLLERS:
            g = g2.get((c, sc, TABLE2_MASS_KG))
            if g is None:
                continue
            p_gain = PAPER_GAIN2[(sc, c)]
            verdict = "beats" if g > 0 else "falls short of"
            out.append(f"- {c} {verdict} the PID on {sc}: {g:+.1f} % MPG (paper {p_gain:+.1f} %"
                       f", a shortfall of {p_gain - g:.1f} points)." if g < p_gain else
                       f"- {c} {verdict} the PID on {sc}: {g:+.1f} % MPG (paper {p_gain:+.1f} %).")
    ranges, energies = [], []
    for sc in SCENARIOS:  # RL+ECBF against the PID, per scenario: out of range, and energy
        pid = _pick(rows, "2", "pid", sc, TABLE2_MASS_KG)
        rl = _pick(rows, "2", "rl-ecbf", sc, TABLE2_MASS_KG)
        if not (pid and rl):
            continue
        # out of range the reward and MPG agree: cruise at v_set, cheaply
        r_rl = _stats(r["reward_per_step_out_of_range"] for r in rl)[0]
        m_rl = _stats(r["mpg_out_of_range"] for r in rl)[0]
        r_pid, m_pid = pid[0]["reward_per_step_out_of_range"], pid[0]["mpg_out_of_range"]
        ranges.append(f"- Out of range on {sc}, RL+ECBF earns {r_rl:.3f} reward per step at "
                      f"{m_rl:.2f} MPG, the PID {r_pid:.3f} at {m_pid:.2f}"
                      + (": there the policy is short of the reward's own optimum, not "
                         "trading fuel for reward." if r_rl < r_pid and m_rl < m_pid else "."))
        # energy cycled: speed put in and braked away again
        e_in, e_out = (_stats(r[k] for r in rl)[0]
                       for k in ("traction_energy_mj", "braking_energy_mj"))
        energies.append(f"- Wheel energy on {sc}: RL+ECBF puts {e_in:.1f} MJ in and brakes "
                        f"{e_out:.1f} MJ away, the PID {pid[0]['traction_energy_mj']:.1f} / "
                        f"{pid[0]['braking_energy_mj']:.1f} MJ"
                        + ("; every MJ braked away had to be bought with fuel first."
                           if e_out > pid[0]["braking_energy_mj"] else "."))
    out += ranges + energies
    sweep = [v for (c, _, _), v in g3.items() if c == "rl-ecbf"]
    if sweep:
        out.append(f"- Table 3: RL+ECBF vs PID over 5-10 t: {min(sweep):+.1f} % to "
                   f"{max(sweep):+.1f} % MPG (paper +7.6 % to +11.6 %); RL >= PID at "
                   f"{sum(v >= 0 for v in sweep)} of {len(sweep)} masses.")
    out += [
        "- Why the RL falls short here (measured, docs/agent.md sessions 2-5): the paper's "
        "reward (SPEC section 4) weighs speed tracking (0.675) and a short gap (0.325) far "
        "above fuel (0.175). In range the policy follows much closer than the PID (Z_ir "
        "above), which that reward pays for and which costs fuel: the PID itself earns more "
        "reward and less MPG as its headway shortens (`python scripts/reward_vs_headway.py`). "
        "The policy's gear head has collapsed to 'hold', so the gearbox shifts at the engine's "
        "speed limits (a local optimum: its torque head holds v_set only in the gear it cruises "
        "in, so the critic never sees an upshift pay; docs/agent.md session 5); "
        "`python scripts/gear_ablation.py CHECKPOINT` measures what the PID's "
        "fuel-optimal gear logic would give its torque. And training here is short and "
        "noisy: about a million env steps per hour-long run on two CPU cores, with eval MPG "
        "moving by 1-2 MPG between checkpoints 50 k env steps apart.",
        "- The PID is ours (SPEC section 7, docs/pid.md), tuned to the paper's gaps; it "
        "chooses the fuel-optimal gear at every step, which makes it a strong baseline "
        "in town (7.49 MPG against the paper's 6.8).",
        "- RL with reward shaping and RL+ECBF had different training budgets here: see the "
        "env steps in the training table.",
    ]
    return out


# ---------------------------------------------------------------------------- sources
def pretrained_sources(seeds: int | None) -> list[PolicySource]:
    """The shipped policies (the first `seeds` per controller, or all)."""
    out = []
    for controller in RL_CONTROLLERS:
        found = shipped_policies(controller)
        if not found:
            raise ConfigError(f"--pretrained: no shipped policy for {controller} in this "
                              "install")
        if seeds is not None and len(found) < seeds:
            raise ConfigError(f"--pretrained --seeds {seeds}: only {len(found)} shipped "
                              f"{controller} polic{'y' if len(found) == 1 else 'ies'}")
        for p in found[:seeds]:
            p.verify()
            out.append(PolicySource(controller, p.seed, p.path, p.progress, "shipped"))
    return out


def train_sources(out: Path, profile: str, seeds: int, steps: int | None,
                  show_progress: bool) -> list[PolicySource]:
    """Train (or resume, or reuse finished) runs DIR/runs/<controller>_seed<k>."""
    from safeacc.train import PROFILES, Trainer, build_run, list_checkpoints

    target = steps or int(PROFILES[profile]["steps"])
    sources = []
    for controller, safety in RL_CONTROLLERS.items():
        for seed in range(seeds):
            run = out / "runs" / f"{controller}_seed{seed}"
            done = run / "done.json"
            finished = 0
            if done.is_file():
                try:
                    finished = int(json.loads(done.read_text())["env_steps"])
                except (ValueError, KeyError, TypeError):
                    finished = 0
            if finished < target:
                resume = bool(list_checkpoints(run)) if run.exists() else False
                if run.exists() and not resume:  # started, killed before its first checkpoint
                    shutil.rmtree(run)
                args = argparse.Namespace(out=str(run), resume=resume, safety=safety,
                                          profile=profile, seed=seed, scenario=None,
                                          steps=target, checkpoint_every=None, set=[],
                                          agent="hmpo")
                settings, config = build_run(args)
                if show_progress:
                    print(f"training {controller} seed {seed} ({profile}, "
                          f"{settings.steps} env steps) -> {run}")
                result = Trainer(run, settings, config, resume=resume,
                                 show_progress=show_progress).run()
                atomic_write_text(done, json.dumps(result, default=float) + "\n")
            sources.append(PolicySource(controller, seed, run / "policy.pt",
                                        run / "progress.csv", "trained"))
    return sources


# ---------------------------------------------------------------------------- CLI
def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="the paper's Tables 2 and 3 and Fig. 3, from "
                       "training runs or the shipped policies")
    p.add_argument("--profile", choices=("quick", "paper"), default="paper",
                   help="training profile (ignored with --pretrained; default paper)")
    p.add_argument("--seeds", type=positive_int, default=None, metavar="N",
                   help="seeds per RL controller (default: 3 when training, all shipped "
                   "with --pretrained)")
    p.add_argument("--steps", type=positive_int, default=None, metavar="N",
                   help="env steps per training run (default: the profile's)")
    p.add_argument("--pretrained", action="store_true",
                   help="evaluate the shipped policies instead of training (about a minute)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="evaluation processes (default: the CPU count, at most 4)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} exists and is not a directory")
    show = not args.no_progress
    if args.pretrained:
        sources = pretrained_sources(args.seeds)
    else:
        sources = train_sources(out, args.profile, args.seeds or 3, args.steps, show)
    jobs = args.jobs or max(1, min(4, os.cpu_count() or 1))
    rep = Reproduction(out, sources, show_progress=show, jobs=jobs)
    rep.run()
    text = (out / "README.md").read_text()
    print(text[text.index("## Table 2"):text.index("## Safety while training")].rstrip())
    print(f"wrote {out}/README.md, results.json, training.json and figures "
          f"({rep.stats['evaluated']} units evaluated, {rep.stats['reused']} reused)")
    return 0
