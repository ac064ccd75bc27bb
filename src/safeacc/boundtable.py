"""The `dp-bound` rows of `safeacc reproduce`: the fuel-optimal bound with perfect preview
(`safeacc.bound`, reference the unfiltered PID) on the Table 2 / Table 3 episodes, and the
`dp-bound-ecbf` rows of Table 2: the same behind the paper's ECBF filter (reference the PID
behind it), what any controller behind that filter could win.

Computing them takes minutes, so their results ship as package data
(`data/bound/dp_bound.json`) with a fingerprint of the code and inputs that produced them; a
reproduce whose fingerprint differs (the physics, a cycle, the PID or the bound changed)
computes them again into its cache, as do `--recompute-bound` and `tools/ship_bound.py`, which
rewrites the package data.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

from safeacc.constants import EVAL_MASS_KG, EVAL_MASSES_KG
from safeacc.io import atomic_write_json

SHIPPED = "dp_bound.json"
# what the bound depends on: its own code and this module's cases and settings, the plant,
# the env, the reference (PID), the data
INPUTS = ("bound", "boundtable.py", "truck.py", "truck_params.py", "cycles.py", "constants.py",
          "envs/core.py", "envs/acc.py", "envs/actions.py", "envs/observation.py",
          "envs/scenarios.py", "shifting.py", "controllers", "rollout.py", "metrics.py",
          "safety/barriers.py", "safety/admissible.py", "data/cycles", "data/trucks")
# (scenario, mass, filter) of Table 2 (both scenarios at 9 t, plant and behind the ECBF) and
# Table 3 (highway-eval, 5-10 t, plant)
CASES = (tuple(("highway-eval", m, "none") for m in EVAL_MASSES_KG)
         + (("urban-eval", EVAL_MASS_KG, "none"), ("highway-eval", EVAL_MASS_KG, "ecbf"),
            ("urban-eval", EVAL_MASS_KG, "ecbf")))


@functools.lru_cache(maxsize=1)
def fingerprint() -> str:
    """sha256 over the files the bound's results depend on (see INPUTS)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in INPUTS:
        p = root / name
        files = sorted(p.rglob("*")) if p.is_dir() else [p]
        for f in files:
            if f.is_file() and f.suffix in (".py", ".csv", ".json"):
                h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def compute_rows(progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Solve the bound on every case (about ten minutes on 2 cores)."""
    from safeacc.bound import compute_bound
    from safeacc.envs.scenarios import get_scenario

    rows = []
    for scenario, mass, filt in CASES:
        if progress is not None:
            progress(f"{scenario} {mass:g} kg" + (" behind the ECBF" if filt == "ecbf" else ""))
        res = compute_bound(replace(get_scenario(scenario), mass_kg=mass), "pid",
                            filter_name=filt, scenario_name=scenario).as_json()
        rows.append({"scenario": scenario, "mass_kg": mass, "filter": filt, "mpg": res["mpg"],
                     "mean_inrange_gap_m": res["mean_inrange_gap_m"],
                     "fuel_kg": res["fuel_kg"], "distance_m": res["distance_m"],
                     "violations": res["resimulated_violations"],
                     "collisions": res["resimulated_collisions"],
                     "min_gap_m": res["resimulated_min_gap_m"],
                     "resimulated_mpg": res["resimulated_mpg"],
                     "reference_mpg": res["reference_mpg"], "grid": res["grid"]})
    return rows


def load(path: Path) -> list[dict[str, Any]] | None:
    """The rows of a bound file if it was computed with today's fingerprint."""
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if saved.get("fingerprint") != fingerprint():
        return None
    rows = saved.get("rows")
    if not isinstance(rows, list) or [(r.get("scenario"), r.get("mass_kg"), r.get("filter"))
                                      for r in rows] != [tuple(c) for c in CASES]:
        return None
    return rows


def shipped_path() -> Path:
    return Path(str(resources.files("safeacc") / "data" / "bound" / SHIPPED))


def write(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    atomic_write_json(path, {"fingerprint": fingerprint(), "cases": [list(c) for c in CASES],
                             "rows": list(rows)})


def bound_rows(cache: Path, recompute: bool = False,
               progress: Callable[[str], None] | None = None) -> tuple[list[dict[str, Any]], str]:
    """(rows, where they came from): the shipped results when their fingerprint matches,
    else (or with `recompute`) the cache's, else computed now and cached."""
    if not recompute:
        for path, origin in ((shipped_path(), "shipped"), (cache, "cached")):
            rows = load(path)
            if rows is not None:
                return rows, origin
    rows = compute_rows(progress)
    write(cache, rows)
    return rows, "computed"
