#!/usr/bin/env bash
# policy-core and state-estimator: unit and property tests (and the report writer's), no_std cross builds for both Cortex-M cores, a short fuzz run.
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo test --release -p policy-core --features std
cargo test --release -p state-estimator
# The one writer of target/reports/*.json, which every later part uses.
cargo test --release -p reports
# The plain no_std build (no alloc) must compile for both cores: no std can creep in.
for target in thumbv7em-none-eabihf thumbv6m-none-eabi; do
    CARGO_TARGET_DIR=target/thumb scripts/cross-cargo "$target" build --release -p policy-core
    CARGO_TARGET_DIR=target/thumb scripts/cross-cargo "$target" build --release -p state-estimator
done
scripts/need cargo cargo-fuzz
# cargo-fuzz needs nightly flags (sanitizers); the stable toolchain accepts them with RUSTC_BOOTSTRAP.
seconds=${FUZZ_SECONDS:-15}
log=target/reports/fuzz-weights-decoder.log
(cd policy-core && RUSTC_BOOTSTRAP=1 cargo fuzz run weights_decoder -- -max_total_time="$seconds") >"$log" 2>&1 || {
    tail -40 "$log"
    echo "weights decoder fuzzing found a crash (log: $log)" >&2
    exit 1
}
runs=$(sed -n 's/^Done \([0-9]*\) runs.*/\1/p' "$log")
printf '{"target":"weights_decoder","seconds":%s,"runs":%s,"crashes":0}\n' "$seconds" "$runs" >target/reports/fuzz-weights-decoder.json
cat target/reports/fuzz-weights-decoder.json
