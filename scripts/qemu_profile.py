#!/usr/bin/env python3
"""Instruction profile of the target image from QEMU's execution log.

Run the emulator (scripts/qemu_profile.sh does it all) with `-d in_asm,exec,nochain -D LOG` (every translated block's instructions,
then every execution of a block), then: qemu_profile.py LOG IMAGE [--ticks N] [--window SYMBOL].
Counts executed instructions per address between the first and the last execution of a block
of SYMBOL (default: the controller step), and sums them by the innermost source function
(inlined frames resolved by llvm-symbolizer) and by source file:line. Divide by N ticks.
"""
import argparse, collections, re, subprocess

ap = argparse.ArgumentParser()
ap.add_argument("log"); ap.add_argument("image")
ap.add_argument("--ticks", type=int, default=1)
ap.add_argument("--window", default="ControllerParams$LT$_$GT$4step")
ap.add_argument("--top", type=int, default=40)
ap.add_argument("--files", default="")
ap.add_argument("--lines", type=int, default=0, help="also the top source lines")
a = ap.parse_args()

tb = {}          # host block pointer -> list of guest instruction addresses
pending = []; inblk = False
per_addr = collections.Counter(); snap = None; started = False
# Library leaves (soft float, integer division, libm): their instructions are also charged to
# the last project instruction executed before them (the call site).
leaf = re.compile(r"^(__|_ZN4libm|_RNvNtNtCs[0-9A-Za-z]+_17compiler_builtins|fmaxf|fminf|memcpy|memset)")
charged = collections.Counter(); charged_snap = None; caller = None
trace = re.compile(r"Trace \d+: (0x[0-9a-f]+) \[[0-9a-f]+/([0-9a-f]+)/[^\]]*\] ?(.*)")
for line in open(a.log, errors="replace"):
    if line.startswith("IN:"):
        inblk = True; pending = []; continue
    if inblk:
        if line.startswith("0x"):
            pending.append(int(line.split(":")[0], 16)); continue
        if not line.strip() or line.startswith("-"):
            continue
        inblk = False
    if line.startswith("Trace"):
        m = trace.match(line)
        if not m: continue
        h, sym = m.group(1), m.group(3)
        if pending:
            tb[h] = pending; pending = []
        hit = a.window in sym
        started = started or hit
        if started:
            ads = tb.get(h, ())
            for ad in ads:
                per_addr[ad] += 1
            if leaf.match(sym):
                if caller is not None:
                    charged[caller] += len(ads)
            elif ads:
                caller = ads[-1]
            if hit:
                snap = per_addr.copy(); charged_snap = charged.copy()
if snap is None:
    raise SystemExit(f"no execution of {a.window} in the log")
addrs = sorted(set(snap) | set(charged_snap))
out = subprocess.run(["llvm-symbolizer", "--obj", a.image, "--inlining", "--demangle", "--functions=linkage"],
                     input="\n".join(hex(x) for x in addrs), capture_output=True, text=True).stdout
# llvm-symbolizer prints, per address, pairs of lines (function, file:line:col), innermost first, then a blank line
blocks = out.strip("\n").split("\n\n")
by_fn = collections.Counter(); by_line = collections.Counter(); by_outer = collections.Counter()
by_pline = collections.Counter(); by_proj = collections.Counter(); by_proj_incl = collections.Counter(); by_mod = collections.Counter()
def project(fns, locs):
    for f, l in zip(fns, locs):
        if "/work/" in l and "/.cargo/" not in l:
            return f, l
    return fns[-1], locs[-1] if locs else "?"
import subprocess as sp
for ad, blk in zip(addrs, blocks):
    ls = blk.split("\n")
    fns = ls[0::2]; locs = ls[1::2]
    n = snap.get(ad, 0)
    pf, pl = project(fns, locs)
    by_proj[pf] += n
    by_proj_incl[pf] += n + charged_snap.get(ad, 0)
    by_pline[re.sub(r":\d+$", "", re.sub(r"^.*/work/[^/]+/", "", pl))] += n + charged_snap.get(ad, 0)
    by_mod[re.sub(r":.*", "", re.sub(r"^.*/work/[^/]+/", "", pl))] += n + charged_snap.get(ad, 0)
    by_fn[fns[0]] += n
    loc = re.sub(r"^.*/(src/|rustc/[0-9a-f]+/)", "", locs[0]) if locs else "?"
    by_line[(loc.rsplit(":", 1)[0], fns[0])] += n
    by_outer[fns[-1]] += n
names = list(by_fn) + list(by_outer) + [f for _, f in by_line] + list(by_proj)
dm = dict(zip(names, sp.run(["llvm-cxxfilt"], input="\n".join(names), capture_output=True, text=True).stdout.split("\n")))
tot = sum(snap.values())
t = a.ticks
print(f"instructions in the window: {tot} ({tot / t:.0f} per tick over {t} ticks)")
print("-- by innermost project function (inlined frames resolved), self / with library calls made from it, per tick")
for f, n in by_proj_incl.most_common(a.top):
    print(f"{by_proj[f] / t:10.1f} {n / t:10.1f} {dm.get(f, f)[:140]}")
def table(title, counter, width=150):
    print(f"-- {title}, per tick")
    for f, n in counter.most_common(a.top):
        print(f"{n / t:10.1f} {dm.get(f, f)[:width]}")
table("by project source file, with library calls", by_mod)
table("by innermost (inlined) function", by_fn)
table("by outermost (real) function", by_outer)
if a.lines:
    print("-- by project source line (innermost project frame), with library calls, per tick")
    for l, n in sorted(by_pline.items()):
        if n / t >= 0.5 and (not a.files or any(f in l for f in a.files.split(","))):
            print(f"{n / t:10.1f} {l}")
    print("-- by source line, per tick")
    for (l, f), n in by_line.most_common(a.lines):
        print(f"{n / t:10.1f} {l:60} {dm.get(f, f)[:80]}")
