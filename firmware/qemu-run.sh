#!/usr/bin/env bash
# Runs a firmware ELF in QEMU: `qemu-run.sh <elf>` (the cargo runner; the host tests use it too).
# The machine is the board table's (boards.toml) for the board whose name or target triple is in
# the path, or $CRAWLER_QEMU_MACHINE. Semihosting carries the self-test's output and exit status.
# -icount shift=0: virtual time advances 1 ns per instruction, so board timers count
# instructions (see src/measure.rs). The UART goes to $CRAWLER_QEMU_SERIAL (any QEMU -serial
# spec: null, stdio, unix:/tmp/uart.sock,server=on,wait=on, tcp::4444,server=on), default null.
set -euo pipefail
elf=$1
shift
machine=${CRAWLER_QEMU_MACHINE:-}
if [ -z "$machine" ]; then
    # The board table (boards.toml): the row whose name or target is in the ELF's path.
    machine=$(python3 -c 'import sys, tomllib
rows = tomllib.load(open(sys.argv[1], "rb"))
print(next((row["qemu_machine"] for name, row in rows.items() if name in sys.argv[2] or row["target"] in sys.argv[2]), ""))' \
        "$(dirname "$0")/boards.toml" "$elf")
    [ -n "$machine" ] || { echo "qemu-run.sh: cannot tell the board of $elf; set CRAWLER_QEMU_MACHINE" >&2; exit 2; }
fi
exec qemu-system-arm -machine "$machine" -display none -monitor none \
    -serial "${CRAWLER_QEMU_SERIAL:-null}" \
    -semihosting-config enable=on,target=native -icount shift=0 \
    -kernel "$elf" "$@"
