"""``mm-cosim`` entry point: discovers ``cmd_*`` modules, maps errors to exit codes.

Exit codes: 0 success, 2 bad input (:class:`ConfigError`), 1 run failure (any other
:class:`MMCosimError` or unexpected error). Messages go to stderr without a traceback
unless ``--debug`` is given.
"""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from .. import __version__
from ..errors import ConfigError, MMCosimError
from .common import add_subcommands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mm-cosim", description=(
        "Co-simulation of mobile-manipulator controllers from FMUs wired by SSP files."))
    parser.add_argument("--version", action="version", version=f"mm-cosim {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = add_subcommands(parser, dest="command", metavar="COMMAND")
    from . import __path__ as cli_path

    for mod in sorted(m.name for m in pkgutil.iter_modules(cli_path) if m.name.startswith("cmd_")):
        importlib.import_module(f"{__package__}.{mod}").register(sub)
    parser._mm_sub = sub
    return parser


def _subparser(parser, args, argv):
    """The deepest (sub)subcommand parser named in ``argv`` (for its usage on errors)."""
    p = parser
    for w in argv:
        sp = next((a for a in p._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sp is None:
            break
        if w in sp.choices:
            p = sp.choices[w]
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # report them with the subcommand's usage, not the top-level one
        _subparser(parser, args, argv).error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    import warnings

    with warnings.catch_warnings():  # the filters and the display are this command's only
        if getattr(args, "quiet", False):  # -q: errors only
            warnings.simplefilter("ignore", UserWarning)
        if not args.debug:
            # our own warnings (a capped plot, an optimum on a bound) as one line each, not
            # Python's "file:line: UserWarning" with the source line under it
            def _show(message, category, filename, lineno, file=None, line=None):
                print(f"mm-cosim: warning: {message}", file=file or sys.stderr)

            warnings.showwarning = _show
        return _call(args)


def _call(args) -> int:
    """``args.func(args)`` with errors mapped to exit codes (see the module docstring)."""
    try:
        rc = args.func(args)
        return int(rc or 0)
    except ConfigError as e:
        if args.debug:
            raise
        print(f"mm-cosim: error: {e}", file=sys.stderr)
        return 2
    except MMCosimError as e:
        if args.debug:
            raise
        print(f"mm-cosim: run failed: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("mm-cosim: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `mm-cosim ... | head`: the reader left; end quietly as SIGPIPE would
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141
    except Exception as e:  # unexpected: still no traceback by default
        if args.debug:
            raise
        print(f"mm-cosim: internal error: {type(e).__name__}: {e} (use --debug for the traceback)",
              file=sys.stderr)
        return 1


def console_main() -> None:
    """The ``mm-cosim`` console script: :func:`main`, then a normal interpreter exit."""
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    console_main()
