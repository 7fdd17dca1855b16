#!/usr/bin/env python3
"""Process-fault trials of the SIL (RELIABILITY.md, "Process faults").

Each trial starts a SIL run (lockstep by default: the outcome does not depend on how loaded
the machine is; --clock realtime for 1 kHz wall-clock runs) with its own instance, strikes
one process with SIGKILL or SIGTERM at a random moment, and checks:

- runner:  the plant and target die with their runner (parent-death signal / the runner's
           own stop); reaction = ms from the signal until neither is alive.
- target:  the lone plant notices (its "command timeout after N ticks ... (target Dead|Absent)"
           event; reaction = those N ticks, and the wall time they took); a restarted target
           takes over ("commands resumed") and re-acquires the orbit (mode Track again; ticks
           from the resume to Track).
- plant:   the lone target notices (its controller goes Safe on the watchdog); reaction = ms
           from the signal to the Safe line; a restarted plant is answered on every tick.

In every trial no process of the instance may outlive a hard bound (a hang is a failure),
and the instance's files in /dev/shm and the iceoryx2 root must be gone at the end. Target
and plant trials restart over the files the killed process left (SIGKILL leaves them), so
they also check that a new process cleans up a dead instance and runs.

Usage: scripts/kill_trials.py [--trials N] [--seed S] [--exe PATH] [--json FILE]
(default exe: target/release/eigenorbit if built, else target/debug/eigenorbit)
"""

import argparse
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sil_procs import default_exe, processes  # noqa: E402

HARD = 20.0  # s: no process of a trial may live longer than this past its end
CLOCK = "lockstep"
EXE = None


def pids_mentioning(needle):
    return [(pid, " ".join(argv)) for pid, argv in processes(needle)]


def files_of(inst):
    prefix = f"eo_{inst}."
    left = [f for f in os.listdir("/dev/shm") if f.startswith(prefix)]
    root = "/tmp/iceoryx2"
    for d in (root, f"{root}/services", f"{root}/nodes"):
        try:
            left += [f"{d}/{f}" for f in os.listdir(d) if f.startswith(prefix)]
        except OSError:
            pass
    try:
        for n in os.listdir(f"{root}/nodes"):
            p = f"{root}/nodes/{n}"
            if os.path.isdir(p):
                left += [f"{p}/{f}" for f in os.listdir(p) if f.startswith(prefix)]
    except OSError:
        pass
    return left


LIVE = []  # the processes of the running trial, stopped if this script is stopped


def spawn(args, **kw):
    p = subprocess.Popen(args, **kw)
    LIVE.append(p)
    return p


def stop_all(*_):
    for p in LIVE:
        if p.poll() is None:
            p.terminate()
    for p in LIVE:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
    sys.exit(130)


def wait_until(pred, timeout, step=0.005):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return time.monotonic() - t0
        time.sleep(step)
    return None


def reap(procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass


def finish(inst, procs, result):
    """Common end of a trial: nothing of the instance alive, no files left."""
    gone = wait_until(lambda: not pids_mentioning(inst), HARD)
    if gone is None:
        result["failures"].append("hang: processes alive past the bound")
    reap(procs)
    subprocess.run([EXE, "sim", "cleanup", "--instance", inst], capture_output=True)
    left = []
    if wait_until(lambda: not files_of(inst), 5.0) is None:
        left = files_of(inst)
        result["failures"].append(f"files left: {left[:3]}")
    result["ok"] = not result["failures"]
    LIVE.clear()
    return result


def runner_trial(k, sig, rng, table, work):
    inst = f"kt-runner-{os.getpid()}-{k}"
    r = {"kind": "runner", "signal": sig.name, "failures": []}
    p = spawn(
        [EXE, "sim", "run", "--instance", inst, "--clock", CLOCK, "--seconds", "3600",
         "--table", table, "--q0", "0.2,0.1", "--log-every", "1000",
         "--log", os.path.join(work, f"{inst}.csv")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if wait_until(lambda: len(pids_mentioning(inst)) >= 3, 30) is None:
        r["failures"].append("run did not start")
        p.kill()
        return finish(inst, [p], r)
    after = rng.randint(100, 2500)
    time.sleep(after / 1000)
    r["after_ms"] = after
    t0 = time.monotonic()
    p.send_signal(sig)
    dt = wait_until(lambda: not [q for q, _ in pids_mentioning(inst)], HARD)
    if dt is None:
        r["failures"].append("children outlived the runner")
    else:
        r["reaction_ms"] = round(dt * 1000, 1)
    try:
        p.wait(timeout=HARD)
    except subprocess.TimeoutExpired:
        r["failures"].append("runner did not exit")
    if sig == signal.SIGTERM and p.returncode != -signal.SIGTERM:
        r["failures"].append(f"runner status {p.returncode}, not SIGTERM's")
    return finish(inst, [p], r)


def plant_args(inst, clock, secs, log=None, summary=None, every="10"):
    a = [EXE, "sim", "plant", "--instance", inst, "--clock", clock, "--seconds", str(secs),
         "--q0", "0.2,0.1", "--log-every", every,
         "--timeout-ticks", "20" if clock == "realtime" else "2"]
    if log:
        a += ["--log", log]
    if summary:
        a += ["--summary", summary]
    return a


def target_args(inst, table, stay=False):
    a = [EXE, "sim", "target", "--instance", inst, "--clock", CLOCK, "--table", table,
         "--max-idle-s", "60"]
    return a + (["--stay"] if stay else [])


def start_target(inst, table, stay=False):
    t = spawn(target_args(inst, table, stay), stdout=subprocess.PIPE,
              stderr=subprocess.DEVNULL, text=True, bufsize=1)
    line = t.stdout.readline()
    return t, line.strip() == "READY"


def target_trial(k, sig, rng, table, work):
    inst = f"kt-target-{os.getpid()}-{k}"
    r = {"kind": "target", "signal": sig.name, "failures": []}
    log = os.path.join(work, f"{inst}.csv")
    summ = os.path.join(work, f"{inst}.json")
    t1, ready = start_target(inst, table)
    if not ready:
        r["failures"].append("target did not start")
        return finish(inst, [t1], r)
    # Long enough that the plant surely still runs at the strike (a lockstep tick takes
    # ~25 µs in a release build: 300 s simulated last ~8 s).
    secs = 12 if CLOCK == "realtime" else 300
    t_spawn = time.monotonic()
    p = spawn(plant_args(inst, CLOCK, secs, log, summ),
              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    # Strike only once the plant ticks: it opens `<log>.partial` when its run starts.
    if wait_until(lambda: os.path.exists(log + ".partial"), 30) is None:
        r["failures"].append("invalid trial: the plant did not start")
    time.sleep(rng.uniform(0.3, 1.5))
    if p.poll() is not None:
        r["failures"].append("invalid trial: the plant finished before the strike")
    r["strike_s"] = round(time.monotonic() - t_spawn, 3)
    t1.send_signal(sig)
    t1.wait(timeout=HARD)
    r["t1_status"] = t1.returncode
    # Restart only after the plant can have noticed: in lockstep it asks after each of
    # `--timeout-ticks 2` waits of 250 ms whether the target lives, so it times out ~0.5 s
    # after the strike. A target back sooner simply answers the re-sent frame (one held
    # command, no timeout event): a handover, not the fault this trial measures.
    time.sleep(rng.uniform(0.8, 1.6))
    t2, ready = start_target(inst, table)
    if not ready:
        r["failures"].append("restarted target did not start over the dead one's files")
    try:
        p.wait(timeout=60)
        r["plant_wall_s"] = round(time.monotonic() - t_spawn, 3)
    except subprocess.TimeoutExpired:
        r["failures"].append("plant hung")
    if p.returncode != 0:
        r["failures"].append(f"plant failed: {p.stderr.read()[-300:]}")
    try:
        t2.wait(timeout=HARD)
    except subprocess.TimeoutExpired:
        r["failures"].append("restarted target did not exit on shutdown")
    try:
        s = json.load(open(summ))
        ev = s["events"]
        # The kill's timeout names the target Dead (SIGKILL) or Absent (SIGTERM: it closed its
        # node); a timeout of a live target would be a slow one, not this fault.
        to = [e for e in ev if e["what"].startswith("command timeout") and "Alive" not in e["what"]]
        slow = [e for e in ev if e["what"].startswith("command timeout") and "Alive" in e["what"]]
        if slow:
            r["failures"].append(f"a live target timed out: {slow[0]}")
        res = [e for e in ev if e["what"] == "commands resumed"]
        rows = read_log(log)
        if not to and s.get("deadline_misses", 0) > 0 and res == []:
            r["failures"].append("invalid trial: the target was back before the plant's "
                                 f"timeout ({s['deadline_misses']} held command(s), no timeout)")
        elif not to:
            r["failures"].append("plant never noticed")
        else:
            k_to = to[0]["tick"]
            r["tick"] = k_to
            r["reaction_ticks"] = int(to[0]["what"].split("after ")[1].split(" ")[0])
            r["noticed_as"] = to[0]["what"].split("(target ")[-1].split(",")[0].rstrip(")")
        if to and not res:
            r["failures"].append("restarted target did not take over")
        if r["failures"]:
            r["events"] = ev[:6]
            r["plant_ticks"] = s.get("ticks")
        else:
            k_res = res[0]["tick"]
            track = [row["tick"] for row in rows if row["tick"] >= k_res and row["mode"] == 2]
            if not track:
                r["failures"].append("no re-acquisition (never Track after the restart)")
            else:
                r["reacquire_ticks"] = track[0] - k_res
    except (OSError, ValueError, KeyError) as e:
        r["failures"].append(f"no summary: {e}")
    for f in (log, summ):
        if os.path.exists(f):
            os.remove(f)
    return finish(inst, [t1, t2, p], r)


def read_log(path):
    rows = []
    with open(path) as f:
        head = f.readline().strip().split(",")
        i_lat, i_mode = head.index("latency_us"), head.index("mode")
        for line in f:
            v = line.strip().split(",")
            rows.append({"tick": round(float(v[0]) * 1000), "latency": float(v[i_lat]),
                         "mode": int(v[i_mode])})
    return rows


def plant_trial(k, sig, rng, table, work):
    inst = f"kt-plant-{os.getpid()}-{k}"
    r = {"kind": "plant", "signal": sig.name, "failures": []}
    t, ready = start_target(inst, table, stay=True)
    if not ready:
        r["failures"].append("target did not start")
        return finish(inst, [t], r)
    log1 = os.path.join(work, f"{inst}-1.csv")
    p1 = spawn(plant_args(inst, CLOCK, 3600, log1, every="1000"), stdout=subprocess.DEVNULL,
               stderr=subprocess.DEVNULL)
    if wait_until(lambda: os.path.exists(log1 + ".partial"), 30) is None:
        r["failures"].append("invalid trial: the plant did not start")
    time.sleep(rng.uniform(0.3, 2.5))
    early = drain(t)
    if any('"Safe"' in l for l in early):
        r["failures"].append(f"Safe before the kill: {early}")
    t0 = time.monotonic()
    p1.send_signal(sig)
    safe = None
    while time.monotonic() - t0 < HARD:
        line = t.stdout.readline()
        if not line:
            break
        if '"Safe"' in line:
            safe = time.monotonic() - t0
            r["tick"] = json.loads(line)["tick"]
            break
    if safe is None:
        r["failures"].append("target never noticed (no Safe)")
    else:
        r["reaction_ms"] = round(safe * 1000, 1)
    p1.wait(timeout=HARD)
    log = os.path.join(work, f"{inst}.csv")
    p2 = subprocess.run(plant_args(inst, "lockstep", 1, log, every="full"), capture_output=True, text=True,
                        timeout=120)
    if p2.returncode != 0:
        r["failures"].append(f"restarted plant failed: {p2.stderr[-300:]}")
    else:
        rows = read_log(log)
        answered = sum(1 for row in rows if row["latency"] == row["latency"])
        if answered != len(rows) or len(rows) != 1000:
            r["failures"].append(f"restarted plant: {answered} of {len(rows)} ticks answered")
        os.remove(log)
    t.send_signal(signal.SIGTERM)
    try:
        t.wait(timeout=HARD)
    except subprocess.TimeoutExpired:
        r["failures"].append("target did not stop on SIGTERM")
    return finish(inst, [t, p1], r)


def drain(proc):
    """The stdout lines a process has printed so far (without blocking)."""
    import select
    out = []
    while select.select([proc.stdout], [], [], 0)[0]:
        line = proc.stdout.readline()
        if not line:
            break
        out.append(line.strip())
    return out


def make_table(work):
    path = os.path.join(work, "orbit.eorb")
    subprocess.run([EXE, "orbit", "brake", "--energy", "2", "--out", path], check=True,
                   capture_output=True)
    return path


def stats(v):
    if not v:
        return None
    v = sorted(v)
    return {"n": len(v), "min": v[0], "median": statistics.median(v), "max": v[-1]}


def main():
    global EXE, CLOCK
    ap = argparse.ArgumentParser()
    ap.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    ap.add_argument("--trials", type=int, default=120)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--exe", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--kinds", default="runner,target,plant",
                    help="comma-separated subset of runner,target,plant")
    a = ap.parse_args()
    EXE = a.exe or default_exe()
    CLOCK = a.clock
    signal.signal(signal.SIGTERM, stop_all)
    signal.signal(signal.SIGINT, stop_all)
    rng = random.Random(a.seed)
    every = {"runner": runner_trial, "target": target_trial, "plant": plant_trial}
    kinds = [every[k] for k in a.kinds.split(",")]
    sigs = [signal.SIGKILL, signal.SIGTERM]
    results = []
    with tempfile.TemporaryDirectory(prefix="eo-kill-") as work:
        table = make_table(work)
        for k in range(a.trials):
            kind = kinds[k % len(kinds)]
            sig = sigs[(k // len(kinds)) % 2]
            r = kind(k, sig, rng, table, work)
            results.append(r)
            mark = "ok  " if r["ok"] else "FAIL"
            detail = {x: r[x] for x in ("after_ms", "tick", "reaction_ms", "reaction_ticks",
                                         "reacquire_ticks", "noticed_as") if x in r}
            print(f"{mark} {k:3d} {r['kind']:<6} {r['signal']:<7} {detail} {r['failures']}",
                  flush=True)
            if not r["ok"] and "events" in r:
                print(f"         events {r['events']}, plant ticks {r.get('plant_ticks')}, "
                  f"strike at {r.get('strike_s')} s (target status {r.get('t1_status')}), "
                  f"plant done at {r.get('plant_wall_s')} s", flush=True)
    summary = {"exe": EXE, "clock": CLOCK, "trials": len(results),
               "failures": sum(1 for r in results if not r["ok"])}
    for kind in ("runner", "target", "plant"):
        for sig in ("SIGKILL", "SIGTERM"):
            rs = [r for r in results if r["kind"] == kind and r["signal"] == sig]
            key = f"{kind}/{sig}"
            summary[key] = {
                "trials": len(rs),
                "failures": sum(1 for r in rs if not r["ok"]),
                "reaction_ms": stats([r["reaction_ms"] for r in rs if "reaction_ms" in r]),
                "reaction_ticks": stats([r["reaction_ticks"] for r in rs if "reaction_ticks" in r]),
                "reacquire_ticks": stats([r["reacquire_ticks"] for r in rs if "reacquire_ticks" in r]),
            }
    print(json.dumps(summary, indent=2))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"summary": summary, "trials": results}, f, indent=2)
    sys.exit(1 if summary["failures"] else 0)


if __name__ == "__main__":
    main()
