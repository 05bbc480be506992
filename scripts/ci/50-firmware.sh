#!/usr/bin/env bash
# Firmware: builds the STM32F405 (int8, f32) and nRF51822 (int8) images, runs their
# self-tests (golden actions and Q-values against the host's, SMLAD kernel against the portable
# one) and the serial-link bad-frame tests in QEMU. Figures: target/reports/firmware.json.
set -euo pipefail
cd "$(dirname "$0")/../.."
scripts/need apt qemu-system-arm
# Without rustup's Cortex-M targets (no internet for rustup here), scripts/cross-cargo installs
# Debian's rustc-web to build core from its library source.
firmware/build.sh all
cargo test --release -p firmware-host -- --test-threads 2
cat target/reports/firmware.json
