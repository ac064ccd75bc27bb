"""Summarise the JSON results of run_all.sh as one markdown table."""
import json
import sys
from pathlib import Path

R = Path(sys.argv[1] if len(sys.argv) > 1 else "experiments/bound/results")
names = sys.argv[2:] or sorted(p.stem for p in R.glob("*.json"))
print("| run | bound MPG | reference MPG | gain | re-sim MPG | re-sim vs DP | violations | "
      "min gap m | in-range gap m (ref) | ref in DP model | behind ECBF | wall s |")
print("|" + "---|" * 12)
for n in names:
    p = R / f"{n}.json"
    if not p.exists():
        continue
    d = json.loads(p.read_text())

    def f(k, fmt, d=d):
        v = d.get(k)
        return "-" if v is None else format(v, fmt)

    print(f"| {n} | {d['mpg']:.3f} | {d['reference_mpg']:.3f} "
          f"| {100 * d['gain_vs_reference']:+.2f} % "
          f"| {f('resimulated_mpg', '.3f')} | {100 * d['resimulated_vs_dp']:+.3f} % "
          f"| {d['resimulated_violations']} | {d['resimulated_min_gap_m']:.2f} "
          f"| {f('mean_inrange_gap_m', '.1f')} ({f('reference_mean_inrange_gap_m', '.1f')}) "
          f"| {d['reference_mpg_in_dp_model']:.3f} | {f('ecbf_resimulated_mpg', '.3f')} "
          f"| {d['wall_s']:.1f} |")
