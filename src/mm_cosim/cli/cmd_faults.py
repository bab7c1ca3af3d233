"""``mm-cosim faults``: the S5 fault study table and fault-scenario checks.

* ``mm-cosim faults summary`` runs every S5 case (or ``--cases GLOB``) in-process, exactly as
  ``ssp/s5_ftc`` under the Jacobi master, and prints a rich table with the thesis' numbers
  beside ours (Tables 5.5-5.7); ``-o FILE`` also writes it (``.json`` the rows, ``.md`` a
  Markdown table, else plain text; ``--markdown``/``--json FILE`` as before).
* ``mm-cosim faults check FILE`` validates a scenario file (TOML/YAML/JSON) and lists its
  faults (``--format json`` / ``-o FILE``).
* ``mm-cosim faults cases`` lists the case names (= the parameter sets of ``ssp/s5_ftc``).
"""
from __future__ import annotations

import argparse
import fnmatch
import json
from pathlib import Path

from ..errors import ConfigError
from .common import add_format, add_jobs, add_out, out_format, render_text, say, write_out


PLANT_CHOICES = ("kinematic", "dynamic", "hifi")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("faults", help="S5 fault study summary; fault scenario checks",
                       description="Fault-tolerant control study (thesis 5.5) and fault scenario files.")
    fs = p.add_subparsers(dest="faults_cmd", metavar="ACTION")
    s = fs.add_parser("summary", help="run the S5 cases and print RMS errors beside Tables 5.5-5.7")
    s.add_argument("--cases", default="*", metavar="GLOB", help="case names to run (default: all)")
    # the names of mm_cosim.faults.study.PLANTS, spelt out so that `--help` does not import the
    # study (0.3 s); tests/test_faults.py checks they agree
    s.add_argument("--plant", choices=PLANT_CHOICES, default="kinematic",
                   help="kinematic (as the thesis), the Exudyn dynamic plant (viscous roller slip) or "
                        "hifi (rolling-disc wheel contacts)")
    s.add_argument("--step", type=float, default=0.01, metavar="H", help="communication step (s)")
    add_jobs(s, default=1, help="worker processes (default 1)")
    add_out(s, metavar="FILE", aliases=(),
            help="also write the table: FILE.json (the rows), FILE.md (Markdown), else plain text")
    s.add_argument("--markdown", metavar="FILE", help="also write the table as Markdown")
    s.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    s.add_argument("--report", metavar="FILE",
                   help="also write a Markdown report laid out like Tables 5.5-5.7 (needs all cases)")
    s.set_defaults(func=run_summary)
    c = fs.add_parser("check", help="validate a fault scenario file and list its faults")
    c.add_argument("file", metavar="FILE")
    add_format(c, what="the fault list")
    add_out(c, metavar="OUT", aliases=(), help="write the fault list to OUT instead of the terminal")
    c.set_defaults(func=run_check)
    ls = fs.add_parser("cases", help="list the S5 case names")
    ls.set_defaults(func=run_cases)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def _one(args):
    name, plant, h = args
    from ..faults.study import run_case

    res = run_case(name, plant=plant, h=h)
    c = res["case"]
    return {"case": name, "task": c.task, "config": c.config, "failed": list(c.failed),
            "allocation": c.allocation, **res["metrics"]}


def summary_rows(names, plant: str = "kinematic", h: float = 0.01, jobs: int = 1, progress=None) -> list[dict]:
    from ..faults.study import thesis_value

    work = [(n, plant, h) for n in names]
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs) as ex:
            rows = []
            for r in ex.map(_one, work):
                rows.append(r)
                if progress:
                    progress(r)
    else:
        rows = []
        for w in work:
            rows.append(_one(w))
            if progress:
                progress(rows[-1])
    for r in rows:
        tv = thesis_value(r["case"])
        r["thesis_rms_x"], r["thesis_rms_y"] = tv if tv else (None, None)
    return rows


def _fmt(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


WHEEL = {1: "FL", 2: "FR", 3: "RL", 4: "RR"}


def _cells(r: dict) -> list[str]:
    failed = "+".join(WHEEL[i] for i in r["failed"]) or "-"
    extra = (f"{r['goal_tolerance_pct']:.2f} %" if "goal_tolerance_pct" in r
             else f"{r['final_error']:.3f} m")
    return [r["case"], str(r["config"]), failed, r["allocation"], _fmt(r["rms_x"], 4), _fmt(r["rms_y"], 4),
            _fmt(r["thesis_rms_x"]), _fmt(r["thesis_rms_y"]), extra, f"{r['peak_wheel_speed']:.1f}"]


HEADERS = ["case", "cfg", "failed", "alloc", "RMS x m", "RMS y m", "thesis x", "thesis y",
           "goal tol / final err", "max|w| rad/s"]


def _md(cell: str) -> str:
    return str(cell).replace("|", "\\|")  # a literal | would split the Markdown cell


def markdown(rows: list[dict]) -> str:
    """The summary as a GitHub Markdown table (one row per case)."""
    lines = ["| " + " | ".join(_md(h) for h in HEADERS) + " |",
             "|" + "|".join("---" if h in ("case", "failed", "alloc") else "---:" for h in HEADERS) + "|"]
    lines += ["| " + " | ".join(_md(c) for c in _cells(r)) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def run_summary(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from ..faults.study import case_names

    if args.step <= 0:
        raise ConfigError(f"--step must be > 0, got {args.step}", element="--step")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}", element="--jobs")
    names = [n for n in case_names() if fnmatch.fnmatchcase(n, args.cases)]
    if not names:
        raise ConfigError(f"no S5 case matches {args.cases!r}; see 'mm-cosim faults cases'", element="--cases")
    con = Console(stderr=True, quiet=args.quiet)
    with con.status(f"running {len(names)} case(s) on the {args.plant} plant") as st:
        done = [0]

        def prog(r):
            done[0] += 1
            st.update(f"{done[0]}/{len(names)}: {r['case']}")

        rows = summary_rows(names, args.plant, args.step, args.jobs, prog)
    title = f"S5 fault study, {args.plant} plant, h = {args.step:g} s (thesis: Tables 5.5-5.7)"

    def table(rows, con):
        t = Table(title=title)
        for hname in HEADERS:
            t.add_column(hname, justify="left" if hname in ("case", "failed", "alloc") else "right",
                         no_wrap=hname == "case")
        for r in rows:
            t.add_row(*_cells(r))
        con.print(t)

    if not args.quiet:
        write_out(render_text(rows, table, width=140), None)  # piped: not squeezed into 80 columns
    files = [(args.markdown, markdown(rows)), (args.json, json.dumps(rows, indent=1)),
             (args.report, report(rows, args.plant, args.step) if args.report else "")]
    if args.out:
        suffix = Path(args.out).suffix.lower()
        if suffix == ".json":
            text = json.dumps(rows, indent=1)
        elif suffix in (".md", ".markdown"):
            text = markdown(rows)
        else:
            text = render_text(rows, table, to_file=True, width=140)
        files.append((args.out, text))
    for f, text in files:
        if f:
            write_out(text, f)
            say(args, f"wrote {f}")
    return 0


def report(rows: list[dict], plant: str, h: float) -> str:
    """Tables 5.5-5.7 with our numbers beside the thesis' (our value / thesis value)."""
    from ..control.ftc import PAIR_NAMES
    from ..faults.study import LIVE_ORDER

    by = {r["case"]: r for r in rows}
    need = [n for n in by]
    out = [f"Plant: {plant}, communication step {h:g} s, Jacobi; RMS over the whole run (m), "
           "ours / thesis.", ""]
    if all(f"onefault_{a}_a{i}" in by for a in ("pi", "wpi") for i in range(1, 5)):
        out += ["### One fault (Table 5.5), configuration 3, actuator i dead from t = 20 s", "",
                "| allocation | " + " | ".join(f"a{i} x | a{i} y" for i in range(1, 5)) + " |",
                "|---|" + "---|---|" * 4]
        for a, label in (("pi", "reduced-B inverse (PI)"), ("wpi", "weighted pseudo-inverse (WPI)")):
            cells = []
            for i in range(1, 5):
                r = by[f"onefault_{a}_a{i}"]
                cells += [f"{r['rms_x']:.4f} / {r['thesis_rms_x']:.3f}", f"{r['rms_y']:.4f} / {r['thesis_rms_y']:.3f}"]
            out.append(f"| {label} | " + " | ".join(cells) + " |")
        rate = " / ".join(f"{by[f'onefault_{a}_a{i}']['peak_rate_at_fault']:.1f}" for a in ("pi", "wpi")
                          for i in range(1, 5))
        out += ["", f"Peak live-wheel rate within -1..+3 s of the fault (rad/s², PI a1..a4 / WPI a1..a4): {rate}.", ""]
    for task, tab in (("setpoint", "5.6"), ("circle", "5.7")):
        names = [f"twofault_{task}_c{k}_a{i}{j}" for k in range(1, 5) for (i, j) in
                 [tuple(sorted({1, 2, 3, 4} - set(p))) for p in LIVE_ORDER]]
        if not all(n in by for n in names):
            continue
        what = "set-point (0,0) -> (10,10) m" if task == "setpoint" else "circle"
        extra = "goal tol. %" if task == "setpoint" else "final err. m"
        out += [f"### Two faults, {what} (Table {tab})", "",
                "| active wheels | " + " | ".join(f"c{k} x | c{k} y | c{k} {extra}" for k in range(1, 5)) + " |",
                "|---|" + "---|---|---|" * 4]
        for live in LIVE_ORDER:
            failed = tuple(sorted({1, 2, 3, 4} - set(live)))
            cells = []
            for k in range(1, 5):
                r = by[f"twofault_{task}_c{k}_a{failed[0]}{failed[1]}"]
                e = r["goal_tolerance_pct"] if task == "setpoint" else r["final_error"]
                cells += [f"{r['rms_x']:.3f} / {r['thesis_rms_x']:.3f}", f"{r['rms_y']:.3f} / {r['thesis_rms_y']:.3f}",
                          f"{e:.2f}" if task == "setpoint" else f"{e:.3f}"]
            out.append(f"| {PAIR_NAMES[live]} (a{failed[0]}{failed[1]} failed) | " + " | ".join(cells) + " |")
        out.append("")
    if "nofault" in by:
        r = by["nofault"]
        out += [f"No fault (circle, configuration 3): RMS x {r['rms_x']:.4f} m, y {r['rms_y']:.4f} m.", ""]
    # every case, also those no thesis table is complete for (a subset of the cases)
    out += ["### Cases run", "", markdown(rows)]
    del need
    return "\n".join(out)


def run_check(args: argparse.Namespace) -> int:
    from rich.table import Table

    from ..faults import load_scenario

    sc = load_scenario(Path(args.file)) if not str(args.file).lstrip().startswith(("[", "{")) else \
        load_scenario(args.file)
    seed = sc.seed if sc.seed is not None else "(default 0)"
    rows = []
    for i, f in enumerate(sc.faults, 1):
        fields = {"loss": f"k={f.k:g}", "bias": f"value={f.value}", "noise": f"sigma={f.sigma}",
                  "delay": f"steps={f.steps}", "payload_step": f"value={f.value}",
                  "wrench": f"mode={f.mode} amplitude={f.amplitude} omega={f.omega:g} sigma={f.sigma}"}.get(f.kind, "")
        rows.append({"index": i, "kind": f.kind, "target": f.target, "start_s": f.start, "when": f.when,
                     "end_s": f.end, "fields": fields})
    if out_format(args) == "json":
        text = json.dumps({"source": str(sc.source), "seed": sc.seed, "faults": rows}, indent=1, default=str)
    else:
        def table(rows, con):
            t = Table(title=f"{sc.source}: {len(sc.faults)} fault(s), seed {seed}")
            for h in ("#", "kind", "target", "start", "end", "fields"):
                t.add_column(h)
            for r in rows:
                start = f"{r['start_s']:g} s" if r["start_s"] is not None else ""
                if r["when"] is not None:
                    start = (start + " and " if start else "") + f"when {r['when']}"
                t.add_row(str(r["index"]), r["kind"], r["target"], start,
                          "-" if r["end_s"] is None else f"{r['end_s']:g} s", r["fields"])
            con.print(t)

        text = render_text(rows, table, to_file=bool(args.out))
    write_out(text, args.out)
    if args.out:
        say(args, f"wrote {args.out}")
    return 0


def run_cases(args: argparse.Namespace) -> int:
    from ..faults.study import case_names

    for n in case_names():
        print(n)
    return 0
