#!/usr/bin/env python3
"""Summarises `eigenorbit eval --json` for BENCHMARKS.md: the orbit controller against each
baseline per scenario, the targets it misses, and where each baseline wins or loses.

    ./target/debug/eigenorbit eval --json > eval.json
    python3 bench/eval_report.py eval.json
"""
import json
import math
import sys


def fmt(v, spec):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return format(v, spec)


def main(path):
    d = json.load(open(path))
    rows = {}
    for r in d["results"]:
        rows.setdefault(r["scenario"], {})[r["controller"]] = r
    names = ["computed-torque", "computed-torque-phase", "energy-only"]
    print("| scenario | lock/s | transv/mrad | dE/E* | ρ | ρ_joint | τ_rms N·m | ∫τ²dt | recov/s | CT: lock, transv, ρ_j, τ_rms | CT-phase: lock, transv, ρ_j, τ_rms | energy-only: transv, ρ_j, τ_rms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for sc, by in rows.items():
        eo = by["eigenorbit"]
        cells = [
            sc + (" (refused)" if eo["refused"] else ""),
            fmt(eo["lock_time_s"], ".2f"),
            fmt(eo["transverse_rms"] * 1e3, ".3f"),
            fmt(eo["energy_error_rel"], ".1e"),
            fmt(eo["effort_ratio"], ".4f"),
            fmt(eo["effort_ratio_joint"], ".4f"),
            fmt(eo["torque_rms"], ".4f"),
            fmt(eo["torque_sq_integral"], ".3g"),
            fmt(eo["recovery_time_s"], ".2f"),
        ]
        for n in names[:2]:
            b = by.get(n)
            cells.append(
                "-" if b is None else
                f'{fmt(b["lock_time_s"], ".2f")}, {fmt(b["transverse_rms"] * 1e3, ".3g")}, '
                f'{fmt(b["effort_ratio_joint"], ".4f")}, {fmt(b["torque_rms"], ".4f")}'
            )
        b = by.get("energy-only")
        cells.append(
            "-" if b is None else
            f'{fmt(b["transverse_rms"] * 1e3, ".3g")}, {fmt(b["effort_ratio_joint"], ".4f")}, '
            f'{fmt(b["torque_rms"], ".4f")}'
        )
        print("| " + " | ".join(cells) + " |")
    print()
    print("Switches in flight:")
    for sc, by in rows.items():
        for c, r in by.items():
            if r.get("switch"):
                s = r["switch"]
                print(f'- {sc} {c}: lock {fmt(s["lock_time_s"], ".2f")} s, peak {s["peak_torque"]:.2f} N·m, '
                      f'energy injected {s["energy_injected"]:.3f} J, Σ|τ_i q̇_i| {s["work_joint_abs"]:.3f} J')
    print()
    print(f'Misses ({len(d["misses"])}):')
    for m in d["misses"]:
        print(f"- {m}")
    print()
    ab = d.get("ablations", [])
    print(f"Ablations (a part of the controller switched off; expected, not misses) ({len(ab)}):")
    for m in ab:
        print(f"- {m}")
    print()
    ties = d.get("ties", [])
    print(f"RMS-torque comparisons neither met nor missed (ties at the physical limit, baselines off the orbit) ({len(ties)}):")
    for m in ties:
        print(f"- {m}")
    print()
    # Where each baseline wins: a lower RMS torque or ρ_joint with the transverse target met.
    print("Baselines beating the orbit controller (transverse ≤ 2 mrad and lower τ_rms):")
    for sc, by in rows.items():
        eo = by["eigenorbit"]
        for n in names:
            b = by.get(n)
            if b and b["transverse_rms"] <= 2e-3 and b["torque_rms"] < eo["torque_rms"]:
                print(f'- {sc}: {n} τ_rms {b["torque_rms"]:.4f} < {eo["torque_rms"]:.4f}, '
                      f'transv {b["transverse_rms"]*1e3:.3f} mrad, ρ_j {fmt(b["effort_ratio_joint"], ".4f")}')


if __name__ == "__main__":
    main(sys.argv[1])
