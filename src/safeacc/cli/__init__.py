"""`safeacc` command line: one module per sub-command, each with `register(subparsers)` setting
`func(args) -> int`.

Bad input raises a `SafeACCError`; `main` prints its one-line message and exits 2, and does
the same for an OSError (an output that could not be written after all) or a MemoryError.
Output paths are checked before any computation (`safeacc.io.check_output_file`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from safeacc.errors import SafeACCError

COMMANDS = ("evaluate", "certify", "stress", "bound", "train", "select", "reproduce",
            "sweep")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]  # one line, exit 2
        self.exit(2, f"safeacc: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="safeacc", description="Safe reinforcement learning for truck "
                     "adaptive cruise control: evaluate controllers, certify and stress the "
                     "safety filter, train and select agents, the fuel-optimal bound, the "
                     "paper's tables, sweeps. `safeacc COMMAND --help` for each.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(f"safeacc.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, one line already printed)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return int(args.func(args) or 0)
    except SafeACCError as exc:
        return _fail(str(exc))
    except OSError as exc:  # writing an output failed after all (disk full, removed dir, ...)
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        return _fail(f"{exc.strerror or type(exc).__name__}{where}")
    except MemoryError:
        return _fail("out of memory (a grid, a horizon or a cycle too large for this machine)")
    except KeyboardInterrupt:
        print("safeacc: interrupted", file=sys.stderr)
        return 130


def _fail(message: str) -> int:
    """Print one error line (a multi-line message folded) and return exit code 2."""
    print(f"safeacc: error: {' '.join(message.split())}", file=sys.stderr)
    return 2


