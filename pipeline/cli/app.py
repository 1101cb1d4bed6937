"""The ``hdhair`` command line.

Subcommands are registered by the ``register(subparsers)`` function of one module per
command group (:data:`REGISTRARS`); each adds its parser(s) and sets
``func=callable(args) -> int``.
Errors (StrandFileError, missing extras, bad values, OS errors) print
``hdhair: error: <message>`` to stderr and exit with status 2, without a traceback.
"""
from __future__ import annotations

import argparse
import sys
from typing import Callable, List, Optional

from pipeline.io.errors import MissingExtraError, StrandFileError


def _lazy(module: str) -> Callable:
    """``register`` of ``pipeline.cli.<module>``, imported when the parser is built."""
    def register(subparsers) -> None:
        import importlib

        importlib.import_module(f"pipeline.cli.{module}").register(subparsers)

    register.__name__ = f"register_{module}"
    return register


#: Functions that register subcommands, in help order.
REGISTRARS: List[Callable] = [_lazy("run"), _lazy("files"), _lazy("view"), _lazy("synth"), _lazy("train"),
                            _lazy("serve")]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # same "hdhair: error:" form, exit 2
        self.print_usage(sys.stderr)
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def build_parser(registrars: Optional[List[Callable]] = None) -> argparse.ArgumentParser:
    parser = _Parser(prog="hdhair", description="NeuralHDHair: single-image 3D hair strands.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for reg in (REGISTRARS if registrars is None else registrars):
        reg(sub)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 2 error)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            parser.print_help(sys.stderr)
            return 2
        return int(args.func(args) or 0)
    except SystemExit as exc:  # --help
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    except (_UsageError, StrandFileError, MissingExtraError, ValueError, OSError) as exc:
        print(f"hdhair: error: {exc}", file=sys.stderr)
        return 2


def package_version() -> str:
    """The installed ``hdhair`` distribution's version (package metadata)."""
    import importlib.metadata

    try:
        return importlib.metadata.version("hdhair")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
