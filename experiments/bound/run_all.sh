#!/bin/sh
# Every full-size figure of docs/bound.md, one run at a time, single-threaded.
#   sh experiments/bound/run_all.sh   (from the worktree root; ~20 min on this machine)
set -e
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
R=experiments/bound/results
B=.venv/bin/safeacc
T="/usr/bin/time -f %e"
mkdir -p $R
t() { name=$1; shift; s=$( { $T $B bound "$@" --quiet --json $R/$name.json 2>&1 >/dev/null; } ); echo "$name wall_s $s"; }
git log --oneline -1
# acceptance, the two eval scenarios at 9 t (with plots)
t highway-eval --scenario highway-eval --mass 9000 --plot $R/highway-eval.png
t urban-eval --scenario urban-eval --mass 9000 --plot $R/urban-eval.png
# held-out cycles
t udds-v15 --cycle udds --v-set 15 --mass 9000 --plot $R/udds-v15.png
t hwfet-v25 --cycle hwfet --v-set 25 --mass 9000 --plot $R/hwfet-v25.png
t udds-v25 --cycle udds --v-set 25 --mass 9000
t hwfet-v15 --cycle hwfet --v-set 15 --mass 9000
# the bound behind the ECBF filter (the PID behind the filter as reference)
t highway-eval-ecbf --scenario highway-eval --mass 9000 --filter ecbf
t urban-eval-ecbf --scenario urban-eval --mass 9000 --filter ecbf
# mass sweep (Table 3), highway-eval
s0=$(date +%s)
for m in 5000 6000 7000 8000 9000 10000; do t sweep-$m --scenario highway-eval --mass $m; done
echo "sweep total_s $(( $(date +%s) - s0 ))"
# grid halving (every step halved)
t urban-eval-half --scenario urban-eval --mass 9000 --dt 0.5 --dv 0.05 --dd 0.25
t udds-v15-half --cycle udds --v-set 15 --mass 9000 --dt 0.5 --dv 0.05 --dd 0.25
t highway-eval-half --scenario highway-eval --mass 9000 --dt 0.5 --dv 0.05 --dd 0.25
