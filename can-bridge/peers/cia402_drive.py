#!/usr/bin/env python3
"""A CiA 402 velocity drive played by python-canopen's LocalNode, independent of can-bridge.

Boots (boot-up message, heartbeat), obeys NMT, takes modes of operation by SDO, runs the
CiA 402 power state machine on RPDO1 controlwords, follows target velocity in operation enabled
and reports statusword + velocity actual value in TPDO1. As a real drive does, it consumes the
heartbeat configured in 0x1016 sub 1 (producer node id << 16 | time in ms): when that heartbeat
stops for longer than the time, it sends EMCY 0x8130 and reacts as 0x6007 says (1 fault,
2 disable voltage, 3 quick stop). SIGUSR1 faults the first node (EMCY 0x2310, over-current);
only a fault reset controlword (bit 7) leaves the fault. Prints one JSON object per event on
stdout; ends on SIGTERM/SIGINT or after --seconds.
"""
import argparse
import json
import os
import sys
import threading
import time

import can
import canopen

import peer_signals

EDS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "cia402_drive.eds")

# Statuswords of the CiA 402 power states (DS402 table "state coding").
STATUSWORD = {
    "SWITCH ON DISABLED": 0x0040,
    "READY TO SWITCH ON": 0x0021,
    "SWITCHED ON": 0x0023,
    "OPERATION ENABLED": 0x0027,
    "QUICK STOP ACTIVE": 0x0007,
    "FAULT": 0x0008,
}
# 0x6007 abort connection option codes.
ABORT_CONNECTION_FAULT, ABORT_CONNECTION_DISABLE_VOLTAGE, ABORT_CONNECTION_QUICK_STOP = 1, 2, 3
EMCY_HEARTBEAT_ERROR = 0x8130
EMCY_OVER_CURRENT = 0x2310
ENABLED_STATES = ("OPERATION ENABLED", "QUICK STOP ACTIVE")


def next_state(state, controlword):
    """DS402 device control: the state after a controlword."""
    if state == "FAULT":
        return "SWITCH ON DISABLED" if controlword & 0x80 else "FAULT"
    disable_voltage = controlword & 0x82 == 0x00
    quick_stop = controlword & 0x86 == 0x02
    shutdown = controlword & 0x87 == 0x06
    switch_on = controlword & 0x8F == 0x07
    enable = controlword & 0x8F == 0x0F
    if state == "SWITCH ON DISABLED":
        return "READY TO SWITCH ON" if shutdown else state
    if disable_voltage:
        return "SWITCH ON DISABLED"
    if state == "READY TO SWITCH ON":
        if quick_stop:
            return "SWITCH ON DISABLED"
        return "SWITCHED ON" if switch_on or enable else state
    if state == "SWITCHED ON":
        if quick_stop:
            return "SWITCH ON DISABLED"
        if shutdown:
            return "READY TO SWITCH ON"
        return "OPERATION ENABLED" if enable else state
    if state == "OPERATION ENABLED":
        if quick_stop:
            return "QUICK STOP ACTIVE"
        if shutdown:
            return "READY TO SWITCH ON"
        return "SWITCHED ON" if switch_on else state
    if state == "QUICK STOP ACTIVE":
        return "OPERATION ENABLED" if enable else state
    return state


class Drive:
    def __init__(self, network, node_id, emit, iface):
        self.node = canopen.LocalNode(node_id, EDS)
        network.add_node(self.node)
        self.node_id = node_id
        self.emit = emit
        self.state = "SWITCH ON DISABLED"
        self.target_velocity = 0
        self.last_controlword = None
        self.lock = threading.Lock()
        self.node.add_write_callback(self.on_write)
        self.node.rpdo.read(from_od=True)
        self.node.tpdo.read(from_od=True)
        self.node.rpdo[1].add_callback(self.on_rpdo)
        self.nmt_state = None
        self.network = network
        self.iface = iface
        self.consumer_bus = None  # the producer's heartbeats only (a kernel filter)
        self.producer = None  # node id whose heartbeat is consumed
        self.last_heartbeat = None  # kernel receive time of its last heartbeat; None: not monitoring
        # Kernel time at which the heartbeat was judged lost: RPDOs received before it are stale
        # (a drive's firmware would have applied them before it stopped, not after).
        self.lost_at = 0.0
        self.report_now = False

    def boot(self):
        self.node.nmt.send_command(0x81)  # INITIALISING: sends the boot-up message
        self.node.nmt.send_command(0x80)  # PRE-OPERATIONAL: starts the heartbeat (0x1017)

    def on_write(self, index, subindex, od, data):
        if index == 0x6060:
            self.emit(event="mode_of_operation", node=self.node_id, value=int.from_bytes(data, "little", signed=True))
        elif index == 0x6007:
            self.emit(event="abort_connection_option", node=self.node_id, value=int.from_bytes(data, "little", signed=True))
        elif index == 0x1016 and subindex == 1:
            value = int.from_bytes(data, "little")
            producer, time_ms = (value >> 16) & 0x7F, value & 0xFFFF
            with self.lock:
                if self.consumer_bus is not None:
                    self.consumer_bus.shutdown()
                    self.consumer_bus = None
                self.producer, self.consumer_time_s, self.last_heartbeat = producer, time_ms / 1000.0, None
                if time_ms:
                    # The heartbeats on a socket of their own, as a drive's firmware takes them
                    # apart from process data: a backlog of PDOs cannot hide them.
                    filters = [{"can_id": 0x700 + producer, "can_mask": 0x7FF}]
                    self.consumer_bus = can.Bus(interface="socketcan", channel=self.iface, can_filters=filters)
            self.emit(event="heartbeat_consumer", node=self.node_id, producer=producer, time_ms=time_ms)

    def watch_heartbeat(self):
        """The consumer: a heartbeat silent for longer than its time triggers 0x6007's reaction.
        Every waiting heartbeat is read first and judged by the kernel's receive time, so a
        python process that fell behind never sees a loss that did not happen."""
        with self.lock:
            if self.consumer_bus is None:
                return
            while (message := self.consumer_bus.recv(0)) is not None:
                # CiA 301: monitoring starts with the first heartbeat received.
                self.last_heartbeat = message.timestamp
            if self.last_heartbeat is None or time.time() - self.last_heartbeat < self.consumer_time_s:
                return
            self.lost_at = self.last_heartbeat + self.consumer_time_s
            silent_s = time.time() - self.last_heartbeat
            self.last_heartbeat = None
            option = self.node.sdo["Abort connection option code"].raw
            old = self.state
            if option == ABORT_CONNECTION_FAULT:
                self.state = "FAULT"
            elif option == ABORT_CONNECTION_DISABLE_VOLTAGE and old in ENABLED_STATES:
                self.state = "SWITCH ON DISABLED"
            elif option == ABORT_CONNECTION_QUICK_STOP and old in ENABLED_STATES:
                self.state = "QUICK STOP ACTIVE"
            self.target_velocity = 0
            self.report_now = True
        self.node.emcy.send(EMCY_HEARTBEAT_ERROR, 0x01)
        self.emit(event="heartbeat_lost", node=self.node_id, producer=self.producer, silent_ms=round(silent_s * 1000, 1), state=self.state)
        self.emit_velocity_change()

    def fault(self):
        with self.lock:
            self.state = "FAULT"
            self.target_velocity = 0
            self.report_now = True
        self.node.emcy.send(EMCY_OVER_CURRENT, 0x03)
        self.emit(event="fault", node=self.node_id, code=EMCY_OVER_CURRENT, state=self.state)
        self.emit_velocity_change()

    def on_rpdo(self, pdo_map):
        if self.node.nmt.state != "OPERATIONAL":
            return
        controlword = pdo_map["Controlword"].raw
        target_velocity = pdo_map["Target velocity"].raw
        with self.lock:
            if pdo_map.timestamp <= self.lost_at:
                return
            old = self.state
            self.state = next_state(self.state, controlword)
            if self.state == "OPERATION ENABLED" and self.node.sdo["Modes of operation"].raw in (3, 9):
                self.target_velocity = target_velocity
            else:
                self.target_velocity = 0
            if controlword != self.last_controlword or old != self.state:
                self.emit(event="controlword", node=self.node_id, value=controlword, state=self.state)
            self.last_controlword = controlword
            self.emit_velocity_change()

    def emit_velocity_change(self):
        if getattr(self, "_last_emitted_velocity", None) != (self.target_velocity, self.state):
            self._last_emitted_velocity = (self.target_velocity, self.state)
            self.emit(event="velocity", node=self.node_id, value=self.target_velocity, state=self.state)

    def report(self, periodic):
        """TPDO1 every period, and at once after the drive changed state by itself."""
        with self.lock:
            due = periodic or self.report_now
            self.report_now = False
        if not due:
            return
        nmt = self.node.nmt.state
        if nmt != self.nmt_state:
            self.nmt_state = nmt
            self.emit(event="nmt", node=self.node_id, state=nmt)
        if nmt != "OPERATIONAL":
            return
        with self.lock:
            tpdo = self.node.tpdo[1]
            tpdo["Statusword"].raw = STATUSWORD[self.state]
            tpdo["Velocity actual value"].raw = self.target_velocity
            tpdo.transmit()


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iface", default="vcan0")
    parser.add_argument("--nodes", type=int, nargs="+", required=True)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--tpdo-period-ms", type=float, default=20.0)
    parser.add_argument("--watch-period-ms", type=float, default=5.0, help="how often the heartbeat consumer looks")
    args = parser.parse_args()

    started = time.monotonic()
    out_lock = threading.Lock()

    def emit(**fields):
        fields["t"] = round(time.monotonic() - started, 6)
        with out_lock:
            print(json.dumps(fields), flush=True)

    signalled = peer_signals.install_flags()
    network = canopen.Network()
    network.connect(interface="socketcan", channel=args.iface)
    drives = [Drive(network, node_id, emit, args.iface) for node_id in args.nodes]
    for drive in drives:
        drive.boot()
    emit(event="ready")
    deadline = started + args.seconds
    next_tpdo = time.monotonic()
    while not signalled["stop"] and time.monotonic() < deadline:
        if signalled["fault"]:
            signalled["fault"] = False
            drives[0].fault()
        periodic = time.monotonic() >= next_tpdo
        if periodic:
            next_tpdo += args.tpdo_period_ms / 1000.0
        for drive in drives:
            drive.watch_heartbeat()
            drive.report(periodic)
        time.sleep(args.watch_period_ms / 1000.0)
    network.disconnect()
    for drive in drives:
        if drive.consumer_bus is not None:
            drive.consumer_bus.shutdown()
    emit(event="exit")
    return 0


if __name__ == "__main__":
    sys.exit(main())
