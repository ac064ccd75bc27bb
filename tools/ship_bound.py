"""Recompute the dp-bound rows of `safeacc reproduce` and ship them as package data
(src/safeacc/data/bound/dp_bound.json, with the fingerprint of the code and inputs). Run after
a change to the physics, the env, the PID, a cycle or the bound (reproduce then says the shipped
results are stale and computes them itself, which takes minutes):

    python tools/ship_bound.py
"""

from __future__ import annotations

import time
from pathlib import Path

from safeacc.boundtable import SHIPPED, compute_rows, fingerprint, write

DEST = Path(__file__).resolve().parents[1] / "src" / "safeacc" / "data" / "bound" / SHIPPED


def main() -> None:
    t0 = time.perf_counter()
    rows = compute_rows(progress=lambda case: print(f"bound: {case}", flush=True))
    write(DEST, rows)
    for r in rows:
        print(f"{r['scenario']:13s} {r['mass_kg']:7.0f} kg: bound {r['mpg']:.3f} MPG "
              f"(re-simulated {r['resimulated_mpg']:.3f}), PID {r['reference_mpg']:.3f}")
    print(f"wrote {DEST} (fingerprint {fingerprint()[:12]}) in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
