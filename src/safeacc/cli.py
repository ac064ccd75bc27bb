"""`safeacc` command line: each experiment module registers one sub-command.

Bad input raises a `SafeACCError`; `main` prints its one-line message and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from safeacc.errors import SafeACCError

# module providing `register(subparsers)`; each sub-command sets `func(args) -> int`.
COMMAND_MODULES = (
    "safeacc.evaluate",
    "safeacc.safety.cli",
    "safeacc.train",
    "safeacc.reproduce",
    "safeacc.bound.cli",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse exits 2 already; keep it to one line
        self.exit(2, f"safeacc: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="safeacc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a command not built yet
            if exc.name and name.startswith(exc.name):
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SafeACCError as exc:
        print(f"safeacc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("safeacc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
