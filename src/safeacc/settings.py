"""Dataclass settings with plain-value round trips and `key=value` overrides from the CLI.

`HMPOConfig` (the agent), `LoopConfig` (the training loop) and `RunSettings` are such classes:
`to_dict` gives what a run records, `from_dict` rebuilds it (unknown keys are an error),
`parse_override("key=value", classes)` types a CLI override like the field it sets.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

from safeacc.errors import ConfigError

T = TypeVar("T", bound="Settings")


class Settings:
    """Mixin for dataclasses: plain-value dicts, strict reconstruction, typed replace."""

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        """Field values with tuples as lists (JSON-able)."""
        d = dataclasses.asdict(self)  # type: ignore[call-overload]
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls: type[T], d: Mapping[str, Any], strict: bool = True) -> T:
        """Build from a (possibly partial) dict; unknown keys are an error when `strict`, else
        ignored (reading a record written by an older layout)."""
        names = set(cls.field_names())
        unknown = sorted(set(d) - names)
        if unknown and strict:
            raise ConfigError(f"unknown {cls.__name__} key(s): {', '.join(unknown)}")
        return cls(**{k: v for k, v in d.items() if k in names})

    def replace(self: T, **changes: Any) -> T:
        return type(self).from_dict({**self.to_dict(), **changes})


def _typed(key: str, raw: str, default: Any) -> Any:
    try:
        if isinstance(default, tuple):
            return tuple(int(x) for x in raw.split(",") if x.strip())
        if isinstance(default, bool):
            low = raw.strip().lower()
            if low not in ("1", "true", "yes", "0", "false", "no"):
                raise ValueError(raw)
            return low in ("1", "true", "yes")
        if isinstance(default, int):
            return int(raw)
        if isinstance(default, float):
            return float(raw)
    except ValueError:
        raise ConfigError(f"--set {key}: cannot read '{raw}' as {type(default).__name__}"
                          ) from None
    return raw.strip()


def parse_override(text: str, classes: Iterable[type[Settings]]) -> tuple[type[Settings], str, Any]:
    """'key=value' -> (the class that has the field, key, value typed like its default)."""
    key, sep, raw = text.partition("=")
    key = key.strip().replace("-", "_")
    classes = list(classes)
    for cls in classes:
        if sep and key in cls.field_names():
            return cls, key, _typed(key, raw, getattr(cls(), key))
    known = ", ".join(f"{c.__name__} fields" for c in classes)
    names = sorted({n for c in classes for n in c.field_names()})
    close = difflib.get_close_matches(key, names, n=3)
    hint = f" (did you mean {' or '.join(close)}?)" if sep and close else ""
    raise ConfigError(f"--set expects key=value with key one of the {known}, got '{text}'"
                      f"{hint}")


def parse_float_overrides(texts: Iterable[str], what: str) -> dict[str, float]:
    """['w_f=0.3', ...] -> {'w_f': 0.3} (weights and filter gains)."""
    out: dict[str, float] = {}
    for text in texts:
        key, sep, raw = text.partition("=")
        try:
            if not sep or not key.strip():
                raise ValueError(text)
            out[key.strip()] = float(raw)
        except ValueError:
            raise ConfigError(f"{what} expects key=number, got '{text}'") from None
    return out
