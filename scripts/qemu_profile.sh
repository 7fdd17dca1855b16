#!/usr/bin/env bash
# Instruction profile of the target image on the emulated board (a poor man's callgrind for
# Thumb-2): runs an `eigenorbit` command whose emulator logs every translated block and every
# block executed (`qemu-system-arm -d in_asm,exec,nochain`, through a shim first on PATH), then
# sums executed instructions per source function and line of the image (scripts/qemu_profile.py,
# inlined frames resolved by llvm-symbolizer) between the first and the last controller step.
# Usage: scripts/qemu_profile.sh [TICKS] [-- PROFILE ARGS]   (default: 1000 tracking ticks,
# `eigenorbit timing --target qemu --seconds 1`, no switch, no restart, no Safe).
# Needs: qemu-system-arm, llvm-symbolizer, llvm-cxxfilt, python3, the image and the host built.
# The log is ~1.5 GB for 1000 ticks (the boot's stack paint and calibration loop dominate); it
# is removed afterwards.
set -euo pipefail
cd "$(dirname "$0")/.."
ticks="${1:-1000}"
shift || true
[ "${1:-}" = -- ] && shift
exe=target/release/eigenorbit
image="${EIGENORBIT_TARGET_IMAGE:-firmware/target-mps2/target/thumbv7em-none-eabihf/release/eigenorbit-target-mps2}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
real="$(command -v qemu-system-arm)"
cat >"$work/qemu-system-arm" <<SHIM
#!/bin/sh
exec "$real" -d in_asm,exec,nochain -D "$work/exec.log" "\$@"
SHIM
chmod +x "$work/qemu-system-arm"
secs="$(python3 -c "print($ticks / 1000)")"
# Block logging slows the emulator by orders of magnitude (and more on a loaded machine): the
# board did not boot within the host's default 5 s answer timeout. EIGENORBIT_PROFILE_TIMEOUT
# (seconds, default 600) is the wait for each answer of the board instead.
PATH="$work:$PATH" "$exe" timing --target qemu --rate 1000 --seconds "$secs" --switch-every 0 \
    --reacquire-every 0 --safe-from 0 --allow-overruns \
    --answer-timeout "${EIGENORBIT_PROFILE_TIMEOUT:-600}" | grep -E '^(kind|tracking)'
python3 scripts/qemu_profile.py "$work/exec.log" "$image" --ticks "$ticks" "$@"
