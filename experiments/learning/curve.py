"""Learning curves on the evaluation scenarios, measured after training (issue 16's "time to
the first checkpoint that beats the PID"): every kept policy snapshot of each run
(RUN/policies/policy_<step>.pt) on highway-eval and urban-eval at 9 t, deterministic, as the
sweep evaluates (`safeacc.sweep.evaluation.eval_checkpoint`, paper reward), next
to the PID and the bound with perfect preview. Each snapshot runs behind its own run's filter
(gains included), as the sweep's evaluation does; `reproduce` (Table 2) and return_terms.py
put every policy behind the default ECBF, which differs only for runs trained with
`--filter-set`. Reads; never selects: the pick stays `safeacc select` on validation episodes
of the training scenarios.

    python experiments/learning/curve.py RUN [RUN ...] [--every 2] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from safeacc.agents.checkpoint import load_checkpoint
from safeacc.boundtable import load, shipped_path
from safeacc.constants import EVAL_MASS_KG
from safeacc.io import atomic_write_json
from safeacc.reproduce import Unit, evaluate_unit
from safeacc.sweep.evaluation import EVAL_KEYS, EVAL_SCENARIOS, eval_checkpoint
from safeacc.training.progress import list_policies, snapshot_step


def pid_reference(overrides: Mapping[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    """The PID on each eval scenario at 9 t: reproduce's Table 2 unit (paper reward)."""
    out = {}
    for scenario in EVAL_SCENARIOS:
        (s,), _ = evaluate_unit(Unit("pid", None, scenario, (EVAL_MASS_KG,)), dict(overrides or {}))
        out[scenario] = {k: s[k] for k in EVAL_KEYS}
    return out


def bound_mpg() -> dict[str, float]:
    rows = load(shipped_path())
    if rows is None:
        raise SystemExit("the shipped bound is stale: python tools/ship_bound.py")
    return {r["scenario"]: float(r["mpg"]) for r in rows
            if r["mass_kg"] == EVAL_MASS_KG and r["filter"] == "none"}


def wall_at(run: Path, step: int) -> float | None:
    """Training wall time (s) of the last episode row at or before `step` (a lower bound)."""
    with open(run / "progress.csv", newline="") as fh:
        before = [float(r["wall_time_s"]) for r in csv.DictReader(fh) if int(r["step"]) <= step]
    return max(before) if before else None


def curve(run: Path, pid: Mapping[str, Mapping[str, Any]], bound: Mapping[str, float],
          every: int = 1, overrides: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """Every `every`-th policy snapshot of `run` (counted back from the newest) on the eval
    scenarios, with its share of the bound's headroom over the PID and whether it beats it."""
    rows = []
    for path in list_policies(run)[::-1][::every][::-1]:
        ev = eval_checkpoint(path, None, overrides)
        step = snapshot_step(path)
        # the snapshot's own clock; a copy of an older trainer's policy.pt has none: then the
        # last episode row before it
        wall = load_checkpoint(path)["trainer"].get("wall_time_s") or wall_at(run, step)
        share = {sc: (ev[sc]["mpg"] - pid[sc]["mpg"]) / (bound[sc] - pid[sc]["mpg"])
                 for sc in EVAL_SCENARIOS}
        rows.append({
            "step": step, "wall_time_s": wall, "eval": ev, "share": share,
            "beats_pid_return": all(ev[sc]["episode_return"] >= pid[sc]["episode_return"]
                                    for sc in EVAL_SCENARIOS),
            "beats_pid_mpg": all(ev[sc]["mpg"] >= pid[sc]["mpg"] for sc in EVAL_SCENARIOS)})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+")
    p.add_argument("--every", type=int, default=1, help="evaluate every N-th snapshot")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    torch.set_num_threads(1)
    pid, bound = pid_reference(), bound_mpg()
    print("PID: " + ", ".join(f"{sc} MPG {pid[sc]['mpg']:.3f} return "
                              f"{pid[sc]['episode_return']:.0f} gap "
                              f"{pid[sc]['mean_inrange_gap_m']:.1f}" for sc in EVAL_SCENARIOS))
    print("bound MPG: " + ", ".join(f"{sc} {bound[sc]:.3f}" for sc in EVAL_SCENARIOS))
    report: dict[str, Any] = {"pid": pid, "bound_mpg": bound, "runs": {}}
    for run in a.runs:
        print(f"\n{run.name}\n{'step':>8s} {'wall min':>8s}  "
              + "  ".join(f"{sc[:7] + ' MPG/ret/gap/share':>28s}" for sc in EVAL_SCENARIOS)
              + "  beats PID (return, MPG)")
        rows = curve(run, pid, bound, a.every)
        for r in rows:
            ev, share = r["eval"], r["share"]
            cells = "  ".join(f"{ev[sc]['mpg']:6.2f}/{ev[sc]['episode_return']:6.0f}/"
                              f"{ev[sc]['mean_inrange_gap_m']:5.1f}/{share[sc]:+6.2f}"
                              f"{'!' if ev[sc]['violations'] or ev[sc]['collisions'] else ' '}"
                              for sc in EVAL_SCENARIOS)
            print(f"{r['step']:8d} {(r['wall_time_s'] or 0) / 60:8.1f}  {cells}  "
                  f"{int(r['beats_pid_return'])} {int(r['beats_pid_mpg'])}")
        for key, what in (("beats_pid_return", "return"), ("beats_pid_mpg", "MPG")):
            first = next((r for r in rows if r[key]), None)
            print(f"first snapshot beating the PID's {what} on both eval scenarios: "
                  + (f"{first['step']} env steps, {(first['wall_time_s'] or 0) / 60:.0f} min"
                     if first else "none"))
        report["runs"][str(run)] = rows
    if a.json:
        atomic_write_json(a.json, report)


if __name__ == "__main__":
    main()
