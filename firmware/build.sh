#!/usr/bin/env bash
# Builds firmware images: `./build.sh <board> <precision>` or `./build.sh all` (every board and
# precision of the board table, boards.toml).
# Images build in target/build/ (board and precision are cargo features, so every image keeps its
# own artifacts there); each image's `selftest` and `link` ELFs are copied to
# target/images/<board>-<precision>/.
# The toolchain route (rustup target, else Debian rustc-web building core) is scripts/cross-cargo's.
# Weights: $CRAWLER_WEIGHTS, else host-trainer/policies/default[-int8].postcard, else a generated
# test network; golden: $CRAWLER_GOLDEN, else synthetic. The build prints which it used.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
# The files are named relative to where the caller stands, not to firmware/ where cargo runs.
for file in CRAWLER_WEIGHTS CRAWLER_GOLDEN; do
    if [ -n "${!file:-}" ]; then
        [ -f "${!file}" ] || { echo "build.sh: $file=${!file}: no such file" >&2; exit 2; }
        export "$file=$(realpath "${!file}")"
    fi
done
cd "$here"

# The board table (boards.toml), one line per row: name, target, precisions (comma-separated).
board_rows() {
    python3 -c 'import signal, sys, tomllib
signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # target_of stops reading at its row
for name, row in tomllib.load(open(sys.argv[1], "rb")).items():
    print(name, row["target"], ",".join(row["precisions"]))' "$here/boards.toml"
}

target_of() {
    local name target precisions
    while read -r name target precisions; do
        [ "$name" = "$1" ] && { echo "$target"; return; }
    done < <(board_rows)
    echo "build.sh: unknown board '$1' (boards.toml has: $(board_rows | cut -d' ' -f1 | tr '\n' ' '))" >&2
    exit 2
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
        board_rows | while read -r name target precisions; do
            for precision in ${precisions//,/ }; do build_one "$name" "$precision"; done
        done
        ;;
    "")
        echo "usage: $0 <board> <int8|f32> | $0 all (boards: firmware/boards.toml)" >&2
        exit 2
        ;;
    *) build_one "$1" "${2:-int8}" ;;
esac
