"""`safeacc sweep` on a local Ray: a two-trial quick sweep writes its summary; a trial whose
worker is killed (SIGKILL) or raises is retried from its newest checkpoint; a driver killed
mid-sweep and run again completes every trial. In all of them each progress.csv has no gaps
and no duplicated rows: the kill comes after an episode logged past the checkpoint, so a resume
that did not cut progress.csv back would log that episode twice."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from safeacc.cli import main
from safeacc.sweep.trial import FAULT_ENV
from safeacc.training.progress import CSV_COLUMNS

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One local Ray for the in-process sweeps of this module (the sweep joins a running one
    and leaves it running): saves its start-up per test."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             logging_level="warning")
    yield
    ray.shutdown()

# tiny trials: 480 env steps (4 envs x 8 steps per iteration), a checkpoint every 160, episodes
# of 15 agent steps (so episodes end between checkpoints), learning from step 64
TINY = ["--profile", "quick", "--steps", "480", "--checkpoint-every", "160",
        "--set", "max_episode_steps=15", "--set", "min_replay=64",
        "--validation-episodes", "1", "--no-progress"]


@pytest.fixture(scope="module")
def short_cycle(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A 160 s lead trace for validation and evaluation (the real cycles take ~1 min)."""
    speeds = np.concatenate([np.linspace(0, 18, 40), np.full(80, 18.0), np.linspace(18, 0, 40)])
    path = tmp_path_factory.mktemp("cycle") / "short.csv"
    path.write_text("time_s,speed_mps\n" + "".join(f"{i},{v:.4f}\n"
                                                   for i, v in enumerate(speeds)))
    return str(path)


def check_progress(run: Path, env_steps: int) -> list[dict[str, str]]:
    """progress.csv of a finished trial: episodes 0..n-1 once each, steps non-decreasing,
    no row repeated, nothing past the run's env steps."""
    with open(run / "progress.csv", newline="") as fh:
        assert fh.readline().strip() == ",".join(CSV_COLUMNS)
        fh.seek(0)
        rows = list(csv.DictReader(fh))
    assert rows, run
    assert [int(r["episode"]) for r in rows] == list(range(len(rows))), run
    steps = [int(r["step"]) for r in rows]
    assert steps == sorted(steps) and steps[-1] <= env_steps, run
    keyed = [tuple(v for k, v in r.items() if k != "wall_time_s") for r in rows]
    assert len(set(keyed)) == len(keyed), run
    return rows


def check_complete(out: Path, names: list[str]) -> dict[str, dict]:
    """Every trial trained to its steps, evaluated, summarised; their done.json by name."""
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(t["name"] for t in summary["trials"]) == sorted(names)
    assert all(t["error"] is None for t in summary["trials"]), summary["trials"]
    assert "## Groups, selected checkpoint" in (out / "summary.md").read_text()
    done = {}
    for name in names:
        run = out / "trials" / name
        done[name] = json.loads((run / "done.json").read_text())
        assert done[name]["env_steps"] == 480 and done[name]["finished"]
        # training throughput (learning, checkpoints) is below the collection rate alone
        assert 0 < done[name]["train_env_steps_per_s"] < done[name]["env_steps_per_s"]
        assert done[name]["train_wall_s"] > 0
        ev = json.loads((run / "eval.json").read_text())
        assert set(ev["final"]["eval"]) == {"highway-eval", "urban-eval"}
        assert ev["final"]["checkpoint"] == "policy_000000480.pt"
        gaps = [c["mean_inrange_gap_m"] for c in ev["candidates"]]  # validation's, too
        assert all(g is None or g > 0 for g in gaps), gaps
        check_progress(run, 480)
    return done


def test_two_trial_sweep_with_killed_workers_resumes_from_checkpoints(
        tmp_path: Path, short_cycle: str, monkeypatch: pytest.MonkeyPatch) -> None:
    marks = tmp_path / "marks"
    monkeypatch.setenv(FAULT_ENV, f"kill:{marks}")  # each trial SIGKILLs its worker once
    out = tmp_path / "sweep"
    code = main(["sweep", "--seeds", "0,1", "--safety", "ecbf", *TINY, "--eval-cycle",
                 short_cycle, "--out", str(out)])
    assert code == 0
    names = ["ecbf_paper_seed0", "ecbf_paper_seed1"]
    done = check_complete(out, names)
    for name in names:
        assert (marks / f"{name}.fault").read_text().startswith("kill")
        # the retry continued from a checkpoint, not from scratch
        assert done[name]["resumed_from"] in (160, 320), done[name]
        lock = out / "trials" / f".{name}.lock"
        assert len(lock.read_text().splitlines()) == 2  # the killed attempt and the retry
    summary = json.loads((out / "summary.json").read_text())
    (group,) = summary["groups"]
    assert group["group"] == "ecbf_paper" and group["seeds"] == [0, 1]
    assert group["final_hwy_mpg"]["n"] == 2
    # a finished sweep run again trains nothing and evaluates nothing
    stamp = {n: (out / "trials" / n / "eval.json").stat().st_mtime_ns for n in names}
    monkeypatch.delenv(FAULT_ENV)
    assert main(["sweep", "--seeds", "0,1", "--safety", "ecbf", *TINY, "--eval-cycle",
                 short_cycle, "--out", str(out)]) == 0
    assert {n: (out / "trials" / n / "eval.json").stat().st_mtime_ns for n in names} == stamp
    for name in names:  # no worker started
        assert len((out / "trials" / f".{name}.lock").read_text().splitlines()) == 2
    # a trial is an ordinary run directory: `safeacc train --resume` continues it
    run = out / "trials" / names[0]
    assert main(["train", "--out", str(run), "--resume", "--steps", "512", "--no-progress"]) == 0
    check_progress(run, 512)


def test_a_trial_that_raises_is_retried_from_its_checkpoint(
        tmp_path: Path, short_cycle: str, monkeypatch: pytest.MonkeyPatch) -> None:
    marks = tmp_path / "marks"
    monkeypatch.setenv(FAULT_ENV, f"raise:{marks}")
    out = tmp_path / "sweep"
    code = main(["sweep", "--seeds", "3", "--safety", "reward-shaping", *TINY,
                 "--eval-cycle", short_cycle, "--out", str(out)])
    assert code == 0
    name = "reward-shaping_shaping_seed3"
    done = check_complete(out, [name])
    assert (marks / f"{name}.fault").read_text().startswith("raise")
    assert done[name]["resumed_from"] in (160, 320)
    config = json.loads((out / "trials" / name / "config.json").read_text())
    assert config["run"]["safety"] == "reward-shaping" and config["env"]["filter"] is None


def test_killed_driver_rerun_completes_every_trial(tmp_path: Path, short_cycle: str) -> None:
    out = tmp_path / "sweep"
    argv = [sys.executable, "-m", "safeacc", "sweep", "--seeds", "0,1", "--safety",
            "ecbf", *TINY, "--steps", "960", "--eval-cycle", short_cycle, "--out", str(out)]
    env = {k: v for k, v in os.environ.items() if k != FAULT_ENV}
    names = ["ecbf_paper_seed0", "ecbf_paper_seed1"]
    proc = subprocess.Popen(argv, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if any((out / "trials" / n / "checkpoint_000000160.pt").exists() for n in names):
                break
            time.sleep(0.1)
        assert proc.poll() is None, "the sweep ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)  # the driver only: its Ray ends the job's workers
        proc.wait()
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # whatever Ray left of the killed session
        except ProcessLookupError:
            pass
    assert not (out / "summary.json").exists()
    unfinished = [n for n in names if not (out / "trials" / n / "done.json").exists()]
    assert unfinished, "every trial finished before the driver was killed"
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert all(t["error"] is None and t["env_steps"] == 960 for t in summary["trials"])
    for name in names:
        rows = check_progress(out / "trials" / name, 960)
        assert int(rows[-1]["step"]) > 160
    resumed = [json.loads((out / "trials" / n / "done.json").read_text())["resumed_from"]
               for n in unfinished]
    assert any(r > 0 for r in resumed), resumed  # picked up from a checkpoint


def test_a_trial_failing_after_its_retries_is_reported_and_summarised(
        tmp_path: Path, short_cycle: str, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setenv(FAULT_ENV, f"raise:{tmp_path / 'marks'}")
    out = tmp_path / "sweep"
    code = main(["sweep", "--seeds", "0", *TINY, "--max-retries", "0", "--eval-cycle",
                 short_cycle, "--out", str(out)])
    assert code == 1
    assert "injected fault" in capsys.readouterr().out
    (trial,) = json.loads((out / "summary.json").read_text())["trials"]
    assert "injected fault" in trial["error"] and not (out / "trials" / trial["name"] /
                                                        "done.json").exists()
    monkeypatch.delenv(FAULT_ENV)  # the same command again finishes it from its checkpoint
    assert main(["sweep", "--seeds", "0", *TINY, "--eval-cycle", short_cycle, "--out",
                 str(out)]) == 0
    done = json.loads((out / "trials" / trial["name"] / "done.json").read_text())
    assert done["resumed_from"] in (160, 320)
    check_progress(out / "trials" / trial["name"], 480)
