"""The S3 and S4 claims (thesis 5.3, 5.4) on either JR2 plant, with or without an actuator set.

    python tools/fid_claims.py                                   # reduced plant, actuators off
    python tools/fid_claims.py --plant hifi                      # rolling-disc plant (ssp/*_hifi)
    python tools/fid_claims.py --plant hifi --act realistic_actuators --json out.json

Runs ssp/s3_jplus and ssp/s3_resolved (or their ``_hifi`` copies) on the four shapes (27 s,
h = 10 ms), the resolved-motion Λ sweep on the cubic (Λ = 2..10, 3 s) and ssp/s4_double_loop
ideal/uncertain, through the master with the real FMUs, and prints one line per claim:
verdict and the numbers it rests on (the same checks as tests/test_s3_claims.py and
tests/test_s4_double_loop.py, which run them on the reduced plant; the suite runs a few of
them on the hifi plant and with actuators on, short). ``--act NAME`` merges the parameter set
``NAME.ssv`` of each system (``plant.act_*`` values) into every run. ``--stop T`` shortens the
27 s runs (the claims then see part of the path); ``--parts`` runs a subset (data only, no
verdicts). A full set took 3-4 min (reduced) and 6-12 min (hifi) of wall time here at load
average 2-11 on the shared 2-core machine.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHAPES = ("eight", "infinity", "circle", "square")
R_MIN = 0.705
POS_LIMIT, ORI_LIMIT = 0.15, 0.1
LAMS = (2.0, 4.0, 6.0, 8.0, 10.0)


def act_params(system: Path, act: str | None) -> dict:
    """The values of ``system/act.ssv`` as run_ssp params (empty without ``act``)."""
    if not act:
        return {}
    from mm_cosim.cosim.ssp import load_ssv

    return {p.name: p.value for p in load_ssv(system / f"{act}.ssv").parameters}


def collect(plant: str, act: str | None, stop: float | None, parts=("s3", "sweep", "s4")) -> dict:
    """Metrics of every run the claims need (plain JSON)."""
    from mm_cosim.cosim import run_ssp

    sfx = "_hifi" if plant == "hifi" else ""
    out: dict = {"plant": plant, "act": act, "stop": stop, "s3": {}, "s4": {}, "sweep": None}
    for ctrl in ("jplus", "resolved") if "s3" in parts else ():
        system = ROOT / "ssp" / f"s3_{ctrl}{sfx}"
        ap = act_params(system, act)
        for shape in SHAPES:
            out["s3"][f"{ctrl}/{shape}"] = _run(run_ssp, system, shape, ap, stop)
            print(f"  {system.name} {shape}: done", file=sys.stderr, flush=True)
    if "sweep" in parts:
        system = ROOT / "ssp" / f"s3_resolved{sfx}"
        ap = act_params(system, act)
        t_conv, t_off, peak_w, peak_q = [], [], [], []
        for lam in LAMS:
            r = run_ssp(system, ssv="cubic", params={**ap, "ctrl.lam": lam}, stop_time=3.0)
            c = r.columns
            e = np.linalg.norm(np.stack([c[f"traj.pose_d[{i}]"] - c[f"plant.ee_pose[{i}]"] for i in (1, 2, 3)]),
                               axis=0)
            above = np.nonzero(e > 0.002)[0]
            t_conv.append(float(c["time"][above[-1]]) if len(above) else 0.0)
            # the same, 2 mm above the error at 3 s (a plant with a static offset, e.g. the chassis'
            # pitch on its wheels, never gets below 2 mm)
            above = np.nonzero(e > e[-1] + 0.002)[0]
            t_off.append(float(c["time"][above[-1]]) if len(above) else 0.0)
            peak_w.append(r.metrics["peak_wheel_speed"])
            peak_q.append(r.metrics["peak_joint_speed"])
        out["sweep"] = {"lam": list(LAMS), "t_conv": t_conv, "t_conv_offset": t_off, "peak_wheel": peak_w,
                        "peak_joint": peak_q}
        print("  lambda sweep: done", file=sys.stderr, flush=True)
    system = ROOT / "ssp" / f"s4_double_loop{sfx}"
    ap = act_params(system, act)
    for cond in ("ideal", "uncertain") if "s4" in parts else ():
        out["s4"][cond] = _run(run_ssp, system, cond, ap, stop)
        print(f"  {system.name} {cond}: done", file=sys.stderr, flush=True)
    return out


def _run(run_ssp, system, ssv, params, stop):
    """The run's metrics; a run that fails (e.g. a diverging plant) gives {"failed": message}."""
    r = run_ssp(system, ssv=ssv, params=params, stop_time=stop, raise_on_error=False)
    if r.status != "complete":
        msg = f"{system.name} {ssv}: {r.status}: {getattr(r, 'error', '') or ''}"
        print("  " + msg, file=sys.stderr, flush=True)
        return {"failed": msg}
    return r.metrics


def _get(m, *keys):
    if "failed" in m:
        return float("nan")
    for k in keys:
        m = m[k]
    return m


def _at(m, part, key):
    if "failed" in m:
        return [float("nan")] * 3 if key == "rms" else float("nan")
    return m["tracking"]["after_transient"][part][key]


def claims(d: dict) -> list[tuple[str, bool, str]]:
    """(claim, holds, numbers) for every S3/S4 claim, from :func:`collect`'s data."""
    s3, s4 = d["s3"], d["s4"]
    out = []
    worst_p = max(_at(s3[f"{c}/{s}"], "position", "max_norm") for c in ("jplus", "resolved") for s in SHAPES)
    worst_o = max(_at(s3[f"{c}/{s}"], "orientation", "max_norm") for c in ("jplus", "resolved") for s in SHAPES)
    for c in ("jplus", "resolved"):
        p = [_at(s3[f"{c}/{s}"], "position", "max_norm") for s in SHAPES]
        o = [_at(s3[f"{c}/{s}"], "orientation", "max_norm") for s in SHAPES]
        ok = max(p) <= POS_LIMIT and max(o) <= ORI_LIMIT
        out.append((f"S3 {c} within 0.15 m / 0.1 rad after 3 s", ok,
                    f"max after 3 s {_mm(p)} mm, {_mrad(o)} mrad"))
    ja = [_at(s3[f"jplus/{s}"], "position", "rms_norm") for s in SHAPES]
    ra = [_at(s3[f"resolved/{s}"], "position", "rms_norm") for s in SHAPES]
    ratio = [max(a, b) / min(a, b) for a, b in zip(ja, ra)]
    out.append(("S3 position RMS of both within 2.5x", max(ratio) <= 2.5,
                f"RMS-norm after 3 s J+ {_mm(ja)} mm, resolved {_mm(ra)} mm (ratio up to {max(ratio):.2f})"))
    jm = [_get(s3[f"jplus/{s}"], "tracking", "position", "max_norm") for s in SHAPES]
    rm = [_get(s3[f"resolved/{s}"], "tracking", "position", "max_norm") for s in SHAPES]
    out.append(("S3 resolved has the larger initial transient (> 3x)", all(r > 3 * j for j, r in zip(jm, rm)),
                f"whole-run max J+ {_mm(jm)} mm, resolved {_mm(rm)} mm"))
    jo = [_at(s3[f"jplus/{s}"], "orientation", "rms_norm") for s in SHAPES]
    ro = [_at(s3[f"resolved/{s}"], "orientation", "rms_norm") for s in SHAPES]
    out.append(("S3 resolved orientation RMS lower than J+'s", all(r < j for j, r in zip(jo, ro)),
                f"orientation RMS-norm after 3 s resolved {_mrad(ro)} vs J+ {_mrad(jo)} mrad"))
    jd = [_get(s3[f"jplus/{s}"], "min_ee_vehicle_distance") for s in SHAPES]
    rd = [_get(s3[f"resolved/{s}"], "min_ee_vehicle_distance") for s in SHAPES]
    out.append(("S3 J+ brings the EE inside R_min on some trajectory", min(jd) < R_MIN,
                f"J+ min EE-vehicle distance {_m(jd)} m (R_min {R_MIN})"))
    out.append(("S3 resolved never inside R_min", min(rd) >= R_MIN, f"resolved min distance {_m(rd)} m"))
    if d["sweep"]:
        sw = d["sweep"]
        t, w, q = (np.array(sw[k]) for k in ("t_conv", "peak_wheel", "peak_joint"))

        def mono(k):
            return bool(np.all(np.diff(t[:k]) < 0) and np.all(np.diff(w[:k]) > 0) and np.all(np.diff(q[:k]) > 0))

        nums = (f"2 mm convergence {', '.join(f'{x:.2f}' for x in t)} s; peak wheel "
                f"{', '.join(f'{x:.2f}' for x in w)}, joint {', '.join(f'{x:.3f}' for x in q)} rad/s (Λ = 2..10)")
        out.append(("S3 Λ = 2..8: faster convergence, higher peak speeds", mono(4), nums))
        out.append(("S3 Λ = 2..10 monotone", mono(5), "(same sweep)"))
        to = np.array(sw["t_conv_offset"])
        ok = bool(np.all(np.diff(to[:4]) < 0) and np.all(np.diff(w[:4]) > 0) and np.all(np.diff(q[:4]) > 0))
        out.append(("S3 Λ = 2..8, convergence to 2 mm above the error at 3 s", ok,
                    f"convergence {', '.join(f'{x:.2f}' for x in to)} s (Λ = 2..10)"))
    for cond in ("ideal", "uncertain"):
        p, o = _at(s4[cond], "position", "max_norm"), _at(s4[cond], "orientation", "max_norm")
        out.append((f"S4 {cond} within the S3 design limits", p <= POS_LIMIT and o <= ORI_LIMIT,
                    s4[cond].get("failed") or f"max after 3 s {p * 1e3:.2f} mm / {o * 1e3:.1f} mrad"))
    gp = np.array(_at(s4["uncertain"], "position", "rms")) / np.array(_at(s4["ideal"], "position", "rms"))
    go = np.array(_at(s4["uncertain"], "orientation", "rms")) / np.array(_at(s4["ideal"], "orientation", "rms"))
    out.append(("S4 z and pitch grow most under uncertainty", int(np.argmax(gp)) == 2 and int(np.argmax(go)) == 1,
                "uncertain/ideal RMS x/y/z " + "/".join(f"{x:.2f}" for x in gp)
                + ", roll/pitch/yaw " + "/".join(f"{x:.2f}" for x in go)))
    up, uo = _at(s4["uncertain"], "position", "rms"), _at(s4["uncertain"], "orientation", "rms")
    out.append(("S4 z and pitch the largest components (uncertain)",
                int(np.argmax(up)) == 2 and int(np.argmax(uo)) == 1,
                f"RMS x/y/z {_mm(up, '/')} mm, roll/pitch/yaw {_mrad(uo, '/')} mrad"))
    out.append(("(S3 worst after 3 s, both laws)", True, f"{worst_p * 1e3:.2f} mm / {worst_o * 1e3:.1f} mrad"))
    return out


def _mm(v, sep=", "):
    return sep.join(f"{x * 1e3:.2f}" for x in v)


def _mrad(v, sep=", "):
    return sep.join(f"{x * 1e3:.2f}" for x in v)


def _m(v):
    return ", ".join(f"{x:.4f}" for x in v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plant", choices=("reduced", "hifi"), default="reduced")
    ap.add_argument("--act", help="actuator parameter set NAME.ssv of each system (e.g. realistic_actuators)")
    ap.add_argument("--stop", type=float, help="stop time of the S3/S4 runs (default: the SSD's 27 s)")
    ap.add_argument("--parts", default="s3,sweep,s4", help="comma-separated subset of s3, sweep, s4")
    ap.add_argument("--json", help="write the collected metrics and verdicts here")
    a = ap.parse_args(argv)
    d = collect(a.plant, a.act, a.stop, tuple(a.parts.split(",")))
    if set(a.parts.split(",")) != {"s3", "sweep", "s4"}:  # a subset: the data, no verdicts
        print(json.dumps({"sweep": d["sweep"], "s3": sorted(d["s3"]), "s4": sorted(d["s4"])}, default=float))
        rows = []
    else:
        rows = claims(d)
    print(f"plant {a.plant}, actuators {a.act or 'off'}, stop {a.stop or 27.0} s, h = 10 ms")
    for name, ok, nums in rows:
        print(f"| {name} | {'holds' if ok else 'does not hold'} | {nums} |")
    if a.json:
        d["claims"] = [{"claim": n, "holds": ok, "numbers": s} for n, ok, s in rows]
        Path(a.json).write_text(json.dumps(d, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
