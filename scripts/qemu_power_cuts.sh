#!/usr/bin/env bash
# Power cuts on the emulated board: flashes a 1024-sample table over the board's UART and kills
# the emulator at every point of the update (after each answered request, and with each request
# sent but its answer not awaited), restarts it on the same NOR file, and checks that it boots
# the old or the new table, never none and never a mix. Prints the tally.
#
# Needs qemu-system-arm and the thumbv7em-none-eabihf target; builds the image first.
# Usage: scripts/qemu_power_cuts.sh
set -euo pipefail
cd "$(dirname "$0")/.."
(cd firmware/target-mps2 && cargo build --release --quiet)
EIGENORBIT_POWER_CUTS=all cargo test --quiet -p eigenorbit-host --test qemu \
    power_cuts_during_a_uart_flash -- --nocapture 2>&1 | grep -E "power cuts:|SKIPPED|test result|panicked"
