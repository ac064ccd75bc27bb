"""The plant check from random starts between the grid's points (session 29): a review found a
failing start between two grid points, so a grid verdict alone can certify what fails."""

from __future__ import annotations

import json

import numpy as np
import pytest

from safeacc.cli import main
from safeacc.safety import make_filter
from safeacc.safety.certificate import WorstCase
from safeacc.safety.certify import certify, default_worst_case
from safeacc.safety.plant import _edge_gap, admissible, off_grid_starts
from safeacc.truck import TruckModel

TM = TruckModel()


@pytest.mark.parametrize("barrier", ["ecbf", "stopping"])
def test_off_grid_starts_are_admissible_in_range_and_half_at_the_edge(barrier: str) -> None:
    wc = default_worst_case(TM)
    filt = make_filter(barrier, TM, wc.z0_m, 0.2, 5.0)
    st = off_grid_starts(filt, wc, 2000, 200.0, -5.0, (1, 4, 10), seed=3)
    g, c, v, m, q = (st[k] for k in ("gap", "closing", "v", "mass", "gear"))
    assert g.size == 2000
    assert np.all(admissible(filt, wc, g, c, v, m))
    assert (g >= wc.z0_m).all() and (g <= 200.0).all()
    assert (c >= -5.0).all() and (c <= v + 1e-9).all()  # the lead starts at >= 0 m/s
    assert (v >= 0).all() and (v <= wc.v_max_mps).all() and v.max() > 0.9 * wc.v_max_mps
    assert (m >= 5000).all() and (m <= 10000).all() and np.ptp(m) > 4000
    assert set(np.unique(q)) == {1, 4, 10}
    edge = _edge_gap(filt, wc, c, v, m)
    assert (g >= edge - 1e-9).all()  # the edge is the admissible set's boundary ...
    near = g - edge <= 5.0
    assert 0.4 < near.mean() < 0.9  # ... and about half the starts lie within 5 m of it
    # just below the edge a start is not admissible
    assert not admissible(filt, wc, edge - 0.05, c, v, m)[edge - 0.05 >= wc.z0_m].any()
    again = off_grid_starts(filt, wc, 2000, 200.0, -5.0, (1, 4, 10), seed=3)
    assert all(np.array_equal(st[k], again[k]) for k in st)
    other = off_grid_starts(filt, wc, 2000, 200.0, -5.0, (1, 4, 10), seed=4)
    assert not np.array_equal(st["gap"], other["gap"])


def test_a_grid_that_passes_is_not_certified_when_a_start_between_its_points_fails() -> None:
    """Grid gaps 150-200 m at zero closing hold at the paper's point; smaller gaps and faster
    closing between them and the grid's other end do not, and the verdict says so."""
    wc = default_worst_case(TM, paper=True)
    cert = certify("ecbf", 0.2, 5.0, wc, TM, np.array([150.0, 175.0, 200.0]),
                   np.array([-5.0, 0.0]), gears=(10,), horizon_s=5.0, t_inf_s=30.0,
                   off_grid=300)
    assert cert.plant.certified  # the grid alone
    off = cert.off_grid
    assert off is not None and off["samples"] == 300 and off["unsafe"] > 0
    assert not cert.plant_certified and not cert.certified
    assert cert.min_h_m == off["min_h_m"] < 0
    d = cert.to_dict()
    assert d["plant"]["grid_certified"] is True and d["plant"]["certified"] is False
    assert d["plant"]["off_grid"]["worst_initial"]["gap_m"] < 150.0
    json.dumps(d)


def test_the_stopping_barrier_holds_from_random_starts_over_the_envelope() -> None:
    """A check that can fail: 3000 random admissible starts (half within 5 m of h_s = 0) from
    0 to v_max and 5 to 10 t on the downhill, each gear request; none may end below z0."""
    wc = default_worst_case(TM)
    cert = certify("stopping", wc=wc, truck=TM, gaps_m=np.array([100.0, 200.0]),
                   closing_mps=np.array([-5.0, 0.0]), gears=(1, 10), horizon_s=5.0,
                   off_grid=3000, seed=1)
    off = cert.off_grid
    assert off is not None and off["samples"] == 3000
    assert off["unsafe"] == 0 and off["min_h_m"] >= -1e-9


def test_off_grid_needs_a_feasible_count() -> None:
    wc = WorstCase(10000.0, 0.0, 20.0, 1.5)
    from safeacc.errors import ConfigError

    for bad in (-1, 2.5, 10**7, True):
        with pytest.raises(ConfigError, match="off-grid starts"):
            certify("ecbf", wc=wc, truck=TM, off_grid=bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="off-grid seed"):  # numpy's error came after the grid
        certify("ecbf", wc=wc, truck=TM, off_grid=5, seed=-1)


def test_a_small_admissible_set_still_gets_the_starts_asked_for() -> None:
    """Rounds of 2 (n - got) candidates reached 1,164 of 20,000 where 2 % of them are
    admissible (the stopping barrier at the paper's point, gaps up to 88 m); they are sized by
    the acceptance seen now, and the result says how many it got of how many asked."""
    wc = default_worst_case(TM, paper=True)
    filt = make_filter("stopping", TM, wc.z0_m)
    st = off_grid_starts(filt, wc, 5000, 88.0, -5.0, (10,), seed=0)
    assert st["gap"].size == 5000
    cert = certify("stopping", wc=wc, truck=TM, gaps_m=np.array([60.0, 88.0]),
                   closing_mps=np.array([-5.0, 0.0]), gears=(10,), horizon_s=5.0,
                   off_grid=50, seed=np.int64(2))
    assert cert.off_grid is not None
    assert cert.off_grid["requested"] == 50 and cert.off_grid["samples"] == 50


@pytest.mark.parametrize("argv", [["--off-grid", "-1"], ["--off-grid", "x"], ["--seed", "-1"],
                                  ["--search", "--off-grid", "10"], ["--search", "--seed", "3"],
                                  ["--search", "--off-grid", "20000"]])
def test_cli_off_grid_bad_input(argv: list[str], capsys) -> None:
    assert main(["certify", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("safeacc: error:")


def test_cli_check_exits_1_when_not_certified() -> None:
    """Like `stress --check`: a script can act on the verdict without parsing the JSON."""
    small = ["--horizon", "5", "--t-inf", "20"]
    assert main(["certify", "--paper-worst-case", "--gap-step", "40", "--closing-step", "15",
                 "--off-grid", "0", *small, "--check"]) == 1
    assert main(["certify", "--paper-worst-case", "--gap-step", "40", "--closing-step", "15",
                 "--off-grid", "0", *small]) == 0  # without --check the verdict is output
    assert main(["certify", "--barrier", "stopping", "--v-max", "10", "--gap-step", "20",
                 "--closing-step", "5", "--horizon", "5", "--off-grid", "50", "--check"]) == 0
