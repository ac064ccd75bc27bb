"""Atomic writes of results, figures and checkpoints: write a temp file beside the target, fsync,
then rename over it, so a kill leaves either the old file or the new one, never half of one.

Every writer of the package goes through `atomic_write`; JSON is strict (NaN and infinities
become null, which every JSON parser reads).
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
    """Save a matplotlib figure atomically (the temp name keeps the suffix: it picks the format)."""
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi))


def atomic_savez(path: str | Path, arrays: Mapping[str, np.ndarray]) -> None:
    """np.savez_compressed to `path` (which should end in .npz), atomically."""
    # numpy >= 2.1 stubs: a **mapping might bind its allow_pickle flag (numpy 1.x has none)
    atomic_write(path, lambda tmp: np.savez_compressed(tmp, **arrays))  # type: ignore[arg-type]
