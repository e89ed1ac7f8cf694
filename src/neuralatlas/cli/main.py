"""Entry point of the ``neuralatlas`` command: the parser of every sub-command, and :func:`main`.

Every sub-command parses its options (numbers checked by argparse ``type=``),
validates every input, option and output path (:mod:`neuralatlas.cli.checks`)
before any work, calls the Python API, writes its files in one
:class:`~neuralatlas.cli.transaction.OutputTransaction` and prints a summary
(or JSON with ``--json``). Errors caused by the input are one line on stderr
with exit code 2; bugs exit 1 (``--debug`` shows tracebacks); Ctrl-C exits 130
with the previous outputs intact.
"""
from __future__ import annotations

import argparse
import logging
import os
import shlex
import sys
from typing import Sequence

from .checks import Parser, validate
from .common import EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_USER_ERROR, WarnOnce, add_common_options

__all__ = ["main", "build_parser", "parse"]

#: the modules that add sub-commands, in the order of ``neuralatlas --help``
COMMAND_MODULES = ("surface", "info", "maps", "demo", "atlas", "implicit", "report", "collection", "batch")


def build_parser() -> argparse.ArgumentParser:
    """The ``neuralatlas`` parser with every sub-command (each module's ``register(sub, common)``)."""
    import importlib

    from .. import __version__

    p = Parser(prog="neuralatlas", description="Neural networks as maps of surfaces.")
    p.add_argument("--version", action="version", version=f"neuralatlas {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    add_common_options(common)
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(f"{__package__}.{name}")
        except ModuleNotFoundError as exc:  # an optional command module (batch) not in this build
            if exc.name != f"{__package__}.{name}":
                raise
            continue
        if hasattr(mod, "register"):
            mod.register(sub, common)
    return p


def parse(argv: Sequence[str]) -> argparse.Namespace:
    """Parse and validate a command line without running it (raises SystemExit(2) or CheckError)."""
    args = build_parser().parse_args(list(argv))
    args.command_line = "neuralatlas " + shlex.join(list(argv))
    validate(args)
    return args


EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for a program killed by a closed pipe


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def _one_line(exc: BaseException) -> str:
    s = str(exc)
    return s.splitlines()[0] if s.strip() else exc.__class__.__name__


def main(argv: Sequence[str] | None = None, *, dry_run: bool = False) -> int:
    """Run the command line; returns the exit code.

    ``dry_run=True`` parses and validates only (what the fuzz tests call): 0 when the
    command would start its work, 2 for a bad input, option or output.
    """
    from ..errors import NeuralAtlasError

    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help, --version (0) or a usage error (2, one line printed)
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("neuralatlas: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    args.command_line = "neuralatlas " + shlex.join(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    for h in logging.getLogger().handlers:
        if not any(isinstance(f, WarnOnce) for f in h.filters):
            h.addFilter(WarnOnce())
    try:
        validate(args)
        if dry_run:
            return 0
        return int(args.func(args) or 0)
    except NeuralAtlasError as exc:
        if args.debug:
            raise
        print(f"neuralatlas: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("neuralatlas: interrupted (previous outputs kept)", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `neuralatlas info F --json | head`: the reader left; not a bug, nothing to say
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except Exception as exc:  # a bug: still one line unless --debug
        if args.debug:
            raise
        print(f"neuralatlas: internal error: {exc.__class__.__name__}: {_one_line(exc)}"
              " (rerun with --debug for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
