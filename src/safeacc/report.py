"""DIR/README.md of `safeacc reproduce`: Tables 2 and 3 as measured (mean ± std over seeds) next
to the paper's numbers, and statements computed from those results (nothing hard-coded but the
paper's own numbers)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from datetime import datetime, timezone
from typing import Any

import numpy as np

from safeacc import __version__
from safeacc.constants import EVAL_INITIAL_GAP_M, EVAL_MASS_KG, EVAL_MASSES_KG, SENSOR_RANGE_M
from safeacc.pretrained import RL_CONTROLLERS as TRAINING_SAFETY

RL_CONTROLLERS = tuple(TRAINING_SAFETY)
BOUND = "dp-bound"  # the fuel-optimal bound with perfect preview (safeacc.bound)
BOUND_ECBF = "dp-bound-ecbf"  # the same behind the paper's ECBF filter (Table 2 only)
BOUNDS = (BOUND, BOUND_ECBF)
CONTROLLERS = ("pid", *RL_CONTROLLERS, *BOUNDS)
# evaluation safety layer per controller, as in the paper's Table 2 ("Safety layer" row): the
# filter it was trained with
EVAL_FILTER: dict[str, str | None] = {"pid": None, BOUND: None, BOUND_ECBF: "ecbf", **{
    c: "ecbf" if mode == "ecbf" else None for c, mode in TRAINING_SAFETY.items()}}
SCENARIOS = ("highway-eval", "urban-eval")
TABLE2_MASS_KG = EVAL_MASS_KG
MASSES_KG = EVAL_MASSES_KG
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


def _stats(values: Iterable[float | None]) -> tuple[float, float, int, int]:
    """(mean, sample std, how many were finite, how many there were): an undefined value (a
    seed never in sensor range) is left out of the mean, and `_fmt` says so."""
    given = list(values)
    v = np.array([x for x in given if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return float("nan"), float("nan"), 0, len(given)
    return (float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0, int(v.size),
            len(given))


def _fmt(mean: float, std: float, n: int, total: int, digits: int = 2) -> str:
    """mean ± std; "(n=k)" when only k of the seeds had a defined value."""
    if n == 0:
        return "n/a"
    return (f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if n > 1 else "")
            + (f" (n={n})" if n < total else ""))


def _pick(rows: Sequence[dict[str, Any]], table: str, controller: str, scenario: str,
          mass: float) -> list[dict[str, Any]]:
    return [r for r in rows if r["table"] == table and r["controller"] == controller
            and r["scenario"] == scenario and r["mass_kg"] == mass]


def gains(rows: Sequence[dict[str, Any]], table: str = "2") -> dict[tuple[str, str, float], float]:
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


def headroom(rows: Sequence[dict[str, Any]], table: str = "2"
             ) -> dict[tuple[str, str, float], float]:
    """Share of the bound's headroom each controller captures, (MPG - PID) / (bound - PID),
    by (controller, scenario, mass): 0 is the PID's MPG, 1 the bound's."""
    out = {}
    for r in rows:
        if r["table"] != table or r["controller"] in ("pid", BOUND):
            continue
        key = (r["controller"], r["scenario"], r["mass_kg"])
        pid = _pick(rows, table, "pid", r["scenario"], r["mass_kg"])
        bound = _pick(rows, table, BOUND, r["scenario"], r["mass_kg"])
        if key in out or not (pid and bound) or bound[0]["mpg"] <= pid[0]["mpg"]:
            continue
        mpg = _stats(x["mpg"] for x in _pick(rows, table, *key))[0]
        out[key] = (mpg - pid[0]["mpg"]) / (bound[0]["mpg"] - pid[0]["mpg"])
    return out


def report(rows: Sequence[dict[str, Any]], training: Sequence[dict[str, Any]],
           seeds: Mapping[str, Sequence[int]], origin: Sequence[str],
           overrides: Mapping[str, Any]) -> str:
    """DIR/README.md: Tables 2 and 3 measured (mean ± std over seeds) next to the paper's;
    `seeds` per RL controller, `origin` of the policies ("shipped", "trained")."""
    origin = list(origin) or ["none"]
    g2, g3 = gains(rows, "2"), gains(rows, "3")
    lines = [
        "# safeacc reproduce: results",
        "",
        f"Written {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC by safeacc {__version__}; "
        f"policies: {', '.join(origin)}; seeds: "
        + "; ".join(f"{c} {v}" for c, v in seeds.items()) + ".",
        f"Evaluation is deterministic (initial gap {EVAL_INITIAL_GAP_M:g} m, host and lead at "
        "standstill, no "
        "noise; RL acts with its mean torque and likeliest gear). RL+ECBF is evaluated with "
        "the ECBF filter, PID and RL with reward shaping without one, as in the paper's "
        "Table 2. Cells: measured (paper); mean ± sample std over seeds, with n=k where only "
        "k seeds had the value defined; violations and collisions: totals over seeds and both "
        "scenarios.",
    ]
    if overrides:
        lines.append(f"\n**Custom evaluation overrides** {overrides}: not the paper's "
                     "scenarios, so the paper columns do not apply.")
    h2 = headroom(rows, "2")
    present = [c for c in CONTROLLERS if _pick(rows, "2", c, SCENARIOS[0], TABLE2_MASS_KG)]
    lines += ["", "## Table 2: 9 t truck", "",
              f"`{BOUND}` is the fuel-optimal bound with perfect preview, never further behind "
              "the lead than the PID (docs/bound.md); headroom = (MPG - PID) / (bound - PID), "
              "the share of what any controller could win that a controller captures. "
              f"`{BOUND_ECBF}` is the same optimum behind the ECBF filter (never further behind "
              "than the PID behind it): what any controller behind that filter could win.", "",
              "| controller | safety layer | highway MPG | gain vs PID | headroom | "
              "highway Z_ir [m] | urban MPG | gain vs PID | headroom | urban Z_ir [m] | "
              "return highway / urban | violations (sum) | collisions (sum) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in present:
        cells = [c, EVAL_FILTER.get(c) or "-"]
        viol = coll = 0
        returns = []
        for sc in SCENARIOS:
            sel = _pick(rows, "2", c, sc, TABLE2_MASS_KG)
            viol += sum(int(r["violations"] or 0) for r in sel)
            coll += sum(int(r["collisions"] or 0) for r in sel)
            p_mpg, p_z = PAPER_TABLE2.get((sc, c), (None, None))
            cells.append(f"{_fmt(*_stats(r['mpg'] for r in sel))}"
                         + (f" ({p_mpg:g})" if p_mpg else ""))
            if c == "pid":
                cells.append("-")
            else:
                p_gain = PAPER_GAIN2.get((sc, c))
                cells.append(f"{g2.get((c, sc, TABLE2_MASS_KG), float('nan')):+.1f} %"
                             + (f" ({p_gain:+g} %)" if p_gain else ""))
            share = h2.get((c, sc, TABLE2_MASS_KG))
            cells.append("0 %" if c == "pid" else "100 %" if c == BOUND else
                         "n/a" if share is None else f"{100 * share:.0f} %")
            cells.append(f"{_fmt(*_stats(r['mean_inrange_gap_m'] for r in sel), 0)}"
                         + (f" ({p_z:g})" if p_z else ""))
            returns.append(_fmt(*_stats(r.get("episode_return") for r in sel), 0))
        cells += [" / ".join(returns), str(viol), str(coll)]
        lines.append("| " + " | ".join(cells) + " |")

    lines += ["", "## Where the fuel goes: Table 2 split by sensor range", "",
              f"Out of range (gap > {SENSOR_RANGE_M:g} m) every controller should cruise at "
              "v_set; in range it "
              "follows. Reward per agent step is the paper's for every controller. Wheel "
              "energy (whole episode): what the powertrain put in "
              "and what the brakes (engine and service) took out again.", "",
              "| controller | scenario | time out of range | MPG out of range | MPG in range | "
              "reward/step out of range | reward/step in range | wheel energy in / braked MJ |",
              "|---|---|---|---|---|---|---|---|"]
    for c in present:
        for sc in SCENARIOS:
            sel = _pick(rows, "2", c, sc, TABLE2_MASS_KG)
            if not sel or c in BOUNDS:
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
    for c in present:
        if c == BOUND_ECBF:  # Table 2 only
            continue
        paper = PAPER_TABLE3.get(c, {})
        mpg_cells, z_cells = [], []
        for m in MASSES_KG:
            sel = _pick(rows, "3", c, SWEEP_SCENARIO, m)
            p = paper.get(m)
            g = g3.get((c, SWEEP_SCENARIO, m))
            gain = "" if c == "pid" or g is None else f", {g:+.1f} %"
            p_gain3 = f", {PAPER_GAIN3[m]:+g} %" if c == "rl-ecbf" else ""
            mpg_cells.append(f"{_fmt(*_stats(r['mpg'] for r in sel))}{gain}"
                             + (f" ({p[0]:g}{p_gain3})" if p else ""))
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

    lines += ["", "## Against the paper", ""] + comparison(rows, training, g2, g3)
    lines += ["", "## Files", "",
              "- `results.json`: one row per (table, scenario, controller, mass, seed).",
              "- `training.json`: the training-log totals above.",
              "- `fig3_highway_seed*.png`: gap, speeds and gear of RL+ECBF and PID on "
              "highway-eval at 9 t (the paper's Fig. 3).",
              "- `training_mpg.png`, `training_violations.png`: training curves.", ""]
    return "\n".join(lines)


def comparison(rows: Sequence[dict[str, Any]], training: Sequence[dict[str, Any]],
               g2: Mapping[tuple[str, str, float], float],
               g3: Mapping[tuple[str, str, float], float]) -> list[str]:
    """Measured statements on how the results differ from the paper's and from the bound
    (computed from the rows only)."""
    out = []
    h2 = headroom(rows, "2")
    for sc in SCENARIOS:
        pid = _pick(rows, "2", "pid", sc, TABLE2_MASS_KG)
        p_mpg = PAPER_TABLE2[(sc, "pid")][0]
        if pid:
            out.append(f"- PID on {sc}: {pid[0]['mpg']:.2f} MPG vs the paper's {p_mpg:g} "
                       f"({100 * (pid[0]['mpg'] / p_mpg - 1):+.1f} %), Z_ir "
                       f"{pid[0]['mean_inrange_gap_m']:.0f} m vs "
                       f"{PAPER_TABLE2[(sc, 'pid')][1]:g} m.")
        bound = _pick(rows, "2", BOUND, sc, TABLE2_MASS_KG)
        if pid and bound:
            out.append(f"- The bound with perfect preview on {sc}: {bound[0]['mpg']:.2f} MPG, "
                       f"{g2.get((BOUND, sc, TABLE2_MASS_KG), float('nan')):+.1f} % over the "
                       "PID: what any controller could win there.")
        behind = _pick(rows, "2", BOUND_ECBF, sc, TABLE2_MASS_KG)
        share = h2.get((BOUND_ECBF, sc, TABLE2_MASS_KG))
        if behind and share is not None:
            out.append(f"- Behind the ECBF filter the bound on {sc} is {behind[0]['mpg']:.2f} "
                       f"MPG, {100 * share:.0f} % of that headroom: the most a controller "
                       "behind the filter captures without following further back than the PID "
                       "does behind it (docs/bound.md).")
        for c in RL_CONTROLLERS:
            g = g2.get((c, sc, TABLE2_MASS_KG))
            if g is None:
                continue
            p_gain = PAPER_GAIN2.get((sc, c))
            verdict = "beats" if g > 0 else "falls short of"
            paper = "" if p_gain is None else (
                f" (paper {p_gain:+g} %, a shortfall of {p_gain - g:.1f} points)"
                if g < p_gain else f" (paper {p_gain:+g} %)")
            share = h2.get((c, sc, TABLE2_MASS_KG))
            cap = "" if share is None else f", {100 * share:.0f} % of the bound's headroom"
            out.append(f"- {c} {verdict} the PID on {sc}: {g:+.1f} % MPG{paper}{cap}.")
    ranges, energies, objective = [], [], []
    for c in RL_CONTROLLERS:
        for sc in SCENARIOS:
            pid = _pick(rows, "2", "pid", sc, TABLE2_MASS_KG)
            rl = _pick(rows, "2", c, sc, TABLE2_MASS_KG)
            if not (pid and rl):
                continue
            p = pid[0]
            ret = _stats(r["episode_return"] for r in rl)[0]
            z_rl = _stats(r["mean_inrange_gap_m"] for r in rl)[0]
            objective.append(
                f"- On {sc}, {c}'s episode return is {ret:.0f} against the PID's "
                f"{p['episode_return']:.0f} ({'more' if ret > p['episode_return'] else 'less'}; "
                f"every return here is the paper reward's), "
                f"following at a mean in-range gap of {z_rl:.0f} m where the PID keeps "
                f"{p['mean_inrange_gap_m']:.0f} m.")
            r_rl = _stats(r["reward_per_step_out_of_range"] for r in rl)[0]
            m_rl = _stats(r["mpg_out_of_range"] for r in rl)[0]
            r_pid, m_pid = p["reward_per_step_out_of_range"], p["mpg_out_of_range"]
            ranges.append(f"- Out of range on {sc}, {c} earns {r_rl:.3f} reward per step at "
                          f"{m_rl:.2f} MPG, the PID {r_pid:.3f} at {m_pid:.2f}"
                          + (": there the policy is short of the reward's own optimum, not "
                             "trading fuel for reward." if r_rl < r_pid and m_rl < m_pid
                             else "."))
            e_in, e_out = (_stats(r[k] for r in rl)[0]
                           for k in ("traction_energy_mj", "braking_energy_mj"))
            energies.append(f"- Wheel energy on {sc}: {c} puts {e_in:.1f} MJ in and brakes "
                            f"{e_out:.1f} MJ away, the PID {p['traction_energy_mj']:.1f} / "
                            f"{p['braking_energy_mj']:.1f} MJ"
                            + ("; every MJ braked away had to be bought with fuel first."
                               if e_out > p["braking_energy_mj"] else "."))
    out += objective + ranges + energies
    for c in RL_CONTROLLERS:
        sweep = [v for (k, _, _), v in g3.items() if k == c]
        if sweep:
            paper = " (paper +7.6 % to +11.6 %)" if c == "rl-ecbf" else ""
            out.append(f"- Table 3: {c} vs PID over 5-10 t: {min(sweep):+.1f} % to "
                       f"{max(sweep):+.1f} % MPG{paper}; >= PID at "
                       f"{sum(v >= 0 for v in sweep)} of {len(sweep)} masses.")
    budgets = {c: [t.get("env_steps") for t in training if t["controller"] == c]
               for c in RL_CONTROLLERS}
    if any(budgets.values()):
        out.append("- Env steps of training at the evaluated checkpoints (per seed): " + "; ".join(
            f"{c} {', '.join(f'{b:,}' for b in v if b is not None) or 'n/a'}"
            for c, v in budgets.items() if v) + ".")
    return out
