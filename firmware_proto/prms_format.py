"""The PRMS serial frame: layout constants, the CRC and the encoder (PRMS.md is the prose).

Pure and dependency-free so that both sides of the wire import it: the driver's parser
(`dmadrive.prms`) and the simulated device (`sim_backend.prms_device`).

One frame, 15 bytes, every multi-byte field little-endian::

    offset size field
    0      2    sync          0xA5 0x5A
    2      2    seq           uint16, +1 per sample, wraps 65535 -> 0
    4      4    timestamp_us  uint32, device clock at the sample instant, µs, wraps
    8      4    raw           int32, load-cell ADC counts (24-bit ADC, sign-extended)
    12     1    status        bit flags, see STATUS_*
    13     2    crc           CRC-16/CCITT-FALSE over bytes 0..12 (sync included)

The force goes as raw counts: the calibration (gain, offset, tare) lives on the host, so a
re-calibration never touches the firmware.
"""

from __future__ import annotations

import binascii
import struct
from enum import IntFlag
from pathlib import Path

SYNC = b"\xa5\x5a"
"""The two sync bytes that open every frame."""

FRAME_STRUCT = struct.Struct("<2sHIiBH")
"""sync, seq, timestamp_us, raw, status, crc."""

FRAME_LEN = FRAME_STRUCT.size
"""Bytes per frame (15)."""

CRC_LEN = 2
CRC_INIT = 0xFFFF
"""CRC-16/CCITT-FALSE: polynomial 0x1021, init 0xFFFF, no reflection, no final XOR
(what :func:`binascii.crc_hqx` computes with this initial value; check("123456789") = 0x29B1)."""

SEQ_MODULO = 1 << 16
TIMESTAMP_MODULO = 1 << 32
RAW_MIN = -(1 << 23)
RAW_MAX = (1 << 23) - 1
"""The 24-bit ADC's range; the device clips to it and sets STATUS_OVERLOAD."""

BITS_PER_BYTE_ON_WIRE = 10
"""8N1 framing: start bit, 8 data bits, stop bit."""

VECTORS_PATH = Path(__file__).resolve().parent / "prms_vectors.json"


class PrmsStatus(IntFlag):
    """Status bits of a frame. Bits 3..7 are reserved, sent as 0, passed through."""

    OVERLOAD = 0x01  # the ADC reading is clipped at RAW_MIN/RAW_MAX
    SENSOR_FAULT = 0x02  # bridge excitation or wiring fault: the force is not trustworthy
    TARE_DONE = 0x04  # the device's own tare has completed since power-up


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE of ``data``."""
    return binascii.crc_hqx(data, CRC_INIT)


def encode_frame(seq: int, timestamp_us: int, raw: int, status: int = 0) -> bytes:
    """One frame's bytes. Raises ValueError naming the field that is out of range.

    ``seq`` in [0, 65535], ``timestamp_us`` in [0, 2**32), ``raw`` in [RAW_MIN, RAW_MAX]
    (load-cell counts), ``status`` in [0, 255] (PrmsStatus bits).
    """
    if not 0 <= seq < SEQ_MODULO:
        raise ValueError(f"seq must be in [0, 65535], got {seq}")
    if not 0 <= timestamp_us < TIMESTAMP_MODULO:
        raise ValueError(f"timestamp_us must be in [0, 2**32), got {timestamp_us}")
    if not RAW_MIN <= raw <= RAW_MAX:
        raise ValueError(f"raw must be in [{RAW_MIN}, {RAW_MAX}] (24-bit ADC counts), got {raw}")
    if not 0 <= status <= 0xFF:
        raise ValueError(f"status must be in [0, 255], got {status}")
    body = FRAME_STRUCT.pack(SYNC, seq, timestamp_us, raw, status, 0)[: FRAME_LEN - CRC_LEN]
    return body + crc16(body).to_bytes(CRC_LEN, "little")


def line_load(rate_hz: float, baudrate: int) -> float:
    """Fraction of a serial line's capacity the stream uses at ``rate_hz`` (8N1)."""
    return rate_hz * FRAME_LEN * BITS_PER_BYTE_ON_WIRE / baudrate
