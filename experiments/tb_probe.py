"""Print a training run's TensorBoard scalars at a few steps: the cruise-gear probe
probabilities and torques, KLs, duals, Q. Run:

    python experiments/tb_probe.py RUN_DIR [TAG_SUBSTRING ...]
"""

from __future__ import annotations

import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def main() -> None:
    run, *filters = sys.argv[1:]
    acc = EventAccumulator(f"{run}/tb", size_guidance={"scalars": 0})
    acc.Reload()
    tags = [t for t in acc.Tags()["scalars"] if not filters or any(f in t for f in filters)]
    for tag in sorted(tags):
        ev = acc.Scalars(tag)
        if not ev:
            continue
        picks = [ev[int(i * (len(ev) - 1) / 5)] for i in range(6)]
        print(f"{tag:45s} " + "  ".join(f"{e.step // 1000:>5d}k {e.value:8.3f}" for e in picks))


if __name__ == "__main__":
    main()
