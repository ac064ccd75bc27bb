"""Drive cycles: shipped names, PROVENANCE distances, FTP-75, concatenation, exact position and
acceleration of the linear trace, lead-speed noise, CSV paths and malformed CSVs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safeacc.cycles import CYCLE_NAMES, SHIPPED, DriveCycle, load_cycle, read_cycle_csv
from safeacc.errors import CycleFormatError, UnknownNameError

# published distances (PROVENANCE.md) [km]
DISTANCES_KM = {"udds": 12.0, "hwfet": 16.5, "artemis_urban": 4.87, "artemis_road": 17.27,
                "artemis_motorway_130": 28.7, "artemis_motorway_150": 29.5}


@pytest.fixture(scope="module")
def cycles() -> dict[str, DriveCycle]:
    return {name: load_cycle(name) for name in CYCLE_NAMES}


def test_every_shipped_name_loads(cycles):
    assert set(SHIPPED) <= set(CYCLE_NAMES) and "ftp75" in CYCLE_NAMES
    for name, c in cycles.items():
        assert c.name == name
        assert c.time_s[0] == 0.0
        assert np.all(np.diff(c.time_s) > 0), name
        assert np.all(c.speed_mps >= 0) and np.all(np.isfinite(c.speed_mps)), name
        assert c.speed_mps.max() < 45.0, name  # km/h / 3.6 (150 km/h = 41.7 m/s)
        assert c.duration_s > 500.0 and c.distance_m > 4000.0, name


@pytest.mark.parametrize("name", sorted(DISTANCES_KM))
def test_distance_matches_provenance(cycles, name):
    assert cycles[name].distance_m / 1000.0 == pytest.approx(DISTANCES_KM[name], rel=0.01)


def test_names_are_case_and_space_insensitive():
    a = load_cycle("hwfet")
    b = load_cycle(" HWFET ")
    np.testing.assert_array_equal(a.speed_mps, b.speed_mps)


def test_unknown_cycle_name():
    with pytest.raises(UnknownNameError, match="no_such_cycle"):
        load_cycle("no_such_cycle")
    with pytest.raises(UnknownNameError):
        load_cycle("")


def test_ftp75_is_udds_then_udds_1_to_505(cycles):
    ftp, udds = cycles["ftp75"], cycles["udds"]
    assert ftp.duration_s == 1874.0
    assert udds.duration_s == 1369.0
    np.testing.assert_array_equal(ftp.time_s, np.arange(1875.0))
    np.testing.assert_array_equal(ftp.speed_mps[:1370], udds.speed_mps)
    np.testing.assert_array_equal(ftp.speed_mps[1370:], udds.speed_mps[1:506])
    assert ftp.distance_m == pytest.approx(udds.distance_m + float(udds.position(505.0)))
    t = np.linspace(1369.0, 1874.0, 777)
    np.testing.assert_allclose(ftp.speed(t), udds.speed(t - 1369.0))


def test_concatenation(cycles):
    a, b = cycles["hwfet"], cycles["artemis_motorway_130"]
    c = load_cycle("hwfet+artemis_motorway_130")
    assert c.name == "hwfet+artemis_motorway_130"
    assert c.duration_s == a.duration_s + b.duration_s
    assert c.distance_m == pytest.approx(a.distance_m + b.distance_m)
    assert np.all(np.diff(c.time_s) > 0)
    t = np.linspace(0.0, b.duration_s, 999)
    np.testing.assert_allclose(c.speed(a.duration_s + t), b.speed(t))
    np.testing.assert_allclose(c.speed(t[t <= a.duration_s]), a.speed(t[t <= a.duration_s]))
    np.testing.assert_allclose(c.position(a.duration_s + t), a.distance_m + b.position(t))
    # the same with the method and with three parts
    d = a.then(b)
    np.testing.assert_array_equal(d.speed_mps, c.speed_mps)
    e = load_cycle("artemis_road+artemis_motorway_150+hwfet")
    assert e.duration_s == pytest.approx(
        cycles["artemis_road"].duration_s + cycles["artemis_motorway_150"].duration_s
        + a.duration_s)


@pytest.mark.parametrize("name", ["udds", "artemis_motorway_150"])
def test_position_is_exact_integral(cycles, name):
    c = cycles[name]
    # fine numerical integration (trapezoid at 0.001 s) of the interpolated speed
    tf = np.arange(0.0, c.duration_s + 1e-9, 0.001)
    vf = c.speed(tf)
    numeric = np.concatenate([[0.0], np.cumsum(0.5 * (vf[1:] + vf[:-1]) * np.diff(tf))])
    idx = np.random.default_rng(3).integers(0, len(tf), 400)
    np.testing.assert_allclose(c.position(tf[idx]), numeric[idx], atol=1e-3)
    assert float(c.position(c.duration_s)) == pytest.approx(c.distance_m)
    assert float(c.position(0.0)) == 0.0
    # held at the ends
    assert float(c.position(-5.0)) == 0.0
    assert float(c.position(c.duration_s + 100.0)) == pytest.approx(c.distance_m)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 40.0), min_size=2, max_size=30),
       st.lists(st.floats(0.2, 5.0), min_size=29, max_size=29))
def test_position_and_acceleration_of_arbitrary_trace(speeds, steps):
    t = np.concatenate([[0.0], np.cumsum(steps[: len(speeds) - 1])])
    v = np.asarray(speeds)
    c = DriveCycle("x", t, v)
    for k in range(len(t) - 1):
        slope = (v[k + 1] - v[k]) / (t[k + 1] - t[k])
        for f in (0.0, 0.3, 0.999):
            tk = t[k] + f * (t[k + 1] - t[k])
            assert float(c.acceleration(tk)) == pytest.approx(slope, rel=1e-9, abs=1e-9)
        # exact integral of the segment: trapezoid
        seg = float(c.position(t[k + 1]) - c.position(t[k]))
        assert seg == pytest.approx(0.5 * (v[k] + v[k + 1]) * (t[k + 1] - t[k]),
                                    rel=1e-9, abs=1e-9)
        # inside the segment: v_k tau + a tau^2 / 2
        tau = 0.4 * (t[k + 1] - t[k])
        assert float(c.position(t[k] + tau) - c.position(t[k])) == pytest.approx(
            v[k] * tau + 0.5 * slope * tau**2, rel=1e-9, abs=1e-9)
    assert float(c.acceleration(t[-1] + 1.0)) == 0.0  # trace over: lead holds


def test_acceleration_is_derivative_of_speed(cycles):
    c = cycles["artemis_urban"]
    t = np.arange(0.0, c.duration_s - 1.0, 0.1) + 0.05  # midpoints, never on a knot
    h = 1e-4
    np.testing.assert_allclose(c.acceleration(t), (c.speed(t + h) - c.speed(t - h)) / (2 * h),
                               atol=1e-6)
    np.testing.assert_allclose((c.position(t + h) - c.position(t - h)) / (2 * h), c.speed(t),
                               atol=1e-6)


def test_noise_deterministic_nonnegative_zero_when_standing(cycles):
    base = cycles["ftp75"]
    a = base.with_noise(np.random.default_rng(7), 0.5)
    b = base.with_noise(np.random.default_rng(7), 0.5)
    c = base.with_noise(np.random.default_rng(8), 0.5)
    np.testing.assert_array_equal(a.speed_mps, b.speed_mps)
    assert not np.array_equal(a.speed_mps, c.speed_mps)
    for n in (a, c):
        np.testing.assert_array_equal(n.time_s, base.time_s)
        assert np.all(n.speed_mps >= 0.0)
        standing = base.speed_mps == 0.0
        assert standing.sum() > 100
        np.testing.assert_array_equal(n.speed_mps[standing], 0.0)
        moving = ~standing
        dev = n.speed_mps[moving] - base.speed_mps[moving]
        assert 0.2 < float(np.std(dev)) < 1.0  # about the requested 0.5 m/s
        assert np.any(dev != 0.0)
    assert base.with_noise(np.random.default_rng(7), 0.0) is base


# ----------------------------------------------------------------------------- CSV files
def test_csv_path_works_like_a_name(write_cycle, tmp_path, cycles):
    base = cycles["hwfet"]
    path = write_cycle(base.speed_mps, name="my_hwfet.csv")
    c = load_cycle(path)
    np.testing.assert_allclose(c.speed_mps, base.speed_mps, atol=1e-6)
    assert c.distance_m == pytest.approx(base.distance_m, rel=1e-6)
    assert load_cycle(str(path)).duration_s == base.duration_s
    # in a concatenation, too
    joined = load_cycle(f"{path}+artemis_road")
    assert joined.duration_s == base.duration_s + cycles["artemis_road"].duration_s
    # and in the env
    from safeacc.envs import TruckACCEnv

    short = write_cycle([0, 1, 2, 3, 4, 5, 5, 5, 5, 5, 5], name="short.csv")
    env = TruckACCEnv("highway-eval", cycle=str(short))
    assert env.base_cycle.duration_s == 10.0
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    # the missing file is an unknown name, not a crash
    with pytest.raises(UnknownNameError, match="missing.csv"):
        load_cycle(tmp_path / "missing.csv")


def test_csv_column_order_spacing_and_offset(tmp_path):
    p = tmp_path / "odd.csv"
    p.write_text("speed_mps, time_s ,note\n0,10,a\n2,12,b\n2,13.5,c\n\n0,14,d\n")
    c = read_cycle_csv(p)
    np.testing.assert_array_equal(c.time_s, [0.0, 2.0, 3.5, 4.0])  # shifted to start at 0
    np.testing.assert_array_equal(c.speed_mps, [0.0, 2.0, 2.0, 0.0])
    assert c.distance_m == pytest.approx(2.0 + 3.0 + 0.5)
    assert c.name == "odd"


MALFORMED = {
    "missing_column": ("time_s,velocity\n0,0\n1,1\n", 1, "speed_mps"),
    "non_numeric": ("time_s,speed_mps\n0,0\n1,abc\n2,1\n", 3, "not a number"),
    "negative_speed": ("time_s,speed_mps\n0,0\n1,2\n2,-1.5\n", 4, "negative speed"),
    "time_not_increasing": ("time_s,speed_mps\n0,0\n1,1\n1,2\n", 4, "not after"),
    "time_decreasing": ("time_s,speed_mps\n0,0\n2,1\n1,2\n", 4, "not after"),
    "nan_value": ("time_s,speed_mps\n0,0\n1,nan\n", 3, "not finite"),
    "short_row": ("time_s,speed_mps\n0,0\n1\n2,1\n", 3, "columns"),
    # two speed columns (e.g. km/h and m/s both renamed): the first was taken silently
    "two_speed_columns": ("time_s,speed_mps,speed_mps\n0,0,0\n1,1,3.6\n", 1,
                          "'speed_mps' appears 2 times"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_csv_names_file_row_and_problem(tmp_path, case):
    text, row, problem = MALFORMED[case]
    path = tmp_path / f"{case}.csv"
    path.write_text(text)
    with pytest.raises(CycleFormatError) as exc:
        load_cycle(path)
    msg = str(exc.value)
    assert str(path) in msg
    assert f"row {row}" in msg, msg
    assert problem in msg, msg
    assert "\n" not in msg
    # through the env as well
    from safeacc.envs import TruckACCEnv

    with pytest.raises(CycleFormatError, match=f"row {row}"):
        TruckACCEnv("highway-eval", cycle=str(path))


@pytest.mark.parametrize("text", ["", "\n\n  \n"])
def test_empty_csv(tmp_path, text):
    path = tmp_path / "empty.csv"
    path.write_text(text)
    with pytest.raises(CycleFormatError) as exc:
        load_cycle(path)
    msg = str(exc.value)
    assert str(path) in msg and "empty" in msg


def test_header_only_or_single_row_csv(tmp_path):
    for text in ("time_s,speed_mps\n", "time_s,speed_mps\n0,1\n"):
        path = tmp_path / "tiny.csv"
        path.write_text(text)
        with pytest.raises(CycleFormatError, match="two data rows") as exc:
            load_cycle(path)
        assert str(path) in str(exc.value)


def test_cycle_format_error_is_a_value_error(tmp_path):
    """Our own error, not whatever ValueError float('x') raises: a CycleFormatError (also a
    ValueError and a SafeACCError, so callers catching either see it) naming file, row, column
    and value in one line."""
    from safeacc.errors import CycleFormatError, SafeACCError

    path = tmp_path / "bad.csv"
    path.write_text("time_s,speed_mps\n0,0\n1,x\n")
    with pytest.raises(CycleFormatError) as exc:
        read_cycle_csv(path)
    assert type(exc.value) is CycleFormatError
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, SafeACCError)
    assert str(exc.value) == f"{path}: row 3: speed_mps 'x' is not a number"
