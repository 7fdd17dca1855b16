#!/usr/bin/env python3
"""Soak: one simulated hour (3.6 M lockstep ticks) of the demo's job (RELIABILITY.md, "Soak").

Runs `eigenorbit demo --seconds S --json` (brake orbit, table, flash over sil:, lockstep SIL
run, figures) and, while it runs, samples the resident memory (VmRSS) of its plant and target
every few seconds. Afterwards it reads the run log (decimated by default to 200 000 rows) and
reports:

- phase drift: the controller's phase, unwrapped, against elapsed time over the orbit period,
  in periods, over the tracked part of the run (fit slope and end-to-end drift);
- transverse RMS and energy error over the second half and over the last 5 minutes (growth
  would show as a difference);
- RSS of plant and target: first sample after warm-up, last, largest;
- the energy books (the plant's balance residual) and the log's size and rows.

Usage: scripts/soak.py [--seconds 3600] [--exe PATH] [--json FILE] [--log-full]
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sil_procs import default_exe, processes  # noqa: E402



def rss_kib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def children_of(needle):
    """role (plant, target) → pid of the SIL processes whose command line holds `needle`."""
    return {argv[2]: pid for pid, argv in processes(needle) if len(argv) > 2 and argv[1] == "sim"}


def sampler(needle, every, samples, stop):
    t0 = time.monotonic()
    while not stop.is_set():
        for role, pid in children_of(needle).items():
            r = rss_kib(pid)
            if r is not None:
                samples.setdefault(role, []).append((round(time.monotonic() - t0, 1), r))
        stop.wait(every)


def eo_json(exe, args):
    r = subprocess.run([exe] + args, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"eigenorbit {' '.join(args)} failed: {r.stderr}")
    return json.loads(r.stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--exe", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--every", type=float, default=5.0, help="RSS sample period, s")
    a = ap.parse_args()
    exe = a.exe or default_exe()
    with tempfile.TemporaryDirectory(prefix="eo-soak-") as work:
        out = os.path.join(work, "demo")
        samples, stop = {}, threading.Event()
        th = threading.Thread(target=sampler, args=(out, a.every, samples, stop), daemon=True)
        th.start()
        t0 = time.monotonic()
        r = subprocess.run([exe, "demo", "--seconds", str(a.seconds), "--json", "--out", out],
                           capture_output=True, text=True)
        wall = time.monotonic() - t0
        stop.set()
        th.join()
        if r.returncode != 0:
            sys.exit(f"demo failed: {r.stderr}")
        demo = json.loads(r.stdout)
        log = demo["log"]
        log_bytes = os.path.getsize(log)
        period = demo["orbit_period"]
        # Phase drift over the tracked part: unwrap the phase (in periods) and compare with
        # elapsed time / T from the first tracked row on.
        ts, ph = [], []
        with open(log) as f:
            head = f.readline().strip().split(",")
            i_ph, i_mode = head.index("phase"), head.index("mode")
            turns, last = 0.0, None
            for line in f:
                v = line.split(",")
                p, mode = float(v[i_ph]), int(v[i_mode])
                if mode != 2 or math.isnan(p):
                    continue
                if last is not None and p - last < -0.5:
                    turns += 1.0
                elif last is not None and p - last > 0.5:
                    turns -= 1.0
                last = p
                ts.append(float(v[0]))
                ph.append(turns + p)
        rows = demo["ticks"] and sum(1 for _ in open(log)) - 1
        drift = None
        if len(ts) > 2:
            n = len(ts)
            mt, mp = sum(ts) / n, sum(ph) / n
            slope = sum((t - mt) * (p - mp) for t, p in zip(ts, ph)) / sum((t - mt) ** 2 for t in ts)
            resid = max(abs((p - mp) - slope * (t - mt)) for t, p in zip(ts, ph))
            drift = {
                "tracked_from_s": ts[0],
                "tracked_to_s": ts[-1],
                "periods": (ts[-1] - ts[0]) / period,
                "rate_error": slope * period - 1.0,
                "end_to_end_periods": (ph[-1] - ph[0]) - (ts[-1] - ts[0]) / period,
                "max_fit_residual_periods": resid,
            }
        table = demo["table"]
        half = eo_json(exe, ["plot", "run", log, "--table", table, "--window",
                             str(a.seconds / 2), "--json", "--out", os.path.join(work, "p1")])
        last5 = eo_json(exe, ["plot", "run", log, "--table", table, "--window",
                              str(max(a.seconds - 300, 0)), "--json", "--out",
                              os.path.join(work, "p2")])
        with open(os.path.join(out, "run.json")) as f:
            run = json.load(f)
        plant = run["plant"]

    def rss_summary(v):
        if not v:
            return None
        warm = [x for x in v if x[0] >= 10.0] or v
        return {"samples": len(v), "first_kib": warm[0][1], "last_kib": v[-1][1],
                "max_kib": max(x[1] for x in v), "growth_kib": v[-1][1] - warm[0][1]}

    report = {
        "exe": exe,
        "simulated_s": a.seconds,
        "ticks": demo["ticks"],
        "wall_s": round(wall, 1),
        "ticks_per_second": demo["ticks_per_second"],
        "deadline_misses": demo["deadline_misses"],
        "final_mode": demo["final_mode"],
        "phase_drift": drift,
        "second_half": {k: half.get(k) for k in ("transverse_rms", "energy_error_rel", "effort_ratio")},
        "last_5_min": {k: last5.get(k) for k in ("transverse_rms", "energy_error_rel", "effort_ratio")},
        "books": {
            "balance_residual_J": plant["balance_residual"],
            "friction_dissipation_J": plant["friction_dissipation"],
            "motor_work_J": plant["motor_work"],
            "relative": abs(plant["balance_residual"]) / max(plant["friction_dissipation"], 1e-300),
            "log_max_row_residual_J": half.get("balance_residual_max"),
        },
        "log": {"bytes": log_bytes, "rows": rows, "every": plant.get("log_every")},
        "rss": {role: rss_summary(v) for role, v in samples.items()},
    }
    print(json.dumps(report, indent=2))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
