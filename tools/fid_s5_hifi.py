"""S5 claims (thesis 5.5; the claim table of docs/results_s5.md) on one of the S5 plants.

    nice -n 5 python tools/fid_s5_hifi.py                      # rolling-disc plant, ~6 min CPU
    python tools/fid_s5_hifi.py --plant dynamic --jobs 2 --json out.json
    python tools/fid_s5_hifi.py --only one_fault                # Table 5.5, PI jump, detector

Runs every S5 case in-process (``mm_cosim.faults.study.run_case``: the Jacobi loop that equals a
master run of ``ssp/s5_ftc``, ``ssp/s5_ftc/dynamic`` or ``ssp/s5_ftc/hifi``) at the S5 step
h = 10 ms (the hifi plant: 10 implicit 1 ms steps per communication step), measures the claims
exactly as tests/test_ftc.py does on the kinematic plant (same bounds) and prints one line per
claim with its verdict and the numbers it rests on, then the per-case metrics. The suite runs a
short part of it on the hifi plant (tests/test_s5_hifi.py).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
H = 0.01


def _rms(m) -> float:
    return float(np.hypot(m["rms_x"], m["rms_y"]))


def _run(job):
    name, plant, over = job
    from mm_cosim.faults.study import run_case

    t0 = time.process_time()
    over = dict(over)
    free = over.pop("free_wheel", False)
    if free:  # the failed drives back-drivable: the dead wheels spin freely from their fault time
        from mm_cosim.faults.study import CONNECTIONS, RECORD, case, case_metrics, fault_time, make_blocks, run_blocks

        c = case(name, **over)
        blocks = make_blocks(c, plant)
        blocks["plant"].free_after = {i - 1: fault_time(c) for i in c.failed}
        r = run_blocks(blocks, CONNECTIONS, 0.0, H, int(round(c.stop_time / H)), RECORD)
        r["metrics"] = case_metrics(r, c)
        over["free_wheel"] = True
    else:
        r = run_case(name, plant=plant, h=H, **over)
    out = dict(r["metrics"])
    out["cpu_s"] = time.process_time() - t0
    if over.get("ctrl.health_source") == "detector":
        t, mode = r["time"], r["ctrl.mode"][:, 0]
        out["t_detect"] = float(t[np.argmax(mode > 0)]) if (mode > 0).any() else None
        out["mode_clean"] = bool(np.all(mode[t < 20.0] == 0) and (mode > 0).any()
                                 and np.all(mode[t >= out["t_detect"]] == 1))
    return name, over, out


def jobs(plant: str, only: str | None, free_wheel: bool = False) -> list:
    from mm_cosim.control.ftc import LX0
    from mm_cosim.faults.study import case_names

    one = [(n, plant, {}) for n in case_names() if n.startswith("onefault")] + [("nofault", plant, {})]
    one += [("onefault_wpi_a1", plant, {"ctrl.tau_h": 0.0}),
            ("onefault_wpi_a1", plant, {"ctrl.health_source": "detector"})]
    two = [(n, plant, {}) for n in case_names() if n.startswith("twofault")]
    fig = [("twofault_circle_c3_a14", plant, {"ctrl.ly": LX0 * ar, "plant.ly": LX0 * ar}) for ar in (0.8, 1.2)]
    sets = {"one_fault": one, "two_fault": two, "fig_5_19": fig, None: one + two + fig}[only]
    if free_wheel:
        sets = [(n, p, {**o, "free_wheel": True}) for n, p, o in sets if n != "nofault"]
    return sets


def claims(res: dict) -> list[tuple[str, bool | None, str]]:
    """(claim, verdict, numbers) from the results keyed (case, frozen overrides)."""
    from mm_cosim.control.ftc import R0

    free = any(dict(o).get("free_wheel") for (_, o) in res)

    def get(n, **over):
        if free:
            over["free_wheel"] = True
        return res.get((n, tuple(sorted(over.items()))))

    out = []
    wpi = {a: get(f"onefault_wpi_a{a}") for a in range(1, 5)}
    pi = {a: get(f"onefault_pi_a{a}") for a in range(1, 5)}
    if all(wpi.values()) and all(pi.values()):
        ok = all(m["rms_x"] <= 0.02 and m["rms_y"] <= 0.02 for m in wpi.values())
        out.append(("one fault: WPI RMS <= 0.02 m per axis (thesis ~0.006/0.008)", ok,
                    "WPI x/y a1..a4: " + ", ".join(f"{m['rms_x']:.4f}/{m['rms_y']:.4f}" for m in wpi.values())))
        ratio = [_rms(pi[a]) / _rms(wpi[a]) for a in range(1, 5)]
        out.append(("one fault: reduced-B inverse > 2x the WPI", all(r > 2.0 for r in ratio),
                    "PI x/y a1..a4: " + ", ".join(f"{m['rms_x']:.4f}/{m['rms_y']:.4f}" for m in pi.values())
                    + "; ratio " + ", ".join(f"{r:.2f}" for r in ratio)))
        sw = get("onefault_wpi_a1", **{"ctrl.tau_h": 0.0})
        rates = [wpi[a]["peak_rate_at_fault"] for a in range(1, 5)]
        ok = all(r * R0 <= 2.5 for r in rates) and (sw is not None and all(r <= 0.1 * sw["peak_rate_at_fault"]
                                                                               for r in rates))
        out.append(("WPI: no abrupt jump (rim <= 2.5 m/s2, <= 1/10 of the unfiltered switch)", ok,
                    "WPI peak rate a1..a4 " + " / ".join(f"{r:.1f}" for r in rates) + " rad/s2"
                    + (f", unfiltered switch {sw['peak_rate_at_fault']:.1f} rad/s2" if sw else "")))
        pr = [pi[a]["peak_rate_at_fault"] for a in range(1, 5)]
        out.append(("PI: abrupt jump (PI peak rate >= 2x the WPI's)", all(p >= 2 * w for p, w in zip(pr, rates)),
                    "PI " + " / ".join(f"{r:.1f}" for r in pr) + " rad/s2, ratio "
                    + ", ".join(f"{p / w:.2f}" for p, w in zip(pr, rates))))
    det = get("onefault_wpi_a1", **{"ctrl.health_source": "detector"})
    if det:
        td = det["t_detect"]
        ok = bool(det["mode_clean"] and td is not None and 20.0 < td <= 20.16
                  and det["rms_x"] <= 0.02 and det["rms_y"] <= 0.02)
        out.append(("a simple detector suffices (detects within 0.16 s, WPI RMS <= 0.02 m)", ok,
                    f"detection at {td} s, RMS {det['rms_x']:.4f}/{det['rms_y']:.4f} m"))
    plain = (("free_wheel", True),) if free else ()
    sp = {n: m for (n, o), m in res.items() if n.startswith("twofault_setpoint") and o == plain}
    if len(sp) == 24:
        tol = {n: m["goal_tolerance_pct"] for n, m in sp.items()}
        bad = {n: round(v, 1) for n, v in tol.items() if v > 7.0}
        out.append(("two faults, set-point: goal within 7 % in >= 18/24", len(tol) - len(bad) >= 18,
                    f"{len(tol) - len(bad)}/24 within 7 % (max {max(tol.values()):.2f} %); misses {bad}"))
    ci = {n: _rms(m) for (n, o), m in res.items() if n.startswith("twofault_circle") and o == plain}
    if len(ci) == 24:
        few = sum(v <= 0.05 for v in ci.values())
        out.append(("two faults, circle: <= 5 cm in >= 18/24, all < 1 m", few >= 18 and max(ci.values()) < 1.0,
                    f"{few}/24 below 5 cm, max {max(ci.values()):.3f} m"))
    from mm_cosim.control.ftc import LX0

    d = {ar: get("twofault_circle_c3_a14", **{"ctrl.ly": LX0 * ar, "plant.ly": LX0 * ar}) for ar in (0.8, 1.2)}
    if all(d.values()):
        out.append(("Fig. 5.19: ly/lx < 1 spirals in, > 1 out", d[0.8]["radius_drift"] < -0.01
                    and d[1.2]["radius_drift"] > 0.01,
                    f"radius drift {d[0.8]['radius_drift']:+.4f} m (0.8), {d[1.2]['radius_drift']:+.4f} m (1.2); "
                    f"RMS {_rms(d[0.8]):.3f}/{_rms(d[1.2]):.3f} m"))
    return out


def report(res: dict, plant: str) -> str:
    """The runs without overrides laid out as Tables 5.5-5.7 (``mm_cosim.cli.cmd_faults.report``)."""
    from mm_cosim.cli.cmd_faults import report as tables
    from mm_cosim.faults.study import case, thesis_value

    rows = []
    for (n, o), m in res.items():
        if o and o != (("free_wheel", True),):
            continue
        c = case(n)
        tv = thesis_value(n) or (None, None)
        rows.append({"case": n, "task": c.task, "config": c.config, "failed": list(c.failed),
                     "allocation": c.allocation, **m, "thesis_rms_x": tv[0], "thesis_rms_y": tv[1]})
    return tables(rows, plant, H)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plant", default="hifi", choices=("kinematic", "dynamic", "hifi"))
    ap.add_argument("--only", choices=("one_fault", "two_fault", "fig_5_19"))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--free-wheel", action="store_true", help="what-if: the failed drives are back-drivable, the "
                    "dead wheels spin freely from their fault time (FTCPlatformHifi.free_after) instead of being held")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--report", metavar="FILE", help="Tables 5.5-5.7 (ours / thesis) as Markdown, as "
                    "mm-cosim faults summary --report")
    a = ap.parse_args(argv)
    import os

    if a.free_wheel and a.plant != "hifi":
        ap.error("--free-wheel needs --plant hifi")
    work = jobs(a.plant, a.only, a.free_wheel)
    t0 = time.time()
    res = {}
    with ProcessPoolExecutor(a.jobs) as ex:
        for name, over, m in ex.map(_run, work):
            res[(name, tuple(sorted(over.items())))] = m
    cpu = sum(m["cpu_s"] for m in res.values())
    what = " (failed drives free-wheeling)" if a.free_wheel else ""
    print(f"S5 on the {a.plant} plant{what}, h = {H} s: {len(res)} runs, {cpu:.0f} s CPU, "
          f"{time.time() - t0:.0f} s wall, "
          f"load average {os.getloadavg()[0]:.2f}")
    cl = claims(res)
    for text, ok, nums in cl:
        print(f"[{'holds' if ok else 'FAILS'}] {text}: {nums}")
    print(f"{sum(1 for _, ok, _ in cl if ok)} of {len(cl)} measured claims hold "
          "(aspect ratio 1 in configuration 3: a ConfigError on every plant, tests/test_ftc.py)")
    for (n, o), m in res.items():
        keys = ("rms_x", "rms_y", "final_error", "max_error", "goal_tolerance_pct", "radius_drift",
                "peak_rate_at_fault", "peak_wheel_speed")
        print(n, dict(o) if o else "", " ".join(f"{k}={m[k]:.4f}" for k in keys if m.get(k) is not None))
    if a.report:
        Path(a.report).write_text(report(res, a.plant))
    if a.json:
        runs = [{"case": n, "overrides": dict(o), **m} for (n, o), m in res.items()]
        Path(a.json).write_text(json.dumps({"plant": a.plant, "h": H, "claims": cl, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.path[:0] = [str(ROOT), str(ROOT / "src")]
    sys.exit(main())
