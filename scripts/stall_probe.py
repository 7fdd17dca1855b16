#!/usr/bin/env python3
"""How often this machine stops a running process: spin on the clock for SECONDS and count the gaps
between consecutive reads longer than 200 µs and 1 ms. On a VM these are the host's preemptions
(steal); no scheduling policy inside the guest removes them, so they bound the deadline misses of
a real-time run. Usage: scripts/stall_probe.py [SECONDS]   (run it at normal priority: under
SCHED_FIFO a 100 % spinner is throttled by the kernel for 50 ms every second)."""
import sys
import time


def main() -> None:
    secs = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    with open("/proc/stat") as f:
        steal0 = int(f.readline().split()[8])
    t_end = time.perf_counter() + secs
    last = time.perf_counter()
    gaps = []
    while True:
        now = time.perf_counter()
        if now - last > 200e-6:
            gaps.append(now - last)
        last = now
        if now > t_end:
            break
    with open("/proc/stat") as f:
        steal1 = int(f.readline().split()[8])
    gaps.sort()
    print(
        f"{secs:.0f} s: gaps > 200 us {len(gaps)}, > 1 ms {sum(g > 1e-3 for g in gaps)}, "
        f"max {gaps[-1] * 1e3 if gaps else 0.0:.2f} ms, steal {steal1 - steal0} jiffies; "
        f"longest: {[round(g * 1e3, 2) for g in gaps[-8:]]}"
    )


if __name__ == "__main__":
    main()
