"""ROS 2 CDR (little endian, XCDR1 as rclpy and rosbags write it) of fixed-layout messages, for
whole arrays at once, each message as an MCAP message record.

A message whose strings and sequences have the same length in every instance (a log's
``BatteryState``: the same frame id, cell count and serial number in every row; ``Float64``)
has every field at a fixed offset, so a block of N messages is one numpy structured array:
the constant bytes (encapsulation header, string lengths and characters, sequence counts)
come from a template row and the numbers are assigned column by column.  The bytes are those
of ``rosbags``' ``serialize_cdr`` and rclpy's ``serialize_message`` (``test/test_results_mcap.py``
compares all three).  Alignment is relative to the start of the data after the 4-byte
encapsulation header: 4 for 32-bit fields, 8 for 64-bit ones.
"""
from __future__ import annotations

import numpy as np

#: MCAP message record before the data: opcode u8, record length u64, channel id u16,
#: sequence u32, log time u64, publish time u64
RECORD_HEAD = 1 + 8 + 2 + 4 + 8 + 8
_KINDS = {"i4": ("<i4", 4), "u4": ("<u4", 4), "f4": ("<f4", 4), "f8": ("<f8", 8), "u1": ("u1", 1)}


class Layout:
    """A fixed-layout message as MCAP records: ``fields`` in message order, each ``(name, kind)``
    with kind ``i4 u4 f4 f8 u1``, ``("str", text)`` (a constant string) or ``(name, "f4", n)``
    (a float32 sequence of n elements; n = 0: an empty one)."""

    def __init__(self, fields):
        cdr = bytearray(b"\x00\x01\x00\x00")  # CDR little endian
        names, formats, offsets = ["op", "len", "cid", "seq", "log", "pub"], \
            ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"], [0, 1, 9, 11, 15, 23]

        def align(a: int) -> None:
            cdr.extend(b"\x00" * (-(len(cdr) - 4) % a))

        for f in fields:
            if f[0] == "str":
                align(4)
                data = f[1].encode() + b"\x00"
                cdr.extend(len(data).to_bytes(4, "little") + data)
            elif len(f) == 3:  # a sequence of n float32
                name, kind, n = f
                align(4)
                cdr.extend(int(n).to_bytes(4, "little"))
                if n:
                    names.append(name)
                    formats.append((_KINDS[kind][0], (n,)))
                    offsets.append(RECORD_HEAD + len(cdr))
                    cdr.extend(b"\x00" * 4 * n)
            else:
                name, kind = f
                fmt, size = _KINDS[kind]
                align(size)
                names.append(name)
                formats.append(fmt)
                offsets.append(RECORD_HEAD + len(cdr))
                cdr.extend(b"\x00" * size)
        self.cdr_size = len(cdr)
        self.size = RECORD_HEAD + len(cdr)
        self.dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": self.size})
        head = np.zeros(1, dtype=self.dtype)
        head["op"], head["len"] = 0x05, 2 + 4 + 8 + 8 + len(cdr)
        self.template = np.frombuffer(head.tobytes(), dtype=np.uint8).copy()
        self.template[RECORD_HEAD:] = np.frombuffer(bytes(cdr), dtype=np.uint8)

    def records(self, cid: int, stamps_ns, **values) -> np.ndarray:
        """N MCAP message records of channel ``cid`` at ``stamps_ns`` (also the header stamps
        when the layout has ``sec``/``nanosec``), the fields from ``values`` (arrays or scalars)."""
        ns = np.asarray(stamps_ns, dtype=np.int64)
        raw = np.tile(self.template, (len(ns), 1))
        rec = raw.reshape(-1).view(self.dtype)
        rec["cid"] = cid
        rec["log"] = ns
        rec["pub"] = ns
        if "sec" in self.dtype.names:
            rec["sec"] = ns // 1_000_000_000
            rec["nanosec"] = ns % 1_000_000_000
        for k, x in values.items():
            rec[k] = x
        return raw


def battery_state(frame_id: str, cells: int, location: str = "", serial_number: str = "") -> Layout:
    """``sensor_msgs/msg/BatteryState`` with ``cells`` cell voltages and no cell temperatures."""
    return Layout([("sec", "i4"), ("nanosec", "u4"), ("str", frame_id), ("voltage", "f4"), ("temperature", "f4"),
                   ("current", "f4"), ("charge", "f4"), ("capacity", "f4"), ("design_capacity", "f4"),
                   ("percentage", "f4"), ("power_supply_status", "u1"), ("power_supply_health", "u1"),
                   ("power_supply_technology", "u1"), ("present", "u1"), ("cell_voltage", "f4", cells),
                   ("cell_temperature", "f4", 0), ("str", location), ("str", serial_number)])


#: ``std_msgs/msg/Float64``
FLOAT64 = Layout([("data", "f8")])
