#!/usr/bin/env python3
"""Decodes the native frames of a `candump -L` log with cantools and the project's DBC, checks each
frame's CRC-8 SAE J1850 (computed here, independently), and prints one JSON object per frame."""
import json
import sys

import cantools


def crc8_sae_j1850(data):
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def main():
    dbc_path, log_path = sys.argv[1], sys.argv[2]
    database = cantools.database.load_file(dbc_path)
    known = {message.frame_id for message in database.messages}
    with open(log_path) as log:
        for line in log:
            parts = line.split()
            if len(parts) != 3 or "#" not in parts[2]:
                continue
            timestamp = float(parts[0].strip("()"))
            can_id, data_hex = parts[2].split("#", 1)
            frame_id, data = int(can_id, 16), bytes.fromhex(data_hex)
            if frame_id not in known:
                continue
            try:
                signals = database.decode_message(frame_id, data, decode_choices=False)
            except Exception as error:  # a frame the DBC cannot decode is reported, not fatal
                print(json.dumps({"t": timestamp, "id": frame_id, "error": str(error)}))
                continue
            crc_ok = len(data) == 8 and crc8_sae_j1850(data[:7]) == data[7]
            print(json.dumps({"t": timestamp, "id": frame_id, "signals": signals, "crc_ok": crc_ok}))


if __name__ == "__main__":
    main()
