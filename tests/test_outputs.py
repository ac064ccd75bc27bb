"""Output paths are checked before computing, and a write that fails anyway is one line, exit 2
(issue 15, item 3); JSON outputs are strict."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safeacc.cli import main
from safeacc.errors import OutputPathError
from safeacc.io import atomic_write_json, check_output_dir, check_output_file


def test_check_output_file(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    (tmp_path / "d").mkdir()
    assert check_output_file(tmp_path / "new" / "deeper" / "x.json") == \
        tmp_path / "new" / "deeper" / "x.json"
    assert not (tmp_path / "new").exists()  # checking creates nothing
    for bad, why in ((tmp_path / "f" / "x.json", "is a file"), (tmp_path / "d", "directory"),
                     ("/sys/safeacc_x/y.json", "cannot write"), ("", "empty"),
                     (tmp_path / "x.xyz", "unsupported")):
        with pytest.raises(OutputPathError, match=why):
            check_output_file(bad, "--json", ("json",) if why == "unsupported" else None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "f"]  # no probe left


def test_check_output_dir(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    assert check_output_dir(tmp_path / "run") == tmp_path / "run"
    assert check_output_dir(tmp_path) == tmp_path
    with pytest.raises(OutputPathError, match="not a directory"):
        check_output_dir(tmp_path / "f")
    with pytest.raises(OutputPathError, match="is a file"):
        check_output_dir(tmp_path / "f" / "run")
    with pytest.raises(OutputPathError, match="cannot write"):
        check_output_dir("/sys/safeacc_run")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_plot_formats(tmp_path: Path) -> None:
    from safeacc.plots import check_plot_path

    assert check_plot_path(tmp_path / "a.png") == tmp_path / "a.png"
    assert check_plot_path(tmp_path / "a.SVG") == tmp_path / "a.SVG"
    for bad in ("a.xyz", "a", "a.tmp"):
        with pytest.raises(OutputPathError, match="unsupported"):
            check_plot_path(tmp_path / bad)


def test_write_failure_after_the_run_is_one_line(tmp_path: Path, monkeypatch,
                                                 capsys: pytest.CaptureFixture) -> None:
    """Disk full (or the directory removed) while writing: one line, exit 2, no traceback."""
    import safeacc.cli.certify as cert

    def full(path, *a, **k):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(cert, "atomic_write_json", full)
    out = tmp_path / "c.json"
    code = main(["certify", "--search", "--k1-grid", "0.2", "--k2-grid", "5", "--lead-decel",
                 "1.5", "--grade", "0", "--v-max", "15", "--horizon", "2", "--t-inf", "5",
                 "--json", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == [f"safeacc: error: No space left on device: {out}"]
    assert not out.exists()


def test_multi_line_messages_are_folded(monkeypatch, capsys: pytest.CaptureFixture) -> None:
    import safeacc.cli.certify as cert
    from safeacc.errors import ConfigError

    def boom(args):
        raise ConfigError("first\nsecond")

    monkeypatch.setattr(cert, "_worst_case", boom)
    assert main(["certify"]) == 2
    assert capsys.readouterr().err == "safeacc: error: first second\n"


def test_atomic_json_is_strict(tmp_path: Path) -> None:
    out = tmp_path / "x.json"
    atomic_write_json(out, {"a": float("nan"), "b": [float("inf"), -float("inf"), 1.5]})

    def refuse(token: str) -> None:
        raise ValueError(token)

    assert json.loads(out.read_text(), parse_constant=refuse) == {"a": None,
                                                                  "b": [None, None, 1.5]}
