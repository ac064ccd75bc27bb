"""DIR/summary.json and DIR/summary.md of a sweep: per trial the final and the selected
checkpoint's validation and evaluation (MPG, Z_ir, violations, collisions) and the training
totals; per group (every axis but the seed) mean and sample std over the seeds."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.io import atomic_write_json, atomic_write_text
from safeacc.sweep.evaluation import EVAL_SCENARIOS
from safeacc.sweep.grid import TrialSpec

SHORT = {"highway-eval": "hwy", "urban-eval": "urb"}


def trial_metrics(record: dict[str, Any]) -> dict[str, Any]:
    """Flat numbers of one trial: training totals, and per checkpoint kind (final, selected)
    the validation MPG and per evaluation scenario MPG, Z_ir, violations and collisions."""
    done, ev = record.get("done") or {}, record.get("eval") or {}
    out: dict[str, Any] = {"env_steps": done.get("env_steps"),
                           "train_violations": done.get("violations"),
                           "train_collisions": done.get("collisions")}
    for kind in ("final", "selected"):
        block = ev.get(kind)
        if not block:
            continue
        out[f"{kind}_checkpoint"] = block["checkpoint"]
        out[f"{kind}_val_mpg"] = block["mpg"]
        out[f"{kind}_val_collisions"] = block["collisions"]
        for sc in EVAL_SCENARIOS:
            e = block["eval"][sc]
            pre = f"{kind}_{SHORT[sc]}"
            out[f"{pre}_mpg"] = e["mpg"]
            out[f"{pre}_zir_m"] = e["mean_inrange_gap_m"]
            out[f"{pre}_violations"] = e["violations"]
            out[f"{pre}_collisions"] = e["collisions"]
    return out


def _mean_std(values: list[Any]) -> dict[str, float | None]:
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not xs:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(np.mean(xs)), "std": float(np.std(xs, ddof=1)) if len(xs) > 1
            else None, "n": len(xs)}


def build_summary(trials: Sequence[tuple[TrialSpec, Path]], records: Sequence[dict[str, Any]],
                  eval_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The summary of a sweep's records (in the order of `trials`); `eval_overrides` (e.g. the
    `--eval-cycle` lead) are recorded, since they change what "hwy" and "urb" drove."""
    rows = []
    for (spec, run), rec in zip(trials, records, strict=True):
        rows.append({**spec.to_dict(), "run": str(run), "error": rec.get("error"),
                     **trial_metrics(rec)})
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(row["group"], []).append(row)
    keys = dict.fromkeys(k for row in rows for k in row)  # every row's, in first-seen order
    numeric = [k for k in keys if k == "env_steps" or k.endswith(("_mpg", "_zir_m",
                                                                   "_violations", "_collisions"))]
    out_groups = []
    for name, members in groups.items():
        first = members[0]
        out_groups.append({"group": name, "safety": first["safety"], "reward": first["reward"],
                           "mass_kg": first["mass_kg"],
                           "seeds": [m["seed"] for m in members if not m["error"]],
                           **{k: _mean_std([m.get(k) for m in members]) for k in numeric}})
    return {"trials": rows, "groups": out_groups, "eval_overrides": dict(eval_overrides or {}),
            "std": "sample standard deviation over seeds (ddof=1; none with one seed)"}


def _fmt(cell: dict[str, Any] | None, digits: int) -> str:
    if not cell or cell.get("mean") is None:
        return "-"
    if cell.get("std") is None:
        return f"{cell['mean']:.{digits}f}"
    return f"{cell['mean']:.{digits}f} ± {cell['std']:.{digits}f}"


def _num(v: Any, digits: int) -> str:
    return "-" if v is None else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))


def markdown(summary: dict[str, Any]) -> str:
    """summary.md: a table per checkpoint kind over groups, then one row per trial."""
    lines = ["# Sweep summary", "",
             "Per group: mean ± sample std over seeds. *final*: the newest checkpoint; "
             "*selected*: the pick of `safeacc.selection` (fewest validation collisions, then "
             "the highest validation MPG, on validation episodes of the training scenarios). "
             "Evaluation: highway-eval (hwy) and urban-eval (urb) at the trial's mass (9 t by "
             "default); Z_ir = mean in-range gap.", ""]
    if summary.get("eval_overrides"):
        over = ", ".join(f"{k} = {v}" for k, v in summary["eval_overrides"].items())
        lines[-1:-1] = ["", f"**Validation and evaluation overridden**: {over} (the lead of "
                            "every validation and eval episode; hwy / urb keep their other "
                            "settings)."]
    cols = ["val MPG", "hwy MPG", "hwy Z_ir m", "urb MPG", "urb Z_ir m", "eval viol",
            "eval coll"]
    for kind in ("selected", "final"):
        lines += [f"## Groups, {kind} checkpoint", "",
                  "| group | seeds | " + " | ".join(cols) + " |",
                  "|---|---|" + "---|" * len(cols)]
        for g in summary["groups"]:
            cells = [_fmt(g.get(f"{kind}_val_mpg"), 2), _fmt(g.get(f"{kind}_hwy_mpg"), 2),
                     _fmt(g.get(f"{kind}_hwy_zir_m"), 1), _fmt(g.get(f"{kind}_urb_mpg"), 2),
                     _fmt(g.get(f"{kind}_urb_zir_m"), 1)]
            viol = [g.get(f"{kind}_{s}_violations") for s in ("hwy", "urb")]
            coll = [g.get(f"{kind}_{s}_collisions") for s in ("hwy", "urb")]
            cells += [_fmt(_sum(viol), 1), _fmt(_sum(coll), 1)]
            seeds = ",".join(map(str, g["seeds"])) or "-"
            lines.append(f"| {g['group']} | {seeds} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Trials", "",
              "| trial | env steps | train viol | train coll | final | val MPG | hwy MPG | "
              "urb MPG | selected | val MPG | hwy MPG | urb MPG | error |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in summary["trials"]:
        cells = [t["name"], _num(t.get("env_steps"), 0), _num(t.get("train_violations"), 0),
                 _num(t.get("train_collisions"), 0)]
        for kind in ("final", "selected"):
            cells += [str(t.get(f"{kind}_checkpoint", "-")), _num(t.get(f"{kind}_val_mpg"), 2),
                      _num(t.get(f"{kind}_hwy_mpg"), 2), _num(t.get(f"{kind}_urb_mpg"), 2)]
        cells.append(" ".join(str(t["error"]).split())[:80] if t["error"] else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _sum(cells: list[dict[str, Any] | None]) -> dict[str, Any] | None:
    """Violations (or collisions) over both evaluation scenarios, mean per seed."""
    if not all(c and c.get("mean") is not None for c in cells):
        return None
    return {"mean": sum(c["mean"] for c in cells if c), "std": None}


def write_summary(out: Path, trials: Sequence[tuple[TrialSpec, Path]],
                  records: Sequence[dict[str, Any]], eval_overrides: dict[str, Any] | None = None
                  ) -> dict[str, Any]:
    """Write DIR/summary.json and DIR/summary.md (atomically) and return the summary."""
    summary = build_summary(trials, records, eval_overrides)
    atomic_write_json(out / "summary.json", summary, indent=1)
    atomic_write_text(out / "summary.md", markdown(summary))
    return summary
