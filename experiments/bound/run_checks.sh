#!/bin/sh
# The smaller figures of docs/bound.md: RL reference, terminal condition, constant-speed
# leads, benchmark. From the worktree root; ~6 min on this machine.
set -e
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
R=experiments/bound/results
P=.venv/bin/python
git log --oneline -1
.venv/bin/safeacc bound --scenario urban-eval --reference rl-ecbf --quiet --json $R/urban-eval-rl-ecbf.json
$P experiments/bound/summarise.py $R urban-eval-rl-ecbf
$P experiments/bound/probe_terminal.py highway-eval
for v in 12 15 20 25; do $P experiments/bound/probe_cruise.py $v 600; done
(cd benchmarks && OMP_NUM_THREADS=1 ../.venv/bin/python bench_bound.py)
