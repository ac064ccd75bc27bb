"""Plausibility bounds (docs/physics.md): what the truck preset and the physics cannot mean is
refused where it enters the library, with a ConfigError / CycleFormatError naming it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safeacc.constants import CYCLE_DURATION_MAX_S, INITIAL_GAP_MAX_M, V_SET_MAX_MPS
from safeacc.cycles import DriveCycle, check_cycle, load_cycle, read_cycle_csv
from safeacc.envs import TruckACCEnv
from safeacc.envs.scenarios import check_mass
from safeacc.errors import ConfigError, CycleFormatError
from safeacc.safety.certify import default_worst_case
from safeacc.safety.stress import StressConfig
from safeacc.truck import load_truck


def test_mass_range_of_the_preset() -> None:
    p = load_truck()
    assert p.plausible_mass_kg == (4000.0, 12000.0)
    assert check_mass(p, 12000.0) == 12000.0 and check_mass(p, 4000) == 4000.0
    for bad in (1e9, 1e-9, 3999.0, 12000.1, math.nan, math.inf, 1e308, "9000", None):
        with pytest.raises(ConfigError, match="mass"):
            check_mass(p, bad)


@pytest.mark.parametrize("kw,match", [
    ({"mass_kg": 1e308}, "mass_kg"), ({"mass_kg": 1e9}, "mass_kg"), ({"mass_kg": 1e-9}, "mass_kg"),
    ({"mass_kg": (5000.0, 1e6)}, "mass_kg"), ({"grade": 0.5}, "grade"), ({"grade": -0.21}, "grade"),
    ({"grade": math.nan}, "grade"), ({"v_set_mps": 1e6}, "v_set"),
    ({"v_set_mps": V_SET_MAX_MPS + 0.1}, "v_set"),
    ({"initial_gap_m": INITIAL_GAP_MAX_M * 10}, "initial_gap"),
    ({"initial_speed_mps": 100.0}, "initial_speed"), ({"lead_noise_std_mps": math.nan}, "noise"),
    ({"lead_noise_std_mps": 50.0}, "noise"), ({"mass_change_interval_s": -1.0}, "mass_change"),
    ({"z0_m": -1.0}, "z0"), ({"z0_m": math.inf}, "z0"), ({"sensor_range_m": 0.0}, "sensor"),
    ({"dt_sim_s": 0.0}, "dt_sim"), ({"dt_sim_s": 1e-9}, "dt_sim"),
    ({"agent_period_s": 1e9}, "agent_period")])
def test_env_refuses_implausible_settings(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TruckACCEnv("urban-eval", **kw)


def test_env_accepts_the_edges() -> None:
    TruckACCEnv("urban-eval", mass_kg=(4000.0, 12000.0), grade=-0.2, v_set_mps=V_SET_MAX_MPS,
                initial_gap_m=INITIAL_GAP_MAX_M)


def test_grade_callable_is_checked_while_running() -> None:
    env = TruckACCEnv("urban-eval", grade=lambda x: 0.0 if x < 5.0 else math.nan)
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="grade callable gave nan at x = "):
        for _ in range(100):
            env.step(np.array([1.0, 0.0], dtype=np.float32))


@pytest.mark.parametrize("rows,match", [
    (["0,0", "1,1e20", "2,0"], "row 3: speed 1e\\+20 m/s is above"),
    (["0,0", "1,30", "2,30"], "row 3: acceleration 30 m/s\\^2"),
    (["0,30", "1,19.9"], "row 3: acceleration -10.1 m/s\\^2"),
    (["0,0", "1e300,10"], "row 3: time 1e\\+300 s is more than"),
    (["0,0", "0.0000001,0", "1,0"], "row 3: time 1e-07 s is only"),
    (["0,61", "1,61"], "row 2: speed 61"),
])
def test_cycle_csv_plausibility(rows: list[str], match: str) -> None:
    with pytest.raises(CycleFormatError, match=match):
        read_cycle_csv("x.csv", text="\n".join(["time_s,speed_mps", *rows]) + "\n")


def test_cycle_objects_and_joins_are_checked() -> None:
    ok = DriveCycle("ok", np.array([0.0, 1.0, 2.0]), np.array([0.0, 5.0, 5.0]))
    assert check_cycle(ok) is ok and load_cycle(ok) is ok
    with pytest.raises(CycleFormatError, match="sample 1: acceleration"):
        load_cycle(DriveCycle("jerk", np.array([0.0, 1.0]), np.array([0.0, 40.0])))
    with pytest.raises(CycleFormatError, match="finite"):
        check_cycle(DriveCycle("nan", np.array([0.0, 1.0]), np.array([0.0, math.nan])))
    long = DriveCycle("long", np.array([0.0, CYCLE_DURATION_MAX_S * 0.6]), np.array([0.0, 0.0]))
    with pytest.raises(CycleFormatError, match="more than"):
        check_cycle(long.then(long))
    with pytest.raises(CycleFormatError, match="sample 1"):
        TruckACCEnv("urban-eval", cycle=DriveCycle("f", np.array([0.0, 1.0]),
                                                   np.array([0.0, 1e20])))


def test_every_shipped_cycle_is_plausible() -> None:
    from safeacc.cycles import CYCLE_NAMES

    for name in CYCLE_NAMES:
        check_cycle(load_cycle(name))
    check_cycle(load_cycle("hwfet+artemis_motorway_130+artemis_road+artemis_motorway_150"))


def test_certify_and_stress_bounds() -> None:
    with pytest.raises(ConfigError, match="mass 1e\\+09 kg"):
        default_worst_case(mass_kg=1e9)  # used to say "v_max must be > 0"
    for kw in ({"grade": 0.5}, {"v_max_mps": 1e6}, {"lead_decel_mps2": 100.0}, {"dt_s": 1e-9}):
        with pytest.raises(ConfigError):
            default_worst_case(**kw)
    with pytest.raises(ConfigError, match="mass"):
        StressConfig(masses=(1e9,))
    with pytest.raises(ConfigError, match="gap range"):
        StressConfig(gap_range_m=(5.5, 1e12))


def test_certification_work_is_capped_before_it_starts(monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 15 item 5: no hang, no TiB allocation: each cap is refused before any plant
    rollout runs (a rollout here fails the test; without its cap, default_grid would raise
    MemoryError and algorithm1 would return, neither the ConfigError expected)."""
    from safeacc.safety import certify as certify_module
    from safeacc.safety.certify import algorithm1, certify, default_grid, gain_search

    def no_rollout(*args: object, **kwargs: object) -> None:
        raise AssertionError("a plant rollout ran before the cap refused the work")

    from safeacc.safety import plant as plant_module

    monkeypatch.setattr(certify_module, "plant_rollout", no_rollout)
    monkeypatch.setattr(plant_module, "plant_rollout", no_rollout)
    wc = default_worst_case()
    for call, match in [
        (lambda: default_grid(wc, gap_step_m=1e-9), "grid of 1.95e\\+11 gaps"),
        (lambda: default_grid(wc, closing_step_mps=1e-9), "closing speeds"),
        (lambda: default_grid(wc, gap_max_m=math.nan), "finite"),
        (lambda: default_grid(wc, gap_max_m=1.0), "must exceed its start"),
        (lambda: certify(wc=wc, horizon_s=1e9), "horizon"),
        (lambda: certify(wc=wc, t_inf_s=1e12), "t_inf"),
        (lambda: certify(wc=wc, gaps_m=np.linspace(5, 200, 1000)), "grid points"),
        (lambda: certify("stopping", wc=wc, gaps_m=np.linspace(5, 200, 400), horizon_s=600.0),
         "plant steps"),
        (lambda: gain_search(np.linspace(0.1, 1, 100), np.linspace(1, 10, 100), wc),
         "plant steps"),
        (lambda: algorithm1(0.2, 5.0, np.zeros(10**5), 0.0, -1.0, 1.0, 0.1, 600.0),
         "Algorithm 1 samples"),
    ]:
        with pytest.raises(ConfigError, match=match):
            call()
