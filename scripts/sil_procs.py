"""Helpers the SIL scripts share: which eigenorbit binary to run, and the processes of a run
(found by a string in their command line, e.g. the instance or an output directory)."""

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def default_exe():
    """target/release/eigenorbit if built, else target/debug/eigenorbit."""
    for p in ("target/release/eigenorbit", "target/debug/eigenorbit"):
        p = os.path.join(ROOT, p)
        if os.access(p, os.X_OK):
            return p
    sys.exit("build eigenorbit first (cargo build --release -p eigenorbit-host)")


def processes(needle):
    """(pid, argv) of every other process whose command line contains `needle`."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            with open(f"/proc/{d}/cmdline", "rb") as f:
                raw = f.read()
        except OSError:
            continue
        argv = [a.decode(errors="replace") for a in raw.split(b"\0") if a]
        if needle in " ".join(argv):
            out.append((int(d), argv))
    return out
