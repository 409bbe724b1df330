"""A minimal PX4 ULog (version 1) file writer, for tests: pyulog reads ULog but cannot build one
from scratch, so the report's ULog import is tested on files made here.

Format (PX4 docs, "ULog File Format"): a 16-byte header (magic 'ULog', 0x01 0x12 0x35, version,
uint64 start timestamp in us), then messages `uint16 size, uint8 type, payload`: B (flag bits),
F (format "name:type field;..."), I (info), P (parameter), A (subscribe msg_id to a format),
D (data: uint16 msg_id + packed fields, little-endian, no padding).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from pathlib import Path

_PACK = {
    "uint64_t": "Q",
    "int64_t": "q",
    "uint32_t": "I",
    "int32_t": "i",
    "uint16_t": "H",
    "int16_t": "h",
    "uint8_t": "B",
    "int8_t": "b",
    "float": "f",
    "double": "d",
    "bool": "?",
    "char": "c",
}


def _msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


class ULogBuilder:
    """Collect formats, parameters and samples; `write(path)` emits a valid .ulg."""

    def __init__(self, start_us: int = 0) -> None:
        self.start_us = start_us
        self.formats: dict[str, list[tuple[str, str]]] = {}
        self.params: dict[str, int | float] = {}
        self.info: dict[str, str] = {"sys_name": "PX4"}
        self.samples: list[tuple[int, str, tuple[float | int | bool, ...]]] = []

    def topic(self, name: str, fields: Sequence[tuple[str, str]]) -> None:
        """Declare a topic; the first field must be ('uint64_t', 'timestamp')."""
        if tuple(fields[0]) != ("uint64_t", "timestamp"):
            raise ValueError("the first field of a ULog topic is uint64_t timestamp")
        self.formats[name] = list(fields)

    def add(self, name: str, timestamp_us: int, *values: float | int | bool) -> None:
        if len(values) != len(self.formats[name]) - 1:
            raise ValueError(f"{name}: {len(values)} values for {len(self.formats[name]) - 1}")
        self.samples.append((timestamp_us, name, values))

    def write(self, path: Path) -> Path:
        out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", self.start_us))
        out += _msg("B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
        for key, value in self.info.items():
            k = f"char[{len(value)}] {key}".encode()
            out += _msg("I", bytes([len(k)]) + k + value.encode())
        for name, fields in self.formats.items():
            out += _msg("F", (name + ":" + "".join(f"{t} {f};" for t, f in fields)).encode())
        for key, value in self.params.items():
            typ, fmt = ("int32_t", "<i") if isinstance(value, int) else ("float", "<f")
            k = f"{typ} {key}".encode()
            out += _msg("P", bytes([len(k)]) + k + struct.pack(fmt, value))
        ids = {name: n for n, name in enumerate(self.formats)}
        for name, n in ids.items():
            out += _msg("A", struct.pack("<BH", 0, n) + name.encode())
        for ts, name, values in sorted(self.samples, key=lambda s: s[0]):
            fmt = "<" + "".join(_PACK[t] for t, _ in self.formats[name])
            out += _msg("D", struct.pack("<H", ids[name]) + struct.pack(fmt, ts, *values))
        path.write_bytes(bytes(out))
        return path
