"""The ``hdhair`` command line.

Subcommands are registered by the ``register(subparsers)`` function of one module per
command group (:data:`REGISTRARS`); each adds its parser(s) and sets
``func=callable(args) -> int``. :func:`main` imports only the module of the command it
runs (the others are listed from :data:`REGISTRARS`' command table), so ``hdhair --help``
and the start of every command do not pay for the rest (torch, Warp).
Errors (StrandFileError, missing extras, bad values, OS errors) print
``hdhair: error: <message>`` to stderr and exit with status 2, without a traceback.
"""
from __future__ import annotations

import argparse
import sys
from typing import Callable, Dict, List, Optional

from pipeline.io.errors import MissingExtraError, StrandFileError


def _lazy(module: str, commands: Dict[str, str]) -> Callable:
    """``register`` of ``pipeline.cli.<module>``, imported when the parser is built;
    ``commands`` (name -> one-line help, as the module registers them) lists the module's
    commands without importing it."""
    def register(subparsers) -> None:
        import importlib

        importlib.import_module(f"pipeline.cli.{module}").register(subparsers)

    register.__name__ = f"register_{module}"
    register.commands = dict(commands)
    return register


#: Functions that register subcommands, in help order.
REGISTRARS: List[Callable] = [
    _lazy("run", {"run": "portrait photo(s) -> 3-D hair strands, report and previews"}),
    _lazy("files", {"info": "summarise a strand file", "convert": "convert between strand file formats"}),
    _lazy("view", {"view": "write a self-contained 3-D viewer page for a strand file"}),
    _lazy("synth", {"synth": "build synthetic training samples"}),
    _lazy("train", {"train": "train a network", "eval": "evaluate a network"}),
    _lazy("serve", {"serve": "the local web app: drop a photo in the browser, get 3-D hair"}),
]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # same "hdhair: error:" form, exit 2
        self.print_usage(sys.stderr)
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def build_parser(registrars: Optional[List[Callable]] = None,
                 argv: Optional[List[str]] = None) -> argparse.ArgumentParser:
    """The ``hdhair`` parser with every command of ``registrars`` (default
    :data:`REGISTRARS`). With ``argv`` (and the default registrars) only the module of the
    command named in ``argv`` is imported; the other commands get a parser with their
    one-line help only (enough for ``hdhair --help``)."""
    parser = _Parser(prog="hdhair", description="NeuralHDHair: single-image 3D hair strands.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    regs = REGISTRARS if registrars is None else registrars
    lazy = registrars is None and argv is not None
    first = next((a for a in argv if not a.startswith("-")), None) if lazy else None
    known = {c for r in regs for c in getattr(r, "commands", {})}
    for reg in regs:
        cmds = getattr(reg, "commands", None)
        if not lazy or cmds is None or first in cmds or (first is not None and first not in known):
            reg(sub)  # the whole command group (an unknown command: all, for argparse's own error)
        else:
            for name, text in cmds.items():
                sub.add_parser(name, help=text, description=text)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 1 some photos of a batch failed, 2 error)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv=argv)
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
