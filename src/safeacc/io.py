"""Atomic writes of results, figures and checkpoints: write a temp file beside the target, fsync,
then rename over it, so a kill leaves either the old file or the new one, never half of one.

Every writer of the package goes through `atomic_write`; JSON is strict (NaN and infinities
become null, which every JSON parser reads). `check_output_file` / `check_output_dir` say
before a computation whether its outputs can be written at all (one OutputPathError line).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.errors import OutputPathError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> None:
    """Call `write(tmp)` on a fresh temp path in the target's directory (same suffix, which
    picks the format for matplotlib and numpy), fsync it, then rename it over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.",
                                suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give what open() would
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write `text` to `path` atomically."""
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def jsonable(obj: Any) -> Any:
    """Plain JSON values: numpy scalars and arrays unpacked, paths as strings, non-finite
    floats as None (strict JSON has no NaN or Infinity)."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def to_json(obj: Any, indent: int | None = 1) -> str:
    """Strict JSON text of `obj` (see `jsonable`), newline-terminated."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False) + "\n"


def atomic_write_json(path: str | Path, obj: Any, indent: int | None = 1) -> None:
    """Strict JSON of `obj` to `path`, atomically."""
    atomic_write_text(path, to_json(obj, indent))


def atomic_savefig(fig: Any, path: str | Path, dpi: int = 110) -> None:
    """Save a matplotlib figure atomically (the temp name keeps the suffix: it picks the format,
    so a path without one is refused rather than written as an unknown '.tmp' format)."""
    if not Path(path).suffix:
        raise OutputPathError(f"figure {path}: give a file name with a format suffix (.png, "
                              ".pdf, .svg, ...)")
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi))


def atomic_savez(path: str | Path, arrays: Mapping[str, np.ndarray]) -> None:
    """np.savez_compressed to `path` (which should end in .npz), atomically."""
    # numpy >= 2.1 stubs: a **mapping might bind its allow_pickle flag (numpy 1.x has none)
    atomic_write(path, lambda tmp: np.savez_compressed(tmp, **arrays))  # type: ignore[arg-type]


def _existing_ancestor(path: Path, what: str) -> Path:
    """The nearest ancestor of `path` that exists; it must be a directory."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputPathError(f"{what} {path}: {parent} is a file, not a directory")
            return parent
    return Path(".")  # a relative path with no existing ancestor: the working directory


def _probe(directory: Path, what: str, path: Path) -> None:
    """Create and remove a file in `directory` (an empty directory where it must be made):
    the one reliable test that writing there works (permissions, read-only mounts, /sys)."""
    try:
        if directory.exists():
            fd, name = tempfile.mkstemp(dir=directory, prefix=".safeacc-probe-")
            os.close(fd)
            os.unlink(name)
        else:
            base = _existing_ancestor(directory / "x", what)
            os.rmdir(tempfile.mkdtemp(dir=base, prefix=".safeacc-probe-"))
    except OSError as exc:
        raise OutputPathError(f"{what} {path}: cannot write there "
                              f"({exc.strerror or type(exc).__name__})") from None


def check_output_file(path: str | Path, what: str = "output",
                      suffixes: tuple[str, ...] | None = None) -> Path:
    """`path` as a Path if a file can be written there later (its directory exists or can be
    made, and is writable; the path is not a directory; its suffix is one of `suffixes`),
    else an OutputPathError naming `what` (the option) and the reason."""
    text = str(path)
    if not text.strip():
        raise OutputPathError(f"{what}: empty path")
    p = Path(text)
    if p.is_dir() or text.endswith(("/", os.sep)):
        raise OutputPathError(f"{what} {p}: is a directory, not a file")
    if suffixes is not None and p.suffix.lower().lstrip(".") not in suffixes:
        raise OutputPathError(f"{what} {p}: unsupported file type '{p.suffix or '(none)'}' "
                              f"(use one of {', '.join('.' + s for s in suffixes)})")
    _existing_ancestor(p, what)
    _probe(p.parent, what, p)
    return p


def check_output_dir(path: str | Path, what: str = "--out") -> Path:
    """`path` as a Path if it is or can be made a writable directory, else an
    OutputPathError naming `what` and the reason."""
    text = str(path)
    if not text.strip():
        raise OutputPathError(f"{what}: empty path")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"{what} {p}: exists and is not a directory")
    if p.is_symlink() and not p.exists():
        raise OutputPathError(f"{what} {p}: is a dangling symlink (to {os.readlink(p)})")
    _existing_ancestor(p, what)
    _probe(p, what, p)
    return p
