"""S1 and S2 claims (thesis 5.1, 5.2; claims 1-9 of docs/results.md) on either JR2-3R plant.

    python tools/fid_s1_s2_hifi.py                    # reduced and rolling-disc plant, ~5 min CPU
    python tools/fid_s1_s2_hifi.py --plant hifi --json out.json

Runs ssp/s1_* and ssp/s2_* (``--plant reduced``) or their ``_hifi`` copies (``jr2_3r_plant_hifi``:
the JR2 base on four rolling-disc mecanum wheels, same gains and parameter sets) through the master
with the real FMUs, measured as tests/test_s1.py and tests/test_s2.py measure them (h = 2 ms; S1:
mean |position error| in the final hold, task A pickplace [25, 30) s, task B circle [22, 30) s,
and the RMS error after 3 s on the w = 1 rad/s circle for Gamma = 1, 3, 10; S2: the eight in 20 s,
stop 22 s, ITAE x/y/z, tuned and Table 5.1 gains), and prints one line per claim with its verdict
and the numbers it rests on. The suite runs a short part of it on the hifi plant
(tests/test_s1_s2_hifi.py).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
H = 0.002
REC = ["traj.pose_d*", "plant.ee_pose*"]
S1_LAWS = ("s1_npid_estimator", "s1_npid", "s1_lpid", "s1_ctc")
S2_LAWS = ("backstepping", "adaptive_backstepping")
S2_SHORT = {"traj.duration": 20.0}
S2_UNCERTAIN = {**S2_SHORT, "traj.payload_t_on": 6.0, "traj.payload_t_off": 16.0}
#: Table 5.3's largest ideal ITAE (the tuning's acceptability bound, tests/test_s2.py)
ACCEPTABLE_ITAE = 6.077


def _err(res) -> tuple[np.ndarray, np.ndarray]:
    from mm_cosim.metrics import signal_matrix

    d = signal_matrix(res.columns, "traj.pose_d")[:, :3]
    a = signal_matrix(res.columns, "plant.ee_pose")[:, :3]
    return res.columns["time"], np.linalg.norm(d - a, axis=1)


def collect(plant: str) -> dict:
    """Every number the claims need (plain JSON)."""
    from mm_cosim.cosim import run_ssp

    sfx = "_hifi" if plant == "hifi" else ""
    out: dict = {"plant": plant, "s1": {}, "gamma": {}, "s2": {}}
    for ssv, t0 in (("pickplace", 25.0), ("circle", 22.0)):
        for law in S1_LAWS:
            r = run_ssp(ROOT / "ssp" / f"{law}{sfx}", ssv=ssv, step=H, record=REC, raise_on_error=False)
            t, e = _err(r)
            out["s1"][f"{ssv}/{law}"] = {"status": r.status, "steady": float(e[t >= t0].mean()), "max": float(e.max())}
            print(f"[{plant}] S1 {ssv} {law}: {r.status}, steady {e[t >= t0].mean() * 1e3:.3f} mm, "
                  f"max {e.max() * 1e3:.2f} mm", file=sys.stderr, flush=True)
    for G in (1.0, 3.0, 10.0):
        r = run_ssp(ROOT / "ssp" / f"s1_npid_estimator{sfx}", ssv="circle", step=H, stop_time=16.0, record=REC,
                    params={"traj.omega": 1.0, "ctrl.Gamma": G}, raise_on_error=False)
        t, e = _err(r)
        out["gamma"][f"{G:g}"] = {"status": r.status, "rms": float(np.sqrt(np.mean(e[t >= 3.0] ** 2)))}
    for gains in ("", "_k3"):
        for cond, params in (("ideal", S2_SHORT), ("uncertain", S2_UNCERTAIN)):
            for law in S2_LAWS:
                r = run_ssp(ROOT / "ssp" / f"s2_{law}{sfx}", ssv=cond + gains, step=H, stop_time=22.0,
                            params=params, record=REC, raise_on_error=False)
                itae = r.metrics["tracking"]["position"]["itae"] if r.status == "complete" else [np.nan] * 3
                out["s2"][f"{cond}{gains}/{law}"] = {"status": r.status, "itae": [float(v) for v in itae]}
                print(f"[{plant}] S2 {cond}{gains} {law}: {r.status}, ITAE {np.round(itae, 4).tolist()}",
                      file=sys.stderr, flush=True)
    return out


def verdicts(d: dict) -> list[tuple[int, str, bool, str]]:
    """(claim number of docs/results.md, claim, holds, numbers), as tests/test_s1.py / test_s2.py check them."""
    mm = lambda v: f"{v * 1e3:.3g}"  # noqa: E731
    st = {k: v["steady"] for k, v in d["s1"].items()}
    rows = []
    a = [st[f"pickplace/{law}"] for law in S1_LAWS]
    rows.append((1, "S1 task A: estimator smallest steady error",
                 d["s1"]["pickplace/s1_npid_estimator"]["max"] < 0.05 and a[0] < 0.6 * min(a[1:]) and a[3] > 20 * a[0],
                 " / ".join(mm(v) for v in a) + " mm (estimator / NPID / LPID / CTC)"))
    b = [st[f"circle/{law}"] for law in S1_LAWS]
    rows.append((2, "S1 task B: the same", b[0] < min(b[1:]), " / ".join(mm(v) for v in b) + " mm"))
    g = {k: v["rms"] for k, v in d["gamma"].items()}
    rows.append((3, "S1: Gamma below ~2 degrades", g["1"] > 2 * g["3"], f"{mm(g['1'])} vs {mm(g['3'])} mm RMS"))
    rows.append((4, "S1: Gamma above ~6 degrades", g["10"] > g["3"], f"{mm(g['10'])} vs {mm(g['3'])} mm RMS"))
    it = {k: np.array(v["itae"]) for k, v in d["s2"].items()}
    ratio = lambda c: it[f"{c}/backstepping"] / it[f"{c}/adaptive_backstepping"]  # noqa: E731
    growth = lambda law: it[f"uncertain/{law}"] / it[f"ideal/{law}"]  # noqa: E731
    fmt = lambda v: "/".join(f"{x:.3g}" for x in v)  # noqa: E731
    r_i, r_u = ratio("ideal"), ratio("uncertain")
    rows.append((5, "S2 ideal: both laws within 3x ITAE", bool(np.all((r_i <= 3) & (r_i >= 1 / 3))),
                 f"ratio {fmt(r_i)} (K = 3: {fmt(ratio('ideal_k3'))})"))
    rows.append((6, "S2 uncertain: adaptive >= 10x smaller", bool(np.all(r_u >= 10)),
                 f"ratio {fmt(r_u)} (K = 3: {fmt(ratio('uncertain_k3'))})"))
    g_c, g_a = growth("backstepping"), growth("adaptive_backstepping")
    rows.append((7, "S2: conventional grows far more than adaptive", bool(np.all(g_c >= 10) and np.all(g_a <= 4)),
                 f"growth conventional {fmt(g_c)}, adaptive {fmt(g_a)}"))
    beats = all(np.all(ratio(c + k) > 1.5) for c in ("ideal", "uncertain") for k in ("", "_k3"))
    rows.append((8, "S2: adaptive better than conventional", beats,
                 f"ratios ideal {fmt(r_i)}, uncertain {fmt(r_u)}, K = 3 {fmt(ratio('ideal_k3'))} / "
                 f"{fmt(ratio('uncertain_k3'))}"))
    worst = max(float(np.max(it[f"ideal/{law}"])) for law in S2_LAWS)
    rows.append((9, "S2: both tuned laws acceptable (ideal)", worst <= ACCEPTABLE_ITAE,
                 f"largest ideal ITAE {worst:.3g} (bound {ACCEPTABLE_ITAE})"))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plant", choices=("reduced", "hifi", "both"), default="both")
    ap.add_argument("--json", type=Path, help="write the collected numbers here")
    a = ap.parse_args(argv)
    plants = ("reduced", "hifi") if a.plant == "both" else (a.plant,)
    data = {p: collect(p) for p in plants}
    if a.json:
        a.json.write_text(json.dumps(data, indent=1))
    for p in plants:
        print(f"## {p} plant")
        for n, claim, ok, nums in verdicts(data[p]):
            print(f"{n:2d} {claim:<48s} {'holds' if ok else 'does not hold'}: {nums}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
