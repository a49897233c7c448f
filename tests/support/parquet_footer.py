"""Parquet files whose footer lies about their row counts, for the tests of readers that must not
trust it.

A Parquet footer is a Thrift FileMetaData in the compact protocol: FileMetaData.num_rows (field 3)
and each RowGroup.num_rows (field 3 of the structs in field 4) are rewritten in place, every
other field re-encoded as it was read, so the pages (the real rows) stay untouched.
"""

from __future__ import annotations

import struct
from pathlib import Path

MAGIC = b"PAR1"

# Compact protocol type codes.
_TRUE, _FALSE, _BYTE, _I16, _I32, _I64, _DOUBLE, _BINARY, _LIST, _SET, _MAP, _STRUCT = range(1, 13)
_STOP = 0
_INTEGERS = (_I16, _I32, _I64)

# FileMetaData fields: 3 num_rows, 4 row_groups; RowGroup field 3 num_rows.
_NUM_ROWS, _ROW_GROUPS = 3, 4


class _Reader:
    def __init__(self, data: bytes):
        self.data, self.at = data, 0

    def byte(self) -> int:
        value = self.data[self.at]
        self.at += 1
        return value

    def varint(self) -> int:
        shift = value = 0
        while True:
            b = self.byte()
            value |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return value

    def zigzag(self) -> int:
        n = self.varint()
        return (n >> 1) ^ -(n & 1)

    def take(self, n: int) -> bytes:
        chunk = self.data[self.at:self.at + n]
        self.at += n
        return chunk

    def value(self, kind: int):
        if kind in (_TRUE, _FALSE):
            return kind == _TRUE
        if kind == _BYTE:
            return self.byte()
        if kind in _INTEGERS:
            return self.zigzag()
        if kind == _DOUBLE:
            return self.take(8)
        if kind == _BINARY:
            return self.take(self.varint())
        if kind in (_LIST, _SET):
            header = self.byte()
            size, inner = header >> 4, header & 0x0F
            if size == 15:
                size = self.varint()
            # A bool in a collection is one byte (1 true, 2 false), kept as that byte.
            return inner, [self.byte() if inner in (_TRUE, _FALSE) else self.value(inner) for _ in range(size)]
        if kind == _MAP:
            size = self.varint()
            kinds = self.byte() if size else 0
            return kinds, [(self.value(kinds >> 4), self.value(kinds & 0x0F)) for _ in range(size)]
        if kind == _STRUCT:
            return self.fields()
        raise ValueError(f"unknown compact type {kind}")

    def fields(self) -> list[list]:
        out, last = [], 0
        while True:
            header = self.byte()
            kind = header & 0x0F
            if kind == _STOP:
                return out
            delta = header >> 4
            last = last + delta if delta else self.zigzag()
            out.append([last, kind, self.value(kind)])


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        if n < 0x80:
            out.append(n)
            return bytes(out)
        out.append((n & 0x7F) | 0x80)
        n >>= 7


def _zigzag(n: int) -> bytes:
    return _varint((n << 1) ^ (n >> 63))


def _encode(kind: int, value) -> bytes:
    if kind in (_TRUE, _FALSE):
        return b""  # a struct field's bool lives in its header
    if kind == _BYTE:
        return bytes([value])
    if kind in _INTEGERS:
        return _zigzag(value)
    if kind == _DOUBLE:
        return value
    if kind == _BINARY:
        return _varint(len(value)) + value
    if kind in (_LIST, _SET):
        inner, items = value
        header = bytes([(len(items) << 4) | inner]) if len(items) < 15 else bytes([0xF0 | inner]) + _varint(len(items))
        return header + b"".join(bytes([i]) if inner in (_TRUE, _FALSE) else _encode(inner, i) for i in items)
    if kind == _MAP:
        kinds, pairs = value
        body = b"".join(_encode(kinds >> 4, k) + _encode(kinds & 0x0F, v) for k, v in pairs)
        return _varint(len(pairs)) + (bytes([kinds]) if pairs else b"") + body
    return _encode_fields(value)


def _encode_fields(fields: list[list]) -> bytes:
    # Every field header in the long form (type, then the id): valid whatever the ids' gaps.
    return b"".join(bytes([kind]) + _zigzag(fid) + _encode(kind, value) for fid, kind, value in fields) + bytes([_STOP])


def _field(fields: list[list], fid: int) -> list:
    return next(f for f in fields if f[0] == fid)


def claim_rows(path: Path, file_rows: int, group_rows: int | None = None) -> None:
    """Rewrite the footer of the Parquet file at `path` so that it claims `file_rows` rows in all
    and, unless None, `group_rows` in each row group; the pages are left as they are."""
    data = path.read_bytes()
    if data[-4:] != MAGIC:
        raise ValueError(f"{path}: not a Parquet file")
    length = struct.unpack("<I", data[-8:-4])[0]
    start = len(data) - 8 - length
    meta = _Reader(data[start:len(data) - 8]).fields()
    _field(meta, _NUM_ROWS)[2] = file_rows
    for group in _field(meta, _ROW_GROUPS)[2][1] if group_rows is not None else ():
        _field(group, _NUM_ROWS)[2] = group_rows
    footer = _encode_fields(meta)
    path.write_bytes(data[:start] + footer + struct.pack("<I", len(footer)) + MAGIC)
