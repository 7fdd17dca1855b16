#!/usr/bin/env bash
# Real-time SIL benchmark: 60 s at 1 kHz, plant and target as two processes, block waits.
# Prints deadline misses and command latency p50/p99/p99.9/max (from the plant's summary).
# Usage: scripts/realtime.sh [SECONDS] [WAIT]   (needs: cargo build --release -p eigenorbit-host)
# RT_PRIO=N (default 50) runs both processes SCHED_FIFO at priority N via chrt when permitted
# (root); RT_PRIO=0 runs them at normal priority. The summary says which.
# PIN=1 starts the plant on CPU 0 and the target on CPU 1 (taskset) as two commands instead of
# `sim run`, so each has a core of its own.
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-60}"
wait="${2:-block}"
exe=target/release/eigenorbit
[ -x "$exe" ] || cargo build --release -p eigenorbit-host
out="$(mktemp -d)"
prio="${RT_PRIO:-50}"
launch=()
if [ "$prio" != 0 ] && chrt -f "$prio" true 2>/dev/null; then
    launch=(chrt -f "$prio")
    echo "scheduling: SCHED_FIFO priority $prio (both processes inherit it)"
else
    echo "scheduling: normal (SCHED_OTHER)"
fi
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
if [ "${PIN:-0}" = 1 ]; then
    echo "pinning: plant on CPU 0, target on CPU 1"
    inst="rt-pin-$$"
    taskset -c 1 "${launch[@]}" "$exe" sim target --instance "$inst" --clock realtime \
        --wait "$wait" --max-idle-s 30 >"$out/target.out" 2>&1 &
    tpid=$!
    sleep 0.5
    taskset -c 0 "${launch[@]}" "$exe" sim plant --instance "$inst" --clock realtime \
        --wait "$wait" --seconds "$secs" --q0 1.0,-0.5 --log "$out/rt.csv" \
        --summary "$out/plant.json" >/dev/null
    wait "$tpid" || true
    python3 -c 'import json,sys; json.dump({"plant": json.load(open(sys.argv[1]))}, open(sys.argv[2], "w"))' \
        "$out/plant.json" "$out/rt.json"
else
    "${launch[@]}" "$exe" sim run --clock realtime --wait "$wait" --seconds "$secs" --q0 1.0,-0.5 \
        --log "$out/rt.csv" --summary "$out/rt.json" --json >/dev/null
fi
python3 - "$out/rt.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))["plant"]
l, j = s["latency_us"], s["publish_jitter_us"]
print(f"realtime {s['sim_seconds']:.0f} s at 1 kHz, wait {s['wait']}: ticks {s['ticks']}, "
      f"deadline misses {s['deadline_misses']}, late {s['late_commands']}")
print(f"command latency us: p50 {l['p50']:.1f}  p99 {l['p99']:.1f}  p99.9 {l['p999']:.1f}  max {l['max']:.1f}")
print(f"frame publish jitter us: p50 {j['p50']:.1f}  p99 {j['p99']:.1f}  p99.9 {j['p999']:.1f}  max {j['max']:.1f}")
PY
rm -rf "$out"
