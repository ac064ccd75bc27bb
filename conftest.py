"""Shared fixtures: the truck model, the raw preset JSON (for hand calculations written
independently of `safeacc.truck`) and a writer for short drive-cycle CSVs."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

import safeacc
from safeacc.truck import TruckModel

PRESET_PATH = Path(safeacc.__file__).parent / "data" / "trucks" / "clemson_amt.json"
CYCLE_DIR = Path(safeacc.__file__).parent / "data" / "cycles"


@pytest.fixture(scope="session")
def preset() -> dict:
    """The shipped truck preset as plain JSON (no safeacc code involved)."""
    return json.loads(PRESET_PATH.read_text())


@pytest.fixture(scope="session")
def truck() -> TruckModel:
    return TruckModel()


def _write(path: Path, times: Sequence[float], speeds: Sequence[float]) -> Path:
    lines = ["time_s,speed_mps"] + [f"{t:g},{v:.6f}" for t, v in zip(times, speeds, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def write_cycle(tmp_path: Path) -> Callable[..., Path]:
    """write_cycle(speeds, name="lead.csv", times=None) -> path of a 1 Hz `time_s,speed_mps` CSV."""

    def make(speeds: Sequence[float], name: str = "lead.csv",
             times: Sequence[float] | None = None) -> Path:
        speeds = list(speeds)
        ts = list(times) if times is not None else list(np.arange(len(speeds), dtype=float))
        return _write(tmp_path / name, ts, speeds)

    return make


@pytest.fixture(autouse=True)
def _restore_denormals():
    """Training sets torch's flush-denormal mode (a process-wide FPU flag, faster Adam on CPU);
    hypothesis refuses to draw floats under it, so put it back after every test."""
    yield
    import sys

    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_flush_denormal(False)
