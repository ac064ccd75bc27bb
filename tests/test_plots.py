"""The figures (a review, session 29): what they draw on edge inputs, that a failed plot does
not leak its figure, and that a certificate's figure shows its off-grid result."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
import pytest

from safeacc import plots
from safeacc.safety.certificate import Certificate, Region, WorstCase

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _region(gaps: np.ndarray, closing: np.ndarray, f, adm=None) -> Region:
    G, C = np.meshgrid(gaps, closing, indexing="ij")
    mh = f(G, C)
    a = np.ones_like(mh, dtype=bool) if adm is None else adm(G, C)
    return Region(gaps, closing, mh, mh >= -1e-9, a)


def _trace(h) -> dict:
    return {"initial": {"gap_m": 5.0, "closing_mps": 0.0, "gear_request": 1,
                        "v_host_mps": 25.0, "mass_kg": 9000.0},
            "t_s": list(np.arange(len(h)) * 0.1), "h_m": list(h), "v_host_mps": [],
            "v_lead_mps": []}


def _cert(plant: Region, h, off=None, alg1=None, atrace=None) -> Certificate:
    return Certificate("ecbf", {"k1": 0.2, "k2": 5.0}, WorstCase(9000.0, -0.05, 25.0, 3.0),
                       1.0, -3.0, plant, _trace(h), alg1=alg1, alg1_worst_trace=atrace,
                       off_grid=off)


@pytest.fixture
def saved(monkeypatch):
    """The figures plots.* save, captured before they are written and closed."""
    figs: list = []
    real = plots.atomic_savefig

    def spy(fig, path, *a, **kw):
        figs.append(fig)
        real(fig, path, *a, **kw)

    monkeypatch.setattr(plots, "atomic_savefig", spy)
    return figs


GAPS, CLOSING = np.arange(5.0, 60.1, 5.0), np.arange(-5.0, 20.1, 5.0)


def test_certificate_figure_shows_an_off_grid_failure_the_grid_does_not(tmp_path, saved) -> None:
    off = {"samples": 500, "seed": 0, "unsafe": 3, "min_h_m": -0.42,
           "worst_initial": {"gap_m": 7.4, "closing_mps": 4.5, "gear_request": 3,
                             "v_host_mps": 7.3, "mass_kg": 6100.0}}
    cert = _cert(_region(GAPS, CLOSING, lambda G, C: 0.1 + 0.01 * G), [0.0, 0.1], off=off)
    assert cert.plant.certified and not cert.certified
    plots.plot_certificate(cert, str(tmp_path / "c.png"))
    fig = saved[-1]
    assert "NOT certified" in fig.axes[0].get_title()
    assert "3 of 500 random starts unsafe" in fig.axes[0].get_title()
    marks = [ln for ln in fig.axes[1].get_lines() if ln.get_marker() == "x"]
    assert len(marks) == 1 and marks[0].get_xdata()[0] == 4.5 and marks[0].get_ydata()[0] == 7.4
    assert plt.get_fignums() == []


def test_certificate_figure_keeps_algorithm1_in_view_and_centres_cells(tmp_path, saved) -> None:
    atrace = {"initial": {"gap_m": 150.0, "closing_mps": 0.0}, "t_s": [0.0, 0.1, 0.2],
              "h_m": [145.0, 100.0, -1.0], "h_final_m": -1.0}
    reg = _region(GAPS, CLOSING, lambda G, C: G - 20.0 - C)
    cert = _cert(reg, [0.0, 4.0], alg1=reg, atrace=atrace)
    plots.plot_certificate(cert, str(tmp_path / "c.png"))
    ax = saved[-1].axes[0]
    assert ax.get_ylim()[1] >= 145.0  # the Alg. 1 curve is not cut off at the plant's top
    mesh = saved[-1].axes[1].collections[0]
    x0, x1 = mesh.get_coordinates()[0, :2, 0]  # the first column's edges
    assert 0.5 * (x0 + x1) == pytest.approx(CLOSING[0])  # a cell is centred on its grid point


@pytest.mark.parametrize("closing", [np.array([0.0]), np.array([-5.0, 0.0])])
def test_certificate_figure_on_a_thin_grid_and_without_admissible_starts(tmp_path, saved,
                                                                         closing) -> None:
    reg = _region(GAPS, closing, lambda G, C: G - 20.0, adm=lambda G, C: G < 0)
    cert = _cert(reg, [3.0, 1.0])
    plots.plot_certificate(cert, str(tmp_path / "c.png"))  # one column: no contour to draw
    fig = saved[-1]
    assert "no admissible start" in fig.axes[0].get_legend().get_texts()[0].get_text()
    assert "min h n/a" in fig.axes[0].get_title()
    assert (tmp_path / "c.png").stat().st_size > 5_000


def test_a_failed_plot_closes_its_figure(tmp_path) -> None:
    cert = _cert(_region(GAPS, CLOSING, lambda G, C: G), [0.0, 1.0])
    with pytest.raises(ValueError):
        plots.plot_certificate(cert, str(tmp_path / "c.nosuchformat"))
    assert plt.get_fignums() == []


def test_trace_figure_draws_a_collision_and_z0(tmp_path, saved) -> None:
    t = np.arange(5.0)
    tr = {"time_s": t, "gap": np.array([20.0, 10.0, 5.0, 1.0, -1.0]), "v_host": t,
          "v_lead": t, "v_set": t, "gear": np.ones(5)}
    plots.plot_trace(tr, tmp_path / "t.png", "x", z0=5.0)
    ax = saved[-1].axes[0]
    assert ax.get_ylim()[0] <= -1.0  # the collision's negative gap is on the axis
    assert any(ln.get_label() == "z0 = 5 m" for ln in ax.get_lines())
    plots.plot_trace({**tr, "gap": np.array([20.0, 10.0, 8.0, 6.0, 7.0])}, tmp_path / "u.png",
                     "x", z0=5.0)
    ax = saved[-1].axes[0]  # no collision: a log axis from just below z0, no empty band
    assert ax.get_yscale() == "log" and 3.0 < ax.get_ylim()[0] < 5.0
    with pytest.raises(ValueError, match="both"):
        plots.plot_trace(tr, tmp_path / "t.png", "x", others={"host": tr})
    from safeacc.errors import OutputPathError

    with pytest.raises(OutputPathError, match="suffix"):  # was "Format 'tmp' is not supported"
        plots.plot_trace(tr, tmp_path / "t", "x")
    assert plt.get_fignums() == []


def test_training_figure_skips_a_half_written_last_line(tmp_path: Path) -> None:
    from safeacc.training.progress import CSV_COLUMNS, read_progress

    def row(step: int) -> str:
        vals = {c: "0" for c in CSV_COLUMNS} | {"step": str(step), "scenario": "highway-train",
                                                "mpg": "8.1"}
        return ",".join(vals[c] for c in CSV_COLUMNS)

    p = tmp_path / "progress.csv"
    p.write_text(",".join(CSV_COLUMNS) + "\n" + row(1000) + "\n" + row(2000) + "\n3000,3,0,highw")
    plots.plot_training({"run": read_progress(p)}, tmp_path)
    assert {f.name for f in tmp_path.glob("training_*.png")} == {"training_mpg.png",
                                                                 "training_violations.png"}
    assert plt.get_fignums() == []
