"""Bad input, every subcommand: one line on stderr naming what was wrong, exit 2, no traceback
and no output file, half-written or whole (issue 15's corpus; add a case for every report).

The first 60 cases are the review's; the rest were found while fixing them."""

from __future__ import annotations

import collections
import json
import shutil
from pathlib import Path

import pytest
import torch

from safeacc.cli import main
from safeacc.pretrained import default_checkpoint

UNWRITABLE = "/sys/safeacc_out"  # a read-only file system even for root (tests run as root)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    f = {"dir": d}
    f["a_file"] = d / "a_file"
    f["a_file"].write_text("x")
    f["a_dir"] = d / "a_dir.json"
    f["a_dir"].mkdir()
    rows = ["time_s,speed_mps"]
    f["fast"] = d / "fast.csv"  # 1e20 m/s lead
    f["fast"].write_text("\n".join(rows + ["0,0", "1,1e20", "2,0"]) + "\n")
    f["jerky"] = d / "jerky.csv"  # 0 -> 100 m/s in one second
    f["jerky"].write_text("\n".join(rows + ["0,0", "1,100", "2,100"]) + "\n")
    f["eternal"] = d / "eternal.csv"  # a lead trace of 1e300 s
    f["eternal"].write_text("\n".join(rows + ["0,0", "1e300,10"]) + "\n")
    f["text"] = d / "text.csv"
    f["text"].write_text("time_s,speed_mps\n0,zero\n1,2\n")
    f["garbage"] = d / "garbage.pt"
    f["garbage"].write_bytes(b"\x00not a checkpoint" * 50)
    f["tensor"] = d / "tensor.pt"  # a tensor where the checkpoint dict belongs
    torch.save(torch.zeros(3), f["tensor"])
    f["empty_run"] = d / "empty_run"
    f["empty_run"].mkdir()
    # added after the review's list (issue 15: "cases beyond this list are checked too")
    f["steep"] = d / "steep.csv"  # 0 -> 30 m/s in one second: plausible speed, 30 m/s^2
    f["steep"].write_text("\n".join(rows + ["0,0", "1,30", "2,30"]) + "\n")
    f["header_only"] = d / "header_only.csv"
    f["header_only"].write_text("time_s,speed_mps\n")
    f["backwards"] = d / "backwards.csv"
    f["backwards"].write_text("\n".join(rows + ["0,0", "2,1", "1,1"]) + "\n")
    f["binary"] = d / "binary.csv"
    f["binary"].write_bytes(b"\xff\xfe\x00\x81" * 40)
    f["no_header"] = d / "no_header.csv"
    f["no_header"].write_text("0,0\n1,1\n2,2\n")
    f["nan_speed"] = d / "nan_speed.csv"
    f["nan_speed"].write_text("\n".join(rows + ["0,0", "1,nan", "2,0"]) + "\n")
    f["dense"] = d / "dense.csv"  # samples 1 us apart
    f["dense"].write_text("\n".join(rows + ["0,0", "0.000001,0", "1,0"]) + "\n")
    ckpt = default_checkpoint("rl-ecbf")
    data = torch.load(ckpt, weights_only=True)
    actor = data["learner"]["actor"]
    first = next(k for k, v in actor.items() if v.ndim == 2)
    actor[first] = torch.zeros(actor[first].shape[0], 10)  # a consistent 10-input actor
    data["learner"]["obs_dim"] = 10
    f["obs10"] = d / "obs10.pt"
    torch.save(data, f["obs10"])
    data = torch.load(ckpt, weights_only=True)
    data["learner"]["actor"][first] = torch.zeros(7, 3)  # fits nothing
    f["misshapen"] = d / "misshapen.pt"
    torch.save(data, f["misshapen"])
    data = torch.load(ckpt, weights_only=True)
    data["learner"]["obs_dim"] = 8.5
    f["obs_float"] = d / "obs_float.pt"
    torch.save(data, f["obs_float"])
    f["garbage_run"] = d / "garbage_run"  # select over a run whose checkpoint is garbage
    f["garbage_run"].mkdir()
    (f["garbage_run"] / "checkpoint_000000100.pt").write_bytes(b"\x00garbage" * 100)
    f["bad_config_run"] = d / "bad_config_run"  # resume with checkpoint_every 0 in config
    f["bad_config_run"].mkdir()
    (f["bad_config_run"] / "config.json").write_text(json.dumps({
        "run": {"safety": "ecbf", "scenarios": ["highway-train"], "profile": "quick",
                "steps": 100, "seed": 0, "checkpoint_every": 0, "agent": "hmpo"},
        "agent": {}, "loop": {}, "env": {}}))
    f["junk_config_run"] = d / "junk_config_run"
    f["junk_config_run"].mkdir()
    (f["junk_config_run"] / "config.json").write_text("{not json")
    return f


def cases(f: dict[str, Path]) -> list[tuple[str, list[str], Path | None]]:
    """(id, argv, the output file that must not appear)."""
    d = f["dir"]
    ev = ["evaluate", "--controller", "pid", "--scenario", "urban-eval"]
    cert = ["certify"]
    st = ["stress", "--cycle", "udds", "--mass", "9000", "--episodes", "1", "--max-steps", "20",
          "--quiet"]
    tr = ["train", "--profile", "quick", "--no-progress"]
    return [
        # evaluate: plausibility of the scenario
        ("eval-mass-huge", [*ev, "--mass", "1e308"], None),
        ("eval-mass-1e9", [*ev, "--mass", "1e9"], None),
        ("eval-mass-tiny", [*ev, "--mass", "1e-9"], None),
        ("eval-mass-negative", [*ev, "--mass", "-5"], None),
        ("eval-grade-0.5", [*ev, "--grade", "0.5"], None),
        ("eval-v-set-1e6", [*ev, "--v-set", "1e6"], None),
        ("eval-v-set-0", [*ev, "--v-set", "0"], None),
        ("eval-gap-0", [*ev, "--initial-gap", "0"], None),
        ("eval-gap-huge", [*ev, "--initial-gap", "1e12"], None),
        ("eval-seed-negative", [*ev, "--seed", "-1"], None),
        ("eval-mass-nan", [*ev, "--mass", "nan"], None),
        # evaluate: cycles
        ("eval-cycle-missing", ["evaluate", "--cycle", str(d / "nope.csv")], None),
        ("eval-cycle-trailing-plus", ["evaluate", "--cycle", "udds+"], None),
        ("eval-cycle-1e20", ["evaluate", "--cycle", str(f["fast"])], None),
        ("eval-cycle-100-m-s2", ["evaluate", "--cycle", str(f["jerky"])], None),
        ("eval-cycle-1e300-s", ["evaluate", "--cycle", str(f["eternal"])], None),
        ("eval-cycle-text", ["evaluate", "--cycle", str(f["text"])], None),
        # evaluate: controllers and checkpoints
        ("eval-controller-unknown", ["evaluate", "--controller", "nosuch", "--scenario",
                                     "urban-eval"], None),
        ("eval-pid-with-checkpoint", [*ev, "--checkpoint", str(f["garbage"])], None),
        ("eval-rl-no-checkpoint", ["evaluate", "--controller", "rl", "--scenario",
                                   "urban-eval"], None),
        ("eval-rl-garbage", ["evaluate", "--controller", "rl", "--checkpoint", str(f["garbage"]),
                             "--scenario", "urban-eval"], None),
        ("eval-rl-tensor", ["evaluate", "--controller", "rl", "--checkpoint", str(f["tensor"]),
                            "--scenario", "urban-eval"], None),
        # evaluate: output paths (checked before the episode runs)
        ("eval-json-unwritable", [*ev, "--json", f"{UNWRITABLE}/x.json"], None),
        ("eval-json-parent-is-file", [*ev, "--json", str(f["a_file"] / "x.json")], None),
        ("eval-json-is-dir", [*ev, "--json", str(f["a_dir"])], None),
        ("eval-plot-suffix", [*ev, "--plot", str(d / "trace.xyz")], d / "trace.xyz"),
        ("eval-plot-unwritable", [*ev, "--plot", f"{UNWRITABLE}/x.png"], None),
        # evaluate: filter gains
        ("eval-k1-without-ecbf", [*ev, "--k1", "0.5"], None),
        ("eval-k2-negative", [*ev, "--filter", "ecbf", "--k2", "-1"], None),
        # certify
        ("certify-horizon-1e9", [*cert, "--horizon", "1e9"], None),
        ("certify-gap-step-1e-9", [*cert, "--gap-step", "1e-9"], None),
        ("certify-closing-step-1e-9", [*cert, "--closing-step", "1e-9"], None),
        ("certify-gap-max-nan", [*cert, "--gap-max", "nan"], None),
        ("certify-mass-1e9", [*cert, "--mass", "1e9"], None),
        ("certify-k1-negative", [*cert, "--k1", "-1"], None),
        ("certify-k1-1e300", [*cert, "--k1", "1e300"], None),
        ("certify-dt-0", [*cert, "--dt", "0"], None),
        ("certify-t-inf-1e12", [*cert, "--t-inf", "1e12"], None),
        ("certify-json-is-dir", [*cert, "--json", str(f["a_dir"])], None),
        ("certify-plot-suffix", [*cert, "--plot", str(d / "cert.xyz")], d / "cert.xyz"),
        # stress
        ("stress-seed-negative", [*st, "--seed", "-1"], None),
        ("stress-mass-0", ["stress", "--mass", "0", "--quiet"], None),
        ("stress-mass-1e9", ["stress", "--mass", "1e9", "--quiet"], None),
        ("stress-workers-0", [*st, "--workers", "0"], None),
        ("stress-episodes-0", ["stress", "--episodes", "0", "--quiet"], None),
        ("stress-cycle-trailing-plus", ["stress", "--cycle", "udds+", "--quiet"], None),
        ("stress-gap-min-0", [*st, "--gap-min", "0"], None),
        ("stress-json-unwritable", [*st, "--json", f"{UNWRITABLE}/s.json"], None),
        # train
        ("train-seed-negative", [*tr, "--seed", "-1", "--out", str(d / "t1")], d / "t1"),
        ("train-seed-huge", [*tr, "--seed", str(2**62), "--out", str(d / "t9")], d / "t9"),
        ("train-scenario-empty", [*tr, "--scenario", "", "--out", str(d / "t2")], d / "t2"),
        ("train-out-is-file", [*tr, "--out", str(f["a_file"])], None),
        ("train-out-unwritable", [*tr, "--out", f"{UNWRITABLE}/run"], None),
        ("train-reward-unknown", [*tr, "--reward", "nosuch", "--out", str(d / "t3")], d / "t3"),
        ("train-reward-set-text", [*tr, "--reward-set", "w_z=abc", "--out", str(d / "t4")],
         d / "t4"),
        ("train-set-checkpoint-every-0", [*tr, "--checkpoint-every", "0", "--out",
                                          str(d / "t5")], d / "t5"),
        ("train-set-unknown", [*tr, "--set", "nope=1", "--out", str(d / "t6")], d / "t6"),
        ("train-resume-nothing", [*tr, "--resume", "--out", str(f["empty_run"])], None),
        # bound
        ("bound-no-scenario", ["bound", "--quiet"], None),
        ("bound-k1-zero", ["bound", "--scenario", "urban-eval", "--k1", "0", "--quiet"], None),
        ("bound-training-scenario", ["bound", "--scenario", "urban-train", "--quiet"], None),
        ("bound-mass-1e9", ["bound", "--scenario", "urban-eval", "--mass", "1e9", "--quiet"],
         None),
        ("bound-dt-not-multiple", ["bound", "--scenario", "urban-eval", "--dt", "0.3",
                                   "--quiet"], None),
        ("bound-reference-unknown", ["bound", "--scenario", "urban-eval", "--reference",
                                     "nosuch", "--quiet"], None),
        ("bound-json-is-dir", ["bound", "--scenario", "urban-eval", "--json", str(f["a_dir"]),
                               "--quiet"], None),
        ("bound-plot-suffix", ["bound", "--scenario", "urban-eval", "--plot",
                               str(d / "bound.xyz"), "--quiet"], d / "bound.xyz"),
        ("bound-cycle-text", ["bound", "--cycle", str(f["text"]), "--quiet"], None),
        # train: reward variants
        ("train-reward-set-unknown-key", [*tr, "--reward", "eco", "--reward-set", "w_q=1",
                                          "--out", str(d / "t7")], d / "t7"),
        ("train-filter-set-with-shaping", [*tr, "--safety", "reward-shaping", "--filter-set",
                                           "k1=0.3", "--out", str(d / "t8")], d / "t8"),
        # select
        ("select-no-checkpoints", ["select", str(f["empty_run"])], None),
        ("select-missing-dir", ["select", str(d / "no_run")], None),
        # reproduce
        ("reproduce-out-is-file", ["reproduce", "--pretrained", "--out", str(f["a_file"]),
                                   "--no-progress"], None),
        ("reproduce-out-unwritable", ["reproduce", "--pretrained", "--out", UNWRITABLE,
                                      "--no-progress"], None),
        ("reproduce-too-many-seeds", ["reproduce", "--pretrained", "--seeds", "99", "--out",
                                      str(d / "r1"), "--no-progress"], d / "r1"),
        # argparse itself
        ("unknown-command", ["frobnicate"], None),
        ("unknown-option", ["evaluate", "--frob"], None),
        # ---- beyond the review's list
        ("no-command", [], None),
        ("eval-mass-text", [*ev, "--mass", "heavy"], None),
        ("eval-mass-just-below", [*ev, "--mass", "3999"], None),
        ("eval-v-set-negative", [*ev, "--v-set", "-1"], None),
        ("eval-v-set-41", [*ev, "--v-set", "41"], None),
        ("eval-grade-nan", [*ev, "--grade", "nan"], None),
        ("eval-grade-steep-downhill", [*ev, "--grade", "-0.25"], None),
        ("eval-gap-negative", [*ev, "--initial-gap", "-5"], None),
        ("eval-seed-float", [*ev, "--seed", "1.5"], None),
        ("eval-no-scenario-or-cycle", ["evaluate", "--controller", "pid"], None),
        ("eval-scenario-unknown", ["evaluate", "--scenario", "moon"], None),
        ("eval-filter-unknown", [*ev, "--filter", "magic"], None),
        ("eval-cycle-empty-name", ["evaluate", "--cycle", ""], None),
        ("eval-cycle-leading-plus", ["evaluate", "--cycle", "+hwfet"], None),
        ("eval-cycle-double-plus", ["evaluate", "--cycle", "udds++hwfet"], None),
        ("eval-cycle-directory", ["evaluate", "--cycle", str(d)], None),
        ("eval-cycle-30-m-s2", ["evaluate", "--cycle", str(f["steep"])], None),
        ("eval-cycle-header-only", ["evaluate", "--cycle", str(f["header_only"])], None),
        ("eval-cycle-backwards", ["evaluate", "--cycle", str(f["backwards"])], None),
        ("eval-cycle-binary", ["evaluate", "--cycle", str(f["binary"])], None),
        ("eval-cycle-no-header", ["evaluate", "--cycle", str(f["no_header"])], None),
        ("eval-cycle-nan-speed", ["evaluate", "--cycle", str(f["nan_speed"])], None),
        ("eval-cycle-1-us-samples", ["evaluate", "--cycle", str(f["dense"])], None),
        ("eval-cycle-join-fast", ["evaluate", "--cycle", "udds", "--cycle", str(f["fast"])],
         None),
        ("eval-rl-missing-checkpoint", ["evaluate", "--controller", "rl", "--checkpoint",
                                        str(d / "nope.pt"), "--scenario", "urban-eval"], None),
        ("eval-rl-checkpoint-is-dir", ["evaluate", "--controller", "rl", "--checkpoint",
                                       str(f["empty_run"]), "--scenario", "urban-eval"], None),
        ("eval-rl-obs-dim-10", ["evaluate", "--controller", "rl", "--checkpoint",
                                str(f["obs10"]), "--scenario", "urban-eval"], None),
        ("eval-rl-misshapen-actor", ["evaluate", "--controller", "rl-ecbf", "--checkpoint",
                                     str(f["misshapen"]), "--scenario", "urban-eval"], None),
        ("eval-rl-obs-dim-float", ["evaluate", "--controller", "rl", "--checkpoint",
                                   str(f["obs_float"]), "--scenario", "urban-eval"], None),
        ("eval-json-empty", [*ev, "--json", ""], None),
        ("eval-plot-no-suffix", [*ev, "--plot", str(d / "trace")], d / "trace"),
        ("eval-plot-tmp-suffix", [*ev, "--plot", str(d / "trace.tmp")], d / "trace.tmp"),
        ("eval-plot-is-dir", [*ev, "--plot", str(f["a_dir"])], None),
        ("eval-plot-parent-is-file", [*ev, "--plot", str(f["a_file"] / "x.png")], None),
        ("certify-mass-nan", [*cert, "--mass", "nan"], None),
        ("certify-mass-tiny", [*cert, "--mass", "1e-9"], None),
        ("certify-grade-0.5", [*cert, "--grade", "0.5"], None),
        ("certify-v-max-1e6", [*cert, "--v-max", "1e6"], None),
        ("certify-v-max-0", [*cert, "--v-max", "0"], None),
        ("certify-lead-decel-100", [*cert, "--lead-decel", "100"], None),
        ("certify-lead-decel-nan", [*cert, "--lead-decel", "nan"], None),
        ("certify-z0-huge", [*cert, "--z0", "1e9"], None),
        ("certify-z0-negative", [*cert, "--z0", "-1"], None),
        ("certify-dt-tiny", [*cert, "--dt", "1e-9"], None),
        ("certify-dt-small-busts-budget", [*cert, "--dt", "0.001"], None),
        ("certify-gap-max-below-z0", [*cert, "--gap-max", "3"], None),
        ("certify-gap-max-1e300", [*cert, "--gap-max", "1e300"], None),
        ("certify-gap-step-0", [*cert, "--gap-step", "0"], None),
        ("certify-horizon-negative", [*cert, "--horizon", "-1"], None),
        ("certify-horizon-inf", [*cert, "--horizon", "inf"], None),
        ("certify-margin-negative", [*cert, "--margin", "-1"], None),
        ("certify-stopping-alpha-0", [*cert, "--barrier", "stopping", "--alpha", "0"], None),
        ("certify-stopping-lead-decel-tiny", [*cert, "--barrier", "stopping",
                                              "--assumed-lead-decel", "1e-300"], None),
        ("certify-search-k1-zero", [*cert, "--search", "--k1-grid", "0,1"], None),
        ("certify-search-k1-text", [*cert, "--search", "--k1-grid", "a,b"], None),
        ("certify-search-k2-empty", [*cert, "--search", "--k2-grid", ","], None),
        ("certify-search-many-gains", [*cert, "--search", "--k1-grid",
                                       ",".join(["0.1"] * 300)], None),
        ("certify-search-with-plot", [*cert, "--search", "--plot", str(d / "s.png")],
         d / "s.png"),
        ("certify-plot-pgf-without-latex", [*cert, "--plot", str(d / "c.pgf")], d / "c.pgf")
        if shutil.which("xelatex") is None else ("certify-plot-xyz", [*cert, "--plot",
                                                 str(d / "c2.xyz")], d / "c2.xyz"),
        ("stress-mass-nan", [*st[:3], "--mass", "nan", "--quiet"], None),
        ("stress-mass-just-above", [*st[:3], "--mass", "12001", "--quiet"], None),
        ("stress-gap-max-below-min", [*st, "--gap-min", "10", "--gap-max", "5"], None),
        ("stress-gap-max-huge", [*st, "--gap-max", "1e12"], None),
        ("stress-max-steps-0", [*st[:-3], "--max-steps", "0", "--quiet"], None),
        ("stress-workers-1000", [*st, "--workers", "1000"], None),
        ("stress-margin-negative", [*st, "--margin", "-1"], None),
        ("stress-k1-negative", [*st, "--k1", "-1"], None),
        ("stress-k2-1e300", [*st, "--k2", "1e300"], None),
        ("stress-stopping-alpha-0", [*st, "--filter", "stopping", "--alpha", "0"], None),
        ("stress-cycle-fast", [*st[:1], "--cycle", str(f["fast"]), "--quiet"], None),
        ("stress-json-is-dir", [*st, "--json", str(f["a_dir"])], None),
        ("train-steps-0", [*tr, "--steps", "0", "--out", str(d / "t7")], d / "t7"),
        ("train-scenario-empty-part", [*tr, "--scenario", "urban-train,,highway-train",
                                       "--out", str(d / "t8")], d / "t8"),
        ("train-scenario-unknown", [*tr, "--scenario", "moon", "--out", str(d / "t9")],
         d / "t9"),
        ("train-reward-set-nan", [*tr, "--reward-set", "w_z=nan", "--out", str(d / "t10")],
         d / "t10"),
        ("train-filter-set-k1-negative", [*tr, "--filter-set", "k1=-1", "--out",
                                          str(d / "t11")], d / "t11"),
        ("train-set-batch-size-0", [*tr, "--set", "batch_size=0", "--out", str(d / "t12")],
         d / "t12"),
        ("train-set-replay-huge", [*tr, "--set", "replay_capacity=1000000000000", "--out",
                                   str(d / "t13")], d / "t13"),
        ("train-set-num-envs-huge", [*tr, "--set", "num_envs=100000", "--out",
                                     str(d / "t14")], d / "t14"),
        ("train-out-empty", [*tr, "--out", ""], None),
        ("train-resume-checkpoint-every-0", [*tr, "--resume", "--out",
                                             str(f["bad_config_run"])], None),
        ("train-resume-junk-config", [*tr, "--resume", "--out", str(f["junk_config_run"])],
         None),
        ("select-garbage-checkpoint", ["select", str(f["garbage_run"])], None),
        ("select-last-0", ["select", str(f["garbage_run"]), "--last", "0"], None),
        ("select-json-unwritable", ["select", str(f["garbage_run"]), "--json",
                                    f"{UNWRITABLE}/s.json"], None),
        ("reproduce-jobs-1000", ["reproduce", "--pretrained", "--jobs", "1000", "--out",
                                 str(d / "r2"), "--no-progress"], d / "r2"),
        ("reproduce-out-empty", ["reproduce", "--pretrained", "--out", "", "--no-progress"],
         None),
        ("reproduce-seeds-0", ["reproduce", "--pretrained", "--seeds", "0", "--out",
                               str(d / "r3"), "--no-progress"], d / "r3"),
        ("evaluate-json-is-plot", ["evaluate", "--scenario", "urban-eval", "--json",
                                   str(d / "same.png"), "--plot", str(d / "same.png")],
         d / "same.png"),
        ("select-missing-run", ["select", str(d / "no_such_run")], None),
    ]


IDS = [c[0] for c in cases(collections.defaultdict(lambda: Path("/")))]


@pytest.mark.parametrize("case", IDS)
def test_bad_input_is_one_line_exit_2(case: str, files: dict[str, Path],
                                      capsys: pytest.CaptureFixture) -> None:
    _, argv, must_not_exist = next(c for c in cases(files) if c[0] == case)
    before = {p.name for p in files["dir"].iterdir()}
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out, err = capsys.readouterr()
    lines = [x for x in err.splitlines() if x.strip()]
    assert code == 2, (case, code, err[-500:])
    assert len(lines) == 1 and lines[0].startswith(("safeacc: error:", "usage:")), (case, err)
    assert "Traceback" not in err and "Traceback" not in out
    if must_not_exist is not None:
        assert not must_not_exist.exists(), must_not_exist
    after = {p.name for p in files["dir"].iterdir()}
    assert not [n for n in after - before if ".tmp" in n], (case, after - before)
