"""Figures: an episode's gap, speeds and gear (the paper's Fig. 3), training curves, and a
certificate's h(t) and certified regions. Written atomically; matplotlib's Agg backend."""

from __future__ import annotations

import io
import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.constants import SENSOR_RANGE_M, Z0_M
from safeacc.errors import OutputPathError
from safeacc.io import atomic_savefig, check_output_file
from safeacc.safety.certificate import Certificate, describe_start


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@contextmanager
def _figure(*args: Any, **kwargs: Any) -> Iterator[tuple[Any, Any]]:
    """plt.subplots(...) that is closed however the drawing ends (a failed plot left its
    figure open in pyplot's registry)."""
    plt = _pyplot()
    fig, axes = plt.subplots(*args, **kwargs)
    try:
        yield fig, axes
    finally:
        plt.close(fig)


def _edges(x: np.ndarray) -> np.ndarray:
    """Cell edges around grid values `x` (midpoints; a single value gets a unit cell), so a
    colour map's cells are centred on the grid points the contours are drawn at."""
    x = np.asarray(x, dtype=float)
    if x.size == 1:
        return np.array([x[0] - 0.5, x[0] + 0.5])
    mid = 0.5 * (x[1:] + x[:-1])
    return np.concatenate([[x[0] - (mid[0] - x[0])], mid, [x[-1] + (x[-1] - mid[-1])]])


def check_plot_path(path: str | Path, what: str = "--plot") -> Path:
    """`path` as a Path if a figure can be saved there (see `check_output_file`) in the
    format its suffix names: one of matplotlib's, and one this machine can write (a tiny
    figure is saved in memory: .pgf needs LaTeX, some raster formats a Pillow plugin)."""
    plt = _pyplot()
    from matplotlib.backend_bases import FigureCanvasBase

    p = check_output_file(path, what, tuple(sorted(FigureCanvasBase.get_supported_filetypes())))
    fig = plt.figure(figsize=(1, 1))
    fig.text(0.5, 0.5, "h(t) [m]")  # text: the pgf backend lays it out with LaTeX
    try:
        fig.savefig(io.BytesIO(), format=p.suffix.lower().lstrip("."))
    except Exception as exc:  # any backend failure: the format is not usable here
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]
        raise OutputPathError(f"{what} {p}: cannot write {p.suffix} figures here ({first})"
                              ) from None
    finally:
        plt.close(fig)
    return p


def plot_trace(trace: dict[str, np.ndarray], path: str | Path, title: str,
               others: dict[str, dict[str, np.ndarray]] | None = None, z_sr: float = SENSOR_RANGE_M,
               label: str = "host", z0: float = Z0_M) -> None:
    """Gap, host/lead speed with v_set, and gear over time, like the paper's Fig. 3.

    `others` adds more controllers' traces (label -> trace) to the same axes. The gap axis is
    logarithmic, with z0 marked; where a gap reaches 0 or below (a collision) it is linear
    below 1 m, so that point stays drawn."""
    if others and label in others:
        raise ValueError(f"plot_trace: {label!r} is both the main trace's label and in others")
    runs = {label: trace, **(others or {})}
    with _figure(3, 1, figsize=(10, 8), sharex=True) as (fig, ax):
        t = trace["time_s"]
        for k, (name, tr) in enumerate(runs.items()):
            c = f"C{k}"
            ax[0].plot(tr["time_s"], tr["gap"], c, lw=1, label=name)
            ax[1].plot(tr["time_s"], tr["v_host"], c, lw=1, label=name)
            ax[2].step(tr["time_s"], tr["gear"], c, lw=1, where="post", label=name)
        ax[0].axhline(z_sr, color="grey", ls=":", lw=1, label="sensor range")
        ax[0].axhline(z0, color="r", ls="--", lw=0.8, label=f"z0 = {z0:g} m")
        ax[0].set_ylabel("gap z [m]")
        lows = [float(np.nanmin(tr["gap"])) for tr in runs.values() if np.size(tr["gap"])]
        lo = min(lows, default=z0)
        if lo > 0:  # no collision: a log axis down to just below z0 or the smallest gap
            ax[0].set_yscale("log")
            ax[0].set_ylim(bottom=0.8 * min(lo, z0) if z0 > 0 else 0.8 * lo)
        else:  # a gap at or below 0: linear near 0, so the collision stays on the axis
            ax[0].set_yscale("symlog", linthresh=1.0)
        ax[1].plot(t, trace["v_lead"], "k", lw=0.8, alpha=0.7, label="lead")
        ax[1].plot(t, trace["v_set"], "k--", lw=0.8, label="v_set")
        ax[1].set_ylabel("speed [m/s]")
        ax[2].set_ylabel("gear")
        ax[2].set_xlabel("time [s]")
        for a in ax:
            a.grid(alpha=0.3)
            a.legend(loc="upper right", fontsize=8)
        ax[0].set_title(title)
        fig.tight_layout()
        atomic_savefig(fig, path)


def _complete(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """Rows with a numeric step, violations and collisions (a killed run's half-written last
    line has text or None there)."""
    return [r for r in rows if all(isinstance(r.get(k), int | float) and not isinstance(
        r.get(k), bool) for k in ("step", "violations", "collisions"))]


def plot_training(logs: Mapping[str, Sequence[Mapping[str, Any]]], out: Path) -> None:
    """training_mpg.png (episode MPG vs env steps per training scenario) and
    training_violations.png (cumulative violations and collisions vs env steps); `logs` maps
    a run's label to its progress.csv rows."""
    logs = {label: _complete(rows) for label, rows in logs.items()}
    scenarios = sorted({str(r["scenario"]) for rows in logs.values() for r in rows})
    with _figure(1, max(len(scenarios), 1), figsize=(11, 4), squeeze=False) as (fig, axes):
        for k, (label, rows) in enumerate(logs.items()):
            for ax, sc in zip(axes[0], scenarios, strict=False):
                pts = [(r["step"], r["mpg"]) for r in rows if str(r["scenario"]) == sc
                       and isinstance(r["mpg"], float | int) and math.isfinite(r["mpg"])]
                if not pts:
                    continue
                x, y = np.array(pts).T
                w = max(1, min(10, len(y) // 5))
                smooth = np.convolve(y, np.ones(w) / w, mode="valid")
                ax.plot(x, y, ".", color=f"C{k}", alpha=0.25, ms=3)
                ax.plot(x[w - 1:], smooth, color=f"C{k}", lw=1.5, label=label)
                ax.set_title(f"training episodes: {sc}")
        for ax in axes[0]:
            ax.set_xlabel("env steps")
            ax.set_ylabel("episode MPG")
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:  # a scenario no run logged an episode of
                ax.legend(fontsize=8)
        fig.tight_layout()
        atomic_savefig(fig, out / "training_mpg.png")

    with _figure(1, 2, figsize=(11, 4)) as (fig, axes):
        for k, (label, rows) in enumerate(logs.items()):
            if not rows:
                continue
            steps = np.array([r["step"] for r in rows])
            for ax, key in zip(axes, ("violations", "collisions"), strict=True):
                ax.step(steps, np.cumsum([r[key] for r in rows]), where="post",
                        color=f"C{k}", label=label)
        for ax, key in zip(axes, ("violations (sim steps with z < z0)", "collisions"),
                           strict=True):
            ax.set_xlabel("env steps")
            ax.set_ylabel(f"cumulative {key}")
            ax.set_yscale("symlog", linthresh=1.0)
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
        axes[0].set_title("safety while training")
        fig.tight_layout()
        atomic_savefig(fig, out / "training_violations.png")


def plot_certificate(cert: Certificate, path: str, clip_m: float = 50.0) -> None:
    """h(t) at the worst admissible initial state, and the certified regions (plant and, for the
    ECBF, Algorithm 1) over initial (gap, closing speed), the worst off-grid start marked on
    the plant map; written atomically."""
    regions = [("plant (TruckModel + filter, lead stops)", cert.plant)]
    if cert.alg1 is not None:
        regions.append(("Algorithm 1 (virtual double integrator)", cert.alg1))
    any_adm = bool(cert.plant.admissible.any())
    which = "worst admissible start" if any_adm else "no admissible start; worst real start"
    off = cert.off_grid
    with _figure(1, 1 + len(regions), figsize=(5.2 * (1 + len(regions)), 4.6)) as (fig, axes):
        ax = axes[0]
        tr = cert.plant_worst_trace
        ax.plot(tr["t_s"], tr["h_m"], "C3", lw=1.4,
                label=f"plant, {which}: {describe_start(tr['initial'])}")
        top = max(tr["h_m"])
        if cert.plant_safe_trace is not None:
            e = cert.plant_safe_trace
            ax.plot(e["t_s"], e["h_m"], "C2", lw=1.4,
                    label=f"plant, smallest safe gap at closing "
                          f"{e['initial']['closing_mps']:g} m/s: {e['initial']['gap_m']:g} m "
                          f"(gear req {e['initial']['gear_request']})")
            top = max(top, max(e["h_m"]))
        if cert.alg1_worst_trace is not None:
            a = cert.alg1_worst_trace
            ax.plot(a["t_s"], a["h_m"], "C1--", lw=1.2,
                    label=f"Alg. 1, worst admissible start: gap {a['initial']['gap_m']:g} m, "
                          f"closing {a['initial']['closing_mps']:g} m/s")
            top = max(top, max(a["h_m"]))
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_ylim(-clip_m, top * 1.1 + 1.0)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"h = z - z0 [m] (axis cut at -{clip_m:g})")
        verdict = "CERTIFIED" if cert.certified else "NOT certified"
        gains = (f"K=[{cert.params.get('k1', 0):g}, {cert.params.get('k2', 0):g}]"
                 if cert.barrier == "ecbf" else "stopping barrier")
        min_h = f"{cert.min_h_m:.2f} m" if math.isfinite(cert.min_h_m) else "n/a"
        title = f"{gains}: {verdict}, min h {min_h}"
        if off is not None and off["samples"]:
            title += (f"\noff the grid: {off['unsafe']} of {off['samples']} random starts "
                      f"unsafe, min h {off['min_h_m']:.2f} m")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=6, loc="upper right")
        ax.grid(alpha=0.3)
        for ax, (name, reg) in zip(axes[1:], regions, strict=True):
            im = ax.pcolormesh(_edges(reg.closing_mps), _edges(reg.gaps_m),
                               np.clip(reg.min_h_m, -clip_m, clip_m), cmap="RdYlGn",
                               vmin=-clip_m, vmax=clip_m)
            drawn = []
            if min(reg.min_h_m.shape) >= 2:  # a contour needs a 2 x 2 grid at least
                cc, gg = np.meshgrid(reg.closing_mps, reg.gaps_m)
                if reg.safe.any() and (~reg.safe).any():
                    ax.contour(cc, gg, reg.safe.astype(float), levels=[0.5], colors="k",
                               linewidths=1.2)
                    drawn.append("black: safe boundary")
                if reg.admissible.any() and (~reg.admissible).any():
                    ax.contour(cc, gg, reg.admissible.astype(float), levels=[0.5],
                               colors="b", linewidths=1.0, linestyles="--")
                    drawn.append("blue dashed: admissible set")
            if reg is cert.plant and off is not None and off["worst_initial"] is not None:
                w = off["worst_initial"]
                ax.plot(w["closing_mps"], w["gap_m"], "kx", ms=8, mew=2,
                        label=f"worst off-grid start (min h {off['min_h_m']:.2f} m)")
                ax.legend(fontsize=7, loc="upper left")
            if not any_adm:
                drawn.append("no admissible start")
            ax.set_xlabel("initial closing speed v_h - v_l [m/s]")
            ax.set_ylabel("initial gap [m]")
            ax.set_title(f"{name}\n{', '.join(drawn) or 'one colour: no boundary'}",
                         fontsize=9)
            fig.colorbar(im, ax=ax, label=f"min h [m] (clipped at +-{clip_m:g})")
        wc = cert.worst_case
        fig.suptitle(f"safeacc certify: {wc.describe()}, lead decel "
                     f"{wc.lead_decel_mps2:.2f} m/s^2, dt {wc.dt_s:g} s; plant map: worst over "
                     "start speeds and masses", fontsize=9)
        fig.tight_layout()
        atomic_savefig(fig, path)
