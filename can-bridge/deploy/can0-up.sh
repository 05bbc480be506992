#!/bin/sh
# Brings up a real CAN interface for the bridge: bitrate, automatic bus-off restart, up.
#   can0-up.sh [IFACE] [BITRATE]        defaults: can0 500000
# restart-ms 100: after bus-off the controller rejoins the bus by itself after 100 ms (the
# drives have stopped meanwhile: their drive timeout is shorter than a bus-off episode).
# Idempotent: an interface already up at this bitrate is left as it is.
set -eu
iface=${1:-can0}
bitrate=${2:-500000}
case "$bitrate" in *[!0-9]*|'') echo "can0-up.sh: bitrate '$bitrate' is not a number of bit/s" >&2; exit 2 ;; esac
if ! ip link show "$iface" >/dev/null 2>&1; then
    echo "can0-up.sh: no interface $iface (is the CAN adapter plugged in and its driver loaded?)" >&2
    exit 1
fi
if ip -details link show "$iface" | grep -q "bitrate $bitrate " && ip link show "$iface" | grep -q "state UP\|,UP"; then
    exit 0
fi
ip link set "$iface" down
ip link set "$iface" type can bitrate "$bitrate" restart-ms 100
ip link set "$iface" txqueuelen 128
ip link set "$iface" up
ip -details link show "$iface"
