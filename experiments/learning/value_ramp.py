"""Value ramp and gear head of training runs, side by side (issue 16 probes).

    python experiments/learning/value_ramp.py RUN [RUN ...] [--every 10000]

Per run and env-step bucket: critic value on replayed actions (q/replayed), Retrace trace mean
(retrace/c_mean), torque std, and the gear-change probabilities at the cruise probes
(highway 25 m/s g8-g10, town 15 m/s g7-g9, from TensorBoard), then the mean training-episode
return per scenario from progress.csv. Training scenarios only: nothing here looks at eval.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

TAGS = ("q/replayed", "retrace/c_mean", "policy/std", "policy/gear_entropy")
PROBES = ("highway_25mps_g8", "highway_25mps_g10", "urban_15mps_g7", "urban_15mps_g9")


def scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0}).Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


def at(series: list[tuple[int, float]], step: int) -> float:
    """Last value logged at or before `step` (nan if none)."""
    best = float("nan")
    for s, v in series:
        if s <= step:
            best = v
    return best


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--every", type=int, default=10_000)
    a = p.parse_args()
    for run in a.runs:
        sc = scalars(run)
        last = max(s for s, _ in sc["q/replayed"])  # the trainer logs against env steps
        print(f"\n## {run}  (env steps, last logged {last})")
        head = ["step"] + [t.split("/")[-1] for t in TAGS] + [
            f"{pr}:{c}" for pr in PROBES for c in ("dn", "up")]
        print(" | ".join(head))
        for step in range(a.every, last + 1, a.every):
            row = [f"{step}"] + [f"{at(sc.get(t, []), step):.3g}" for t in TAGS]
            for pr in PROBES:
                for c in ("down", "up"):
                    row.append(f"{at(sc.get(f'gear/{pr}/p_{c}', []), step):.2f}")
            print(" | ".join(row))
        rets: dict[tuple[int, str], list[float]] = defaultdict(list)
        with open(run / "progress.csv") as f:
            for r in csv.DictReader(f):
                rets[int(r["step"]) // a.every, r["scenario"]].append(float(r["episode_return"]))
        print("episode return per bucket:", ", ".join(
            f"{(k + 1) * a.every // 1000}k {s.split('-')[0]} {sum(v) / len(v):.0f}"
            for (k, s), v in sorted(rets.items())))


if __name__ == "__main__":
    main()
