#!/usr/bin/env bash
# Runs every cargo-fuzz target under fuzz/ for SECONDS each (default 300) and prints, per
# target, the executions and the findings (crash/panic artifacts). Exits 1 if anything was
# found. Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`).
#
#   scripts/fuzz.sh [SECONDS]        JOBS=2 scripts/fuzz.sh 300   (two targets at a time)
#   TARGETS=model_file scripts/fuzz.sh 330                       (some targets only)
#
# Built without a sanitizer (`-s none`: the code under test is safe Rust, where ASan finds
# nothing a panic would not) and with debug assertions and overflow checks (`-a`), so an
# arithmetic overflow on hostile input is a finding too. Corpora stay in fuzz/corpus/<target>
# (not committed), so later runs start where earlier ones stopped; logs go to fuzz/logs/.
set -euo pipefail
secs=${1:-300}
jobs=${JOBS:-1}
cd "$(dirname "$0")/../fuzz"
read -r -a targets <<<"${TARGETS:-table_decode flash_protocol controller_frames cobs_frames model_file}"
cargo +nightly fuzz build -s none -a >/dev/null
mkdir -p logs
run_one() {
    local t=$1
    mkdir -p "corpus/$t" "artifacts/$t"
    cargo +nightly fuzz run -s none -a "$t" "corpus/$t" -- \
        -max_total_time="$secs" -print_final_stats=1 -artifact_prefix="artifacts/$t/" \
        >"logs/$t.log" 2>&1 || true
}
pids=()
for t in "${targets[@]}"; do
    run_one "$t" &
    pids+=($!)
    if ((${#pids[@]} >= jobs)); then
        wait "${pids[0]}"
        pids=("${pids[@]:1}")
    fi
done
wait
found=0
printf '%-18s %14s %9s %s\n' target executions seconds findings
for t in "${targets[@]}"; do
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "logs/$t.log" | grep -o '[0-9]*$' || echo '?')
    took=$(grep -o 'Done [0-9]* runs in [0-9]* second' "logs/$t.log" | grep -o '[0-9]* second' | grep -o '[0-9]*' || echo "$secs")
    n=$(find "artifacts/$t" -type f | wc -l)
    if grep -q 'panicked at\|deadly signal\|ERROR: libFuzzer' "logs/$t.log" || ((n > 0)); then
        found=1
    fi
    printf '%-18s %14s %9s %s\n' "$t" "$execs" "$took" "$n"
done
exit "$found"
