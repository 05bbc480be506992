#!/usr/bin/env bash
# Host-in-the-loop: the simulator against the policy (in process, or the firmware in
# QEMU over its serial link), can-bridge, vcan0 and simulated drives. Lockstep runs must equal
# eval's episodes; a full D3 episode through the firmware chain must reach the goal (needs the
# shipped policy); killing the runner must stop the tracks within 200 ms simulated. All of it in
# one vcan VM boot (scripts/vcan/run-with-vcan.sh). Figures: target/reports/hil.json.
set -euo pipefail
cd "$(dirname "$0")/../.."
repo=$PWD
scripts/need apt qemu-system-x86 qemu-system-arm busybox-static cpio iproute2 file
# The firmware runner needs link images embedding the weights the tests use (the shipped policy,
# else the generated test network): cargo rebuilds them only if the weights changed.
firmware/build.sh stm32f405 int8
firmware/build.sh stm32f405 f32

# Build the test binary on the host; it runs unchanged inside the VM (/ is shared read-only).
test_binary=$(scripts/test-binary e2e-tests hil)
mkdir -p target/reports
rm -f target/reports/hil.json
VCAN_RW_DIRS="$repo/target/reports" scripts/vcan/run-with-vcan.sh \
    "$test_binary" --include-ignored --test-threads=1 --nocapture --color never
cat target/reports/hil.json
