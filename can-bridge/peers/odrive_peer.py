#!/usr/bin/env python3
"""ODrive axes speaking CANSimple (python-can), written from the public protocol, independent of
can-bridge: id = node_id << 5 | cmd; Set_Axis_State (0x07), Set_Controller_Mode (0x0B),
Set_Input_Vel (0x0D, f32 rev/s + f32 torque ff), Heartbeat (0x01) and Get_Encoder_Estimates
(0x09) sent periodically. Prints one JSON object per event; ends on SIGTERM/SIGINT or --seconds.
"""
import argparse
import json
import signal
import struct
import sys
import threading
import time

import can

HEARTBEAT, SET_AXIS_STATE, ENCODER_ESTIMATES, SET_CONTROLLER_MODE, SET_INPUT_VEL = 0x01, 0x07, 0x09, 0x0B, 0x0D
IDLE, CLOSED_LOOP = 1, 8


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iface", default="vcan0")
    parser.add_argument("--nodes", type=int, nargs="+", required=True)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--feedback-period-ms", type=float, default=20.0)
    args = parser.parse_args()
    started = time.monotonic()

    def emit(**fields):
        fields["t"] = round(time.monotonic() - started, 6)
        print(json.dumps(fields), flush=True)

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    bus = can.Bus(interface="socketcan", channel=args.iface)
    axes = {node: {"state": IDLE, "control_mode": 0, "vel": 0.0, "pos": 0.0} for node in args.nodes}
    lock = threading.Lock()

    def feedback():
        period = args.feedback_period_ms / 1000.0
        while not stop.wait(period):
            with lock:
                for node, axis in axes.items():
                    following = axis["state"] == CLOSED_LOOP and axis["control_mode"] == 2
                    vel = axis["vel"] if following else 0.0
                    axis["pos"] += vel * period
                    beat = struct.pack("<IBBBx", 0, axis["state"], 0, 1)
                    bus.send(can.Message(arbitration_id=node << 5 | HEARTBEAT, data=beat, is_extended_id=False))
                    est = struct.pack("<ff", axis["pos"], vel)
                    bus.send(can.Message(arbitration_id=node << 5 | ENCODER_ESTIMATES, data=est, is_extended_id=False))

    threading.Thread(target=feedback, daemon=True).start()
    emit(event="ready")
    deadline = started + args.seconds
    last_vel = {}
    while not stop.is_set() and time.monotonic() < deadline:
        message = bus.recv(timeout=0.05)
        if message is None or message.is_extended_id:
            continue
        node, cmd = message.arbitration_id >> 5, message.arbitration_id & 0x1F
        if node not in axes:
            continue
        with lock:
            axis = axes[node]
            if cmd == SET_AXIS_STATE and len(message.data) >= 4:
                (axis["state"],) = struct.unpack_from("<I", message.data)
                emit(event="axis_state", node=node, value=axis["state"])
            elif cmd == SET_CONTROLLER_MODE and len(message.data) == 8:
                axis["control_mode"], input_mode = struct.unpack("<II", message.data)
                emit(event="controller_mode", node=node, control_mode=axis["control_mode"], input_mode=input_mode)
            elif cmd == SET_INPUT_VEL and len(message.data) == 8:
                vel, torque_ff = struct.unpack("<ff", message.data)
                axis["vel"] = vel
                if last_vel.get(node) != vel:
                    last_vel[node] = vel
                    emit(event="input_vel", node=node, value=vel, torque_ff=torque_ff, state=axis["state"])
    bus.shutdown()
    emit(event="exit")
    return 0


if __name__ == "__main__":
    sys.exit(main())
