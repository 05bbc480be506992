#!/usr/bin/env bash
# Builds firmware images: `./build.sh <board> <precision>` or `./build.sh all`.
#   boards: stm32f405 (f32, int8), nrf51822 (int8 only)
# Images build in target/build/ (board and precision are cargo features, so every image keeps its
# own artifacts there); each image's `selftest` and `link` ELFs are copied to
# target/images/<board>-<precision>/.
# The toolchain route (rustup target, else Debian rustc-web building core) is scripts/cross-cargo's.
# Weights: $CRAWLER_WEIGHTS, else host-trainer/policies/default[-int8].postcard, else a generated
# test network; golden: $CRAWLER_GOLDEN, else synthetic. The build prints which it used.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
cd "$here"

target_of() {
    case $1 in
        stm32f405) echo thumbv7em-none-eabihf ;;
        nrf51822) echo thumbv6m-none-eabi ;;
        *) echo "build.sh: unknown board '$1' (stm32f405 or nrf51822)" >&2; exit 2 ;;
    esac
}

build_one() {
    local board=$1 precision=$2 target
    target=$(target_of "$board")
    local images="$here/target/images/$board-$precision"
    local build="$here/target/build"
    "$here/../scripts/cross-cargo" "$target" build --release --features "$board,$precision" --bins --target-dir "$build"
    mkdir -p "$images"
    cp "$build/$target/release/selftest" "$build/$target/release/link" "$images/"
    echo "built $images/{selftest,link}"
}

case "${1:-}" in
    all)
        build_one stm32f405 int8
        build_one stm32f405 f32
        build_one nrf51822 int8
        ;;
    "")
        echo "usage: $0 <stm32f405|nrf51822> <int8|f32> | $0 all" >&2
        exit 2
        ;;
    *) build_one "$1" "${2:-int8}" ;;
esac
