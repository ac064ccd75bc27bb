"""Sweeps (`safeacc sweep`): seeds x safety modes x rewards x truck masses, each trial an
ordinary `safeacc train` run directory, run as Ray tasks on one machine or a cluster, then
validated, evaluated and summarised (DIR/summary.json, DIR/summary.md)."""
