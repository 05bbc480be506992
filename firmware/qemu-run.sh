#!/usr/bin/env bash
# Runs a firmware ELF in QEMU: `qemu-run.sh <elf>` (the cargo runner; the host tests use it too).
# The machine follows from the path (the target triple or the image folder's board name), or
# from $CRAWLER_QEMU_MACHINE. Semihosting carries the self-test's output and exit status.
# -icount shift=0: virtual time advances 1 ns per instruction, so board timers count
# instructions (see src/measure.rs). The UART goes to $CRAWLER_QEMU_SERIAL (any QEMU -serial
# spec: null, stdio, unix:/tmp/uart.sock,server=on,wait=on, tcp::4444,server=on), default null.
set -euo pipefail
elf=$1
shift
machine=${CRAWLER_QEMU_MACHINE:-}
if [ -z "$machine" ]; then
    case "$elf" in
        *thumbv6m-none-eabi*|*nrf51822*) machine=microbit ;;
        *thumbv7em-none-eabihf*|*stm32f405*) machine=netduinoplus2 ;;
        *) echo "qemu-run.sh: cannot tell the board of $elf; set CRAWLER_QEMU_MACHINE" >&2; exit 2 ;;
    esac
fi
exec qemu-system-arm -machine "$machine" -display none -monitor none \
    -serial "${CRAWLER_QEMU_SERIAL:-null}" \
    -semihosting-config enable=on,target=native -icount shift=0 \
    -kernel "$elf" "$@"
