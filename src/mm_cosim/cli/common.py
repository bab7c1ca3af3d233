"""The one CLI convention shared by every subcommand.

* ``-q/--quiet`` and ``--debug`` on every subcommand (:func:`add_common`);
* ``-o/--out`` for what a subcommand writes (:func:`add_out`), ``-j/--jobs`` for worker
  processes (:func:`add_jobs`); older spellings (``--output``, ``--workers``,
  ``--no-progress``) stay accepted as hidden aliases;
* ``--format text|json`` where a report can be read by a program (:func:`add_format`,
  :func:`out_format`, :func:`write_out`), ``--metrics brief|full|none`` where a run's
  metrics are summed up at the end (:func:`add_metrics`);
* an error names the subcommand's usage, and an unknown option or name gets a
  "did you mean" (:func:`suggest`).
"""
from __future__ import annotations

import argparse
import difflib
import sys
from typing import Iterable


def suggest(word: str, candidates: Iterable[str], n: int = 3) -> list[str]:
    """Close matches of ``word`` (case-insensitive first, then difflib)."""
    cands = list(dict.fromkeys(candidates))
    exact = [c for c in cands if c.lower() == word.lower() and c != word]
    if exact:
        return exact[:n]
    lower = {c.lower(): c for c in cands}
    close = difflib.get_close_matches(word.lower(), list(lower), n=n, cutoff=0.6)
    return [lower[c] for c in close]


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors show this (sub)command's usage and a close match."""

    def error(self, message: str):  # noqa: D401 - argparse API
        if "unrecognized arguments:" in message or "ambiguous option" in message:
            words = message.split(":", 1)[1].split()
            opts = [s for a in self._actions for s in a.option_strings
                    if a.help is not argparse.SUPPRESS]
            hints = []
            for w in words:
                if w.startswith("-"):
                    m = suggest(w.split("=", 1)[0], opts, n=1)
                    if m:
                        hints.append(f"{w} -> did you mean {m[0]}?")
            if hints:
                message += "; " + "; ".join(hints)
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def add_common(p: argparse.ArgumentParser) -> None:
    """``-q/--quiet`` and ``--debug`` (fresh actions per parser: a subcommand that defines
    one of them itself replaces it only in its own parser)."""
    g = p.add_argument_group("common options")
    g.add_argument("-q", "--quiet", action="store_true", default=False,
                   help="no progress and no summary; errors only")
    g.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show tracebacks on errors")


def add_out(p: argparse.ArgumentParser, *, default=None, metavar: str = "DIR", help: str = "",
            required: bool = False, aliases: tuple[str, ...] = ("--output",)) -> None:
    """``-o/--out`` (dest ``out``), plus hidden older spellings."""
    p.add_argument("-o", "--out", dest="out", default=default, metavar=metavar, help=help,
                   required=required)
    for a in aliases:
        p.add_argument(a, dest="out", default=argparse.SUPPRESS, help=argparse.SUPPRESS)


def add_jobs(p: argparse.ArgumentParser, *, default=None, help: str = "worker processes",
             aliases: tuple[str, ...] = ("--workers",)) -> None:
    """``-j/--jobs N`` (dest ``jobs``), plus hidden older spellings."""
    p.add_argument("-j", "--jobs", dest="jobs", type=int, default=default, metavar="N", help=help)
    for a in aliases:
        p.add_argument(a, dest="jobs", type=int, default=argparse.SUPPRESS, help=argparse.SUPPRESS)


def add_format(p: argparse.ArgumentParser, *, what: str = "the report") -> None:
    """``--format text|json``; default: JSON when ``-o`` names a ``.json`` file, else text."""
    p.add_argument("--format", choices=("text", "json"), default=None,
                   help=f"{what} as plain text or JSON (default: json when -o ends in .json, else text)")


def out_format(args: argparse.Namespace) -> str:
    """The format :func:`add_format` chose (``--format``, else the ``-o`` suffix)."""
    if getattr(args, "format", None):
        return args.format
    out = getattr(args, "out", None)
    return "json" if out and str(out).lower().endswith(".json") else "text"


def write_out(text: str, out: str | None) -> None:
    """``text`` to the file ``out`` (parent folders made), or to stdout without ``-o``."""
    if not out:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
        return
    from pathlib import Path

    p = Path(out)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text if text.endswith("\n") else text + "\n", encoding="utf-8")


def say(args: argparse.Namespace, text: str) -> None:
    """Print ``text`` unless ``-q`` (errors only)."""
    if not getattr(args, "quiet", False):
        print(text)


def render_text(d, printer, *, to_file: bool = False, width: int = 160) -> str:
    """``printer(d, console)`` (rich tables) as text: the terminal's width on a terminal,
    ``width`` columns and no colour in a file or a pipe (names are not cut at 80)."""
    import io

    from rich.console import Console

    buf = io.StringIO()
    term = not to_file and sys.stdout.isatty()
    con = Console(file=buf, force_terminal=term, width=None if term else width, no_color=not term)
    if term:
        con.size = Console().size
    printer(d, con)
    return buf.getvalue()


METRICS_MODES = ("brief", "full", "none")


def add_metrics(p: argparse.ArgumentParser, *, help: str = "") -> None:
    """``--metrics brief|full|none``: how much of the metrics the end-of-run summary shows."""
    p.add_argument("--metrics", choices=METRICS_MODES, default="brief",
                   help=help or "end-of-run summary: brief (default), full, or none (status line only)")


def add_scheduler(p: argparse.ArgumentParser) -> None:
    """``--scheduler ADDRESS|local``: run on a Dask cluster instead of the process pool."""
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler address (tcp://host:8786), or 'local' for a LocalCluster on 127.0.0.1")


def add_stop_time_override(p: argparse.ArgumentParser, what: str = "the spec's") -> None:
    """``--stop-time S`` overriding a spec's stop time (see :func:`apply_stop_time`)."""
    p.add_argument("--stop-time", type=float, metavar="S", help=f"override {what} stop time (s)")


def apply_stop_time(spec, args: argparse.Namespace):
    """``spec`` with ``--stop-time`` applied (must be > 0); returns ``spec``."""
    if args.stop_time is not None:
        if not args.stop_time > 0:
            from ..errors import ConfigError

            raise ConfigError(f"--stop-time must be > 0, got {args.stop_time}", element="--stop-time")
        spec.stop_time = args.stop_time
    return spec


def jobs_or_cpus(args: argparse.Namespace) -> int:
    """``-j N``, else the number of CPUs."""
    import os

    return args.jobs if args.jobs is not None else (os.cpu_count() or 1)


def add_subcommands(parser: argparse.ArgumentParser, **kw):
    """``parser.add_subparsers`` whose ``add_parser`` adds :func:`add_common` to every
    subcommand and uses :class:`Parser` (so each module's ``register`` stays unchanged)."""
    sub = parser.add_subparsers(parser_class=Parser, **kw)
    orig = sub.add_parser

    def add_parser(name, **kwargs):
        kwargs.setdefault("conflict_handler", "resolve")  # a module's own --debug/--quiet wins
        p = orig(name, **kwargs)
        add_common(p)
        if isinstance(p, Parser):
            _nest(p)
        return p

    sub.add_parser = add_parser
    return sub


def _nest(p: argparse.ArgumentParser) -> None:
    """Nested subcommands (``faults summary``) get the same treatment."""
    orig = p.add_subparsers

    def add_subparsers(**kw):
        kw.setdefault("parser_class", Parser)
        s = orig(**kw)
        o = s.add_parser

        def add_parser(name, **kwargs):
            kwargs.setdefault("conflict_handler", "resolve")
            sp = o(name, **kwargs)
            add_common(sp)
            return sp

        s.add_parser = add_parser
        return s

    p.add_subparsers = add_subparsers


def add_bus(p: argparse.ArgumentParser) -> None:
    """``--bus-interface/--bus-channel/--bus-bitrate``: override a HIL config's ``[bus]``
    (and python-can's own configuration, which fills what ``[bus]`` leaves out)."""
    g = p.add_argument_group("CAN bus (HIL)")
    g.add_argument("--bus-interface", metavar="NAME", help="python-can interface (socketcan, pcan, virtual, ...)")
    g.add_argument("--bus-channel", metavar="CHANNEL", help="python-can channel (can0, PCAN_USBBUS1, ...)")
    g.add_argument("--bus-bitrate", type=int, metavar="BIT/S", help="bit rate, e.g. 1000000")


def bus_override(args: argparse.Namespace) -> dict:
    """The ``[bus]`` keys given by :func:`add_bus` options."""
    return {k: v for k, v in (("interface", getattr(args, "bus_interface", None)),
                              ("channel", getattr(args, "bus_channel", None)),
                              ("bitrate", getattr(args, "bus_bitrate", None))) if v is not None}
