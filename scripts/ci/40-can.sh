#!/usr/bin/env bash
# can-bridge: unit and property tests, the no_std build for Cortex-M, the vcan suite with
# independent peers (candump, cantools, python-canopen, python-can ODrive) and the 1 kHz bench in
# one VM boot (scripts/vcan/run-with-vcan.sh), and a short fuzz run of the frame decoders.
# Figures: target/reports/can-bridge.json.
set -euo pipefail
cd "$(dirname "$0")/../.."
repo=$PWD
scripts/need apt qemu-system-x86 busybox-static cpio can-utils iproute2 file systemd
scripts/need pip python-can cantools canopen

cargo test --release -p can-bridge
# The frame layer without default features is no_std: it must build for a Cortex-M4F.
CARGO_TARGET_DIR=target/thumb scripts/cross-cargo thumbv7em-none-eabihf build --release -p can-bridge --no-default-features
# aarch64 Linux (a Raspberry Pi or Jetson on the robot): the bridge binary, and its unit
# and property tests (frame layouts, protocol state machines, config) run under qemu-aarch64.
mkdir -p target/reports
aarch64_log=target/reports/can-bridge-aarch64.log
CARGO_TARGET_DIR=target/cross scripts/cross-cargo aarch64-unknown-linux-gnu test --release -p can-bridge --lib --test protocols 2>&1 | tee "$aarch64_log"
CARGO_TARGET_DIR=target/cross scripts/cross-cargo aarch64-unknown-linux-gnu build --release -p can-bridge --bin can-bridge
aarch64_bridge=target/cross/aarch64-unknown-linux-gnu/release/can-bridge
file "$aarch64_bridge" | grep -q "ARM aarch64" || { echo "40-can: $aarch64_bridge is not an aarch64 binary" >&2; exit 1; }
aarch64_version=$(qemu-aarch64 -L /usr/aarch64-linux-gnu "$aarch64_bridge" --version)
aarch64_tests=$(sed -n 's/^test result: ok\. \([0-9]*\) passed.*/\1/p' "$aarch64_log" | awk '{n += $1} END {print n + 0}')

# Build the vcan test binary on the host; it runs unchanged inside the VM (/ is shared read-only).
test_binary=$(scripts/test-binary can-bridge vcan)
bridge_binary=$(dirname "$(dirname "$test_binary")")/can-bridge
[ -x "$bridge_binary" ] || { echo "40-can: bridge binary $bridge_binary missing" >&2; exit 1; }
# Installable on the robot: `cargo install` outside the repository, a copied config,
# and the systemd unit checked by systemd itself with the installed paths.
install_root=/var/tmp/crawler-can-bridge-install
rm -rf "$install_root"
cargo install --quiet --locked --path can-bridge --root "$install_root" --target-dir target
mkdir -p "$install_root/etc"
sed '/^udp_listen/d' can-bridge/config/native.toml >"$install_root/etc/native.toml"
sed -e "s|/usr/local/bin/can-bridge|$install_root/bin/can-bridge|" \
    -e "s|/usr/local/bin/can0-up.sh|$repo/can-bridge/deploy/can0-up.sh|" \
    can-bridge/deploy/can-bridge.service >"$install_root/can-bridge.service"
unit_problems=$(systemd-analyze verify "$install_root/can-bridge.service" 2>&1 || true)
[ -z "$unit_problems" ] || { echo "40-can: can-bridge.service: $unit_problems" >&2; exit 1; }

mkdir -p target/reports
rm -f target/reports/can-bridge.json
VCAN_RW_DIRS="$repo/target/reports" scripts/vcan/run-with-vcan.sh bash -c '
    set -e
    # The VM has a baseline x86-64 CPU: every binary below runs without AVX2.
    if grep -qw avx2 /proc/cpuinfo; then echo "40-can: the VM CPU has AVX2; the no-AVX2 check needs VCAN_VM_CPU=qemu64" >&2; exit 1; fi
    "$1" --include-ignored --test-threads=1 --color never
    "$2" bench --iface vcan0 --rate-hz 1000 --seconds 5 --report
    # The installed bridge, run from its own directory: right 1 rad/s, left 1 rad/s (sign -1).
    cd "$3"
    candump -L vcan0 >/tmp/installed.candump & dump=$!
    sleep 1
    status=0
    # A fresh "1 1" every 50 ms for 1 s, so the 100 ms watchdog never fires (180 run frames measured).
    (for _ in $(seq 20); do echo "1 1"; sleep 0.05; done; sleep 1) |
        timeout -s TERM 5 bin/can-bridge run --config etc/native.toml 2>/tmp/installed.err || status=$?
    kill -INT $dump; wait $dump || true
    run_frames=$(grep -c " 100#E80318FC00" /tmp/installed.candump || true)
    if [ "$status" != 124 ] || [ "$run_frames" -lt 10 ]; then
        cat /tmp/installed.err >&2
        echo "40-can: the installed can-bridge (status $status) sent $run_frames run frames" >&2
        exit 1
    fi
    printf "{\"install_root\": \"%s\", \"run_frames_on_bus\": %s, \"cpu\": \"%s\", \"cpu_has_avx2\": false}\n" "$3" "$run_frames" "$(sed -n "s/^model name[[:space:]]*: //p" /proc/cpuinfo | head -1)" >"$4/can-bridge-installed.json"
' vcan-suite "$test_binary" "$bridge_binary" "$install_root" "$repo/target/reports"

scripts/need cargo cargo-fuzz
seconds=${FUZZ_SECONDS:-15}
fuzz_report="["
for target in decode_frames protocol_state_machines; do
    log=target/reports/fuzz-can-bridge-$target.log
    (cd can-bridge && RUSTC_BOOTSTRAP=1 cargo fuzz run "$target" -- -max_total_time="$seconds") >"$log" 2>&1 || {
        tail -40 "$log"
        echo "can-bridge fuzz target $target found a crash (log: $log)" >&2
        exit 1
    }
    runs=$(sed -n 's/^Done \([0-9]*\) runs.*/\1/p' "$log")
    fuzz_report+="{\"target\":\"$target\",\"seconds\":$seconds,\"runs\":$runs,\"crashes\":0},"
done
python3 - "${fuzz_report%,}]" "$aarch64_tests" "$aarch64_version" <<'PY'
import json, sys
path = "target/reports/can-bridge.json"
report = json.load(open(path))
report["fuzz"] = json.loads(sys.argv[1])
installed = "target/reports/can-bridge-installed.json"
report["installed"] = json.load(open(installed))
report["aarch64"] = {"target": "aarch64-unknown-linux-gnu", "unit_tests_passed_under_qemu_aarch64": int(sys.argv[2]), "binary_version": sys.argv[3]}
json.dump(report, open(path, "w"), indent=2)
print(json.dumps(report, indent=2))
PY
