"""The ``quadsil`` command line.

Each subcommand lives in its own module under ``quadsil/commands/`` and exposes
``add_parser(subparsers)`` (which registers the subcommand and sets ``func``) and the
function it runs; ``quadsil <command>`` imports only that command's module (the whole parser
for ``quadsil --help`` and a misspelt command). A bad value given by the user ends in one
line on stderr and exit code 2, never a traceback; a failing path or resource (OSError) in
one line and exit code 1; anything else in one line naming it a defect (the traceback with
``-v``).
"""

from __future__ import annotations

import argparse
import gc
import logging
import sys

from quadsil.commands import add_parsers
from quadsil.runtime.errors import UsageError
from quadsil.runtime.numba_blas import load_cython_blas
from quadsil.runtime.rundir import quadsil_version

#: What ``quadsil --help`` says first (plain text: help is not reStructuredText).
DESCRIPTION = ("software-in-the-loop quadrotor simulation for robust control research: "
               "the paper's controllers and your own, offline, through real MAVLink and PX4")
#: Subcommands in the order ``quadsil --help`` lists them.
COMMANDS = (
    "sim",
    "controllers",
    "paper",
    "compare",
    "vehicle",
    "autopilot",
    "up",
    "fly",
    "record",
    "router",
    "montecarlo",
    "bench",
)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"quadsil: error: {message}\n")
        raise SystemExit(2)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole command line; given the ``argv`` to parse, only the command it names (its
    module alone is imported: the same parse, help and errors, without every other
    command's imports)."""
    parser = _Parser(prog="quadsil", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"quadsil {quadsil_version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    named = _command_named(argv)
    add_parsers(sub, "quadsil.commands", COMMANDS if named is None else (named,))
    _verbose_everywhere(parser)
    return parser


def _command_named(argv: list[str] | None) -> str | None:
    """The command ``argv`` runs when only ``-v``/``--verbose`` come before it, else None
    (no command, ``--help``, ``--version``, a misspelt one: the whole parser answers)."""
    for arg in argv or ():
        if arg == "--verbose" or (len(arg) > 1 and arg.strip("v") == "-"):
            continue
        return arg if arg in COMMANDS else None
    return None


def _verbose_everywhere(parser: argparse.ArgumentParser) -> None:
    """``-v`` after the subcommand too (``quadsil fly circle -v``), at every level."""
    for action in parser._actions:
        if not isinstance(action, argparse._SubParsersAction):
            continue
        for child in action.choices.values():
            if not any("-v" in a.option_strings for a in child._actions):
                child.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                                   help="more log output (also before the command)")
            _verbose_everywhere(child)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    load_cython_blas()  # before the command's first compiled kernel (numba_blas.py)
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        sys.stderr.write(f"quadsil: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("quadsil: interrupted\n")
        return 130
    except OSError as exc:  # a path or a resource the user named (the line names it)
        if args.verbose:
            raise
        sys.stderr.write(f"quadsil: error: {os_error_text(exc)}\n")
        return 1
    except Exception as exc:  # a defect: one line, the traceback with -v
        if args.verbose:
            raise
        sys.stderr.write(f"quadsil: error: {type(exc).__name__}: {exc} (a quadsil defect; "
                         f"rerun with -v for the traceback and report it)\n")
        return 1


def entry() -> int:
    """The ``quadsil`` program: :func:`main`, then every object frozen out of the
    interpreter's final garbage collections (nothing is left to collect: files are closed,
    logs flushed), so that the process exits at once (docs/architecture.md)."""
    code = main()
    gc.freeze()
    return code


def os_error_text(exc: OSError) -> str:
    """An OSError in one line: what failed, on which path, and the system's reason."""
    reason = exc.strerror or str(exc)
    names = [str(n) for n in (exc.filename, exc.filename2) if n is not None]
    return f"{reason}: {' -> '.join(names)}" if names else reason


if __name__ == "__main__":
    raise SystemExit(main())
