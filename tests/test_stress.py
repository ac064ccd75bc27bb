"""Stress runs: a short random/throttle explorer must never violate the gap with the stopping
barrier, the unfiltered truck must collide (so the check can fail), results are seeded."""

from __future__ import annotations

import json

import numpy as np
import pytest

from safeacc.cli import main
from safeacc.errors import ConfigError
from safeacc.safety.stress import StressConfig, run_stress, v_set_for


@pytest.fixture
def hard_lead(write_cycle) -> str:
    """A lead that speeds up to 20 m/s and brakes at 4.5 m/s^2 (harder than a loaded truck)
    to a stop, twice: 76 s."""
    up = list(np.linspace(0.0, 20.0, 11))
    brake = [20.0 - 4.5 * k for k in range(1, 5)] + [0.0]
    lap = up + [20.0] * 8 + brake + [0.0] * 15
    return str(write_cycle(lap + lap[1:], name="hard_lead.csv"))


def _run(argv: list[str], tmp_path, capsys) -> tuple[int, dict]:
    out = tmp_path / "stress.json"
    rc = main(argv + ["--quiet", "--json", str(out)])
    capsys.readouterr()
    return rc, json.loads(out.read_text())


def test_stopping_barrier_never_violates(hard_lead: str, tmp_path, capsys) -> None:
    rc, d = _run(["stress", "--filter", "stopping", "--policy", "throttle", "--cycle",
                  hard_lead, "--mass", "5000", "10000", "--episodes", "2", "--gap-min", "5.5",
                  "--gap-max", "40", "--check"], tmp_path, capsys)
    assert rc == 0
    assert d["sim_steps"] == 4 * 760 and d["env_steps"] == 4 * 152  # 76 s cycle, no crash
    assert d["violations"] == 0 and d["collisions"] == 0 and d["min_gap_m"] >= 5.0
    assert d["interventions"] > 100  # the explorer pushed against the barrier all along
    for key in ("sim_steps", "violations", "collisions", "interventions", "infeasible",
                "min_gap_m"):
        assert key in d


def test_without_filter_the_check_fails(hard_lead: str, tmp_path, capsys) -> None:
    rc, d = _run(["stress", "--filter", "none", "--policy", "throttle", "--cycle", hard_lead,
                  "--mass", "10000", "--episodes", "2", "--gap-max", "40", "--check"],
                 tmp_path, capsys)
    assert rc == 1
    assert d["collisions"] == 2 and d["violations"] > 0 and d["min_gap_m"] <= 0.0
    assert d["violation_examples"] and "v_host_mps" in d["violation_examples"][0]


def test_ecbf_random_short_run(tmp_path, capsys) -> None:
    rc, d = _run(["stress", "--filter", "ecbf", "--policy", "random", "--cycle",
                  "artemis_road", "udds", "--mass", "5000", "10000", "--episodes", "1",
                  "--max-steps", "150", "--gap-max", "30", "--check"], tmp_path, capsys)
    assert rc == 0 and d["violations"] == 0 and d["sim_steps"] == 4 * 750


def test_ecbf_paper_condition_can_fail_where_the_lead_outbrakes(hard_lead: str) -> None:
    """The paper's ECBF lets a full-throttle truck close in to h ~ 0; a lead braking at
    4.5 m/s^2 then out-brakes the loaded truck: violations, and infeasible steps."""
    cfg = StressConfig(filter="ecbf", policy="throttle", cycles=(hard_lead,),
                       masses=(10000.0,), episodes=1, gap_range_m=(5.5, 6.0))
    d = run_stress(cfg)
    assert d["infeasible"] > 0 and d["violations"] > 0
    ex = d["violation_examples"][0]
    assert ex["a_lead_mps2"] < -4.0 or not ex["feasible"]


def test_seeded_and_independent_of_workers(hard_lead: str) -> None:
    cfg = StressConfig(filter="stopping", policy="random", cycles=(hard_lead,),
                       masses=(6000.0, 9000.0), episodes=1, seed=3, gap_range_m=(5.5, 50.0))
    keys = ("sim_steps", "violations", "collisions", "interventions", "infeasible",
            "min_gap_m")
    a, b = run_stress(cfg), run_stress(cfg, workers=2)
    assert {k: a[k] for k in keys} == {k: b[k] for k in keys}
    c = run_stress(StressConfig(**{**cfg.__dict__, "seed": 4}))
    assert c["min_gap_m"] != a["min_gap_m"]


def test_v_set_and_config_errors() -> None:
    assert v_set_for("udds") == 15.0 and v_set_for("artemis_urban") == 15.0
    assert v_set_for("hwfet") == 25.0 and v_set_for("udds+hwfet") == 25.0
    with pytest.raises(ConfigError):
        StressConfig(filter="cbf")
    with pytest.raises(ConfigError):
        StressConfig(episodes=0)
    with pytest.raises(ConfigError):
        StressConfig(gap_range_m=(10.0, 5.0))


@pytest.mark.parametrize("argv", [["stress", "--cycle", "no_such_cycle"],
                                  ["stress", "--episodes", "0"], ["stress", "--mass", "-5"],
                                  ["stress", "--policy", "random", "--workers", "0"],
                                  ["stress", "--filter", "none", "--k1", "0.3"],
                                  ["stress", "--barrier", "stopping", "--no-step-guard"],
                                  # contradictory: it ran with the stopping barrier
                                  ["stress", "--filter", "stopping", "--barrier", "ecbf"],
                                  ["stress", "--filter", "none", "--barrier", "ecbf"]])
def test_cli_stress_bad_input(argv: list[str], capsys) -> None:
    assert main(argv + ["--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("safeacc: error:")


def test_repeated_cycle_and_mass_options_add_tasks(write_cycle, tmp_path, capsys) -> None:
    """`--cycle a --cycle b` kept only b (and `--mass` likewise), silently."""
    a = str(write_cycle([10.0] * 30, name="a.csv"))
    b = str(write_cycle([12.0] * 30, name="b.csv"))
    rc, d = _run(["stress", "--cycle", a, "--cycle", b, "--mass", "9000", "--mass", "10000",
                  "--episodes", "1", "--max-steps", "3"], tmp_path, capsys)
    assert rc == 0
    assert len(d["per_cycle"]) == 2 and len(d["per_mass"]) == 2
