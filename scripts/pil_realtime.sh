#!/usr/bin/env bash
# Real-time processor in the loop on the emulated board, measured (BENCHMARKS.md, "Real-time PIL"):
# the plant paced at the control rate on the wall clock against the image self-timed on its SysTick.
# Wall-clock figures: run on a quiet machine. Usage: scripts/pil_realtime.sh [SECONDS] [RATES...]
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-20}; shift || true
rates=${*:-1000 2000 5000}
(cd firmware/target-mps2 && cargo build --release -q)
cargo build --release -q -p eigenorbit-host --bin eigenorbit
for r in $rates; do
  for rt in "" "--no-realtime"; do
    echo "== rate $r Hz, $secs s ${rt:-(realtime)}, load $(cut -d' ' -f1 /proc/loadavg)"
    ./target/release/eigenorbit timing --target qemu-rt --rate "$r" --seconds "$secs" --allow-overruns $rt || true
  done
done
