#!/usr/bin/env python3
"""ODrive axes speaking CANSimple (python-can), written from the public protocol, independent of
can-bridge: id = node_id << 5 | cmd; Set_Axis_State (0x07), Set_Controller_Mode (0x0B),
Set_Input_Vel (0x0D, f32 rev/s + f32 torque ff), Heartbeat (0x01) and Get_Encoder_Estimates
(0x09) sent periodically, Estop (0x02) and Clear_Errors (0x18). With --watchdog-timeout-ms
(the drive-side `axis.config.enable_watchdog = True`, `axis.config.watchdog_timeout`), any
message to an axis feeds its watchdog and a starved axis in closed loop disarms with
WATCHDOG_TIMER_EXPIRED. SIGUSR1 faults the first node (MOTOR_FAILED). An axis with an error
refuses closed loop until Clear_Errors. Prints one JSON object per event; ends on SIGTERM/SIGINT
or --seconds.
"""
import argparse
import json
import struct
import sys
import threading
import time

import can

import peer_signals

HEARTBEAT, ESTOP, SET_AXIS_STATE, ENCODER_ESTIMATES = 0x01, 0x02, 0x07, 0x09
SET_CONTROLLER_MODE, SET_INPUT_VEL, CLEAR_ERRORS = 0x0B, 0x0D, 0x18
IDLE, CLOSED_LOOP = 1, 8
# ODrive 0.5 AxisError bits.
MOTOR_FAILED, WATCHDOG_TIMER_EXPIRED, ESTOP_REQUESTED = 0x40, 0x800, 0x4000


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iface", default="vcan0")
    parser.add_argument("--nodes", type=int, nargs="+", required=True)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--feedback-period-ms", type=float, default=20.0)
    parser.add_argument("--watchdog-timeout-ms", type=float, default=0.0, help="0: watchdog disabled (the ODrive default)")
    args = parser.parse_args()
    started = time.monotonic()

    def emit(**fields):
        fields["t"] = round(time.monotonic() - started, 6)
        print(json.dumps(fields), flush=True)

    signalled = peer_signals.install_flags()
    bus = can.Bus(interface="socketcan", channel=args.iface)
    # Watchdog times are the kernel's receive times (epoch seconds) of the frames that fed it.
    now = time.time()
    axes = {node: {"state": IDLE, "control_mode": 0, "vel": 0.0, "pos": 0.0, "error": 0, "fed": now} for node in args.nodes}
    lock = threading.Lock()

    def disarm(node, axis, error, event):
        changed = axis["error"] & error != error or axis["state"] != IDLE
        axis["error"] |= error
        axis["state"] = IDLE
        if changed:
            emit(event=event, node=node, axis_error=axis["error"])

    def report(node, axis, period):
        following = axis["state"] == CLOSED_LOOP and axis["control_mode"] == 2
        vel = axis["vel"] if following else 0.0
        axis["pos"] += vel * period
        beat = struct.pack("<IBBBx", axis["error"], axis["state"], 0, 1)
        bus.send(can.Message(arbitration_id=node << 5 | HEARTBEAT, data=beat, is_extended_id=False))
        est = struct.pack("<ff", axis["pos"], vel)
        bus.send(can.Message(arbitration_id=node << 5 | ENCODER_ESTIMATES, data=est, is_extended_id=False))

    def feedback():
        """Heartbeat and estimates every period; the watchdogs checked every 5 ms, and an axis
        that disarms by itself reports at once."""
        period = args.feedback_period_ms / 1000.0
        next_report = time.monotonic()
        # Without a watchdog there is nothing to check between reports (and python is slow in a VM).
        tick = 0.005 if args.watchdog_timeout_ms > 0 else period
        while not signalled["stop"]:
            time.sleep(tick)
            with lock:
                if signalled["fault"]:
                    signalled["fault"] = False
                    node = args.nodes[0]
                    disarm(node, axes[node], MOTOR_FAILED, "fault")
                    report(node, axes[node], 0.0)
                timeout_s = args.watchdog_timeout_ms / 1000.0
                for node, axis in axes.items():
                    if timeout_s > 0 and axis["state"] == CLOSED_LOOP and time.time() - axis["fed"] >= timeout_s:
                        disarm(node, axis, WATCHDOG_TIMER_EXPIRED, "watchdog_expired")
                        report(node, axis, 0.0)
                if time.monotonic() >= next_report:
                    next_report += period
                    for node, axis in axes.items():
                        report(node, axis, period)

    threading.Thread(target=feedback, daemon=True).start()
    emit(event="ready")
    deadline = started + args.seconds
    last_vel = {}
    while not signalled["stop"] and time.monotonic() < deadline:
        message = bus.recv(timeout=0.05)
        if message is None or message.is_extended_id:
            continue
        node, cmd = message.arbitration_id >> 5, message.arbitration_id & 0x1F
        if node not in axes:
            continue
        with lock:
            axis = axes[node]
            if cmd in (ESTOP, SET_AXIS_STATE, SET_CONTROLLER_MODE, SET_INPUT_VEL, CLEAR_ERRORS):
                # A backlog is read late: an old frame must not take the feed time back.
                axis["fed"] = max(axis["fed"], message.timestamp)
            if cmd == ESTOP:
                disarm(node, axis, ESTOP_REQUESTED, "estop")
            elif cmd == CLEAR_ERRORS:
                axis["error"] = 0
                emit(event="clear_errors", node=node)
            elif cmd == SET_AXIS_STATE and len(message.data) >= 4:
                (requested,) = struct.unpack_from("<I", message.data)
                # Closed loop needs a clear error (the real axis reports INVALID_STATE instead).
                axis["state"] = requested if requested != CLOSED_LOOP or axis["error"] == 0 else IDLE
                if axis["state"] == CLOSED_LOOP:
                    axis["fed"] = time.time()
                emit(event="axis_state", node=node, value=axis["state"], requested=requested)
            elif cmd == SET_CONTROLLER_MODE and len(message.data) == 8:
                axis["control_mode"], input_mode = struct.unpack("<II", message.data)
                emit(event="controller_mode", node=node, control_mode=axis["control_mode"], input_mode=input_mode)
            elif cmd == SET_INPUT_VEL and len(message.data) == 8:
                vel, torque_ff = struct.unpack("<ff", message.data)
                axis["vel"] = vel
                if last_vel.get(node) != (vel, axis["state"]):
                    last_vel[node] = (vel, axis["state"])
                    emit(event="input_vel", node=node, value=vel, torque_ff=torque_ff, state=axis["state"])
    bus.shutdown()
    emit(event="exit")
    return 0


if __name__ == "__main__":
    sys.exit(main())
