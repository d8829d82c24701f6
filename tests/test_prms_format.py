"""firmware_proto/prms_format.py and prms_vectors.json: the golden frames, the CRC's
parameters against an independent bitwise implementation, range checks, the baud budget."""

from __future__ import annotations

import json

import pytest

from dmadrive.prms import PrmsParser, PrmsSample
from firmware_proto import prms_format as F

VECTORS = json.loads(F.VECTORS_PATH.read_text())


def crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE the slow way (the firmware's reference): poly 0x1021, init 0xFFFF."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def test_crc_check_value_matches_the_documented_parameters() -> None:
    check = VECTORS["crc"]
    assert F.crc16(check["check_ascii"].encode()) == int(check["check"], 16) == 0x29B1
    assert crc16_bitwise(b"123456789") == 0x29B1


@pytest.mark.parametrize("vec", VECTORS["frames"], ids=lambda v: v["name"])
def test_golden_frame_encodes_and_parses(vec: dict) -> None:
    frame = bytes.fromhex(vec["hex"])
    assert F.encode_frame(vec["seq"], vec["timestamp_us"], vec["raw"], vec["status"]) == frame
    assert len(frame) == F.FRAME_LEN == VECTORS["frame_len"]
    assert frame[:2] == F.SYNC == bytes.fromhex(VECTORS["sync"])
    assert int.from_bytes(frame[-2:], "little") == crc16_bitwise(frame[:-2])
    (sample,) = PrmsParser().feed(frame)
    assert sample == PrmsSample(vec["timestamp_us"], vec["seq"], 0.01 * vec["raw"], vec["raw"], vec["status"])


def test_field_offsets_are_the_documented_ones() -> None:
    frame = F.encode_frame(0x0102, 0x03040506, -2, 0x05)
    assert frame[2:4] == bytes([0x02, 0x01])  # seq, little-endian
    assert frame[4:8] == bytes([0x06, 0x05, 0x04, 0x03])  # timestamp_us
    assert frame[8:12] == (-2).to_bytes(4, "little", signed=True)  # raw counts
    assert frame[12] == 0x05  # status


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"seq": 65536}, "seq"),
        ({"seq": -1}, "seq"),
        ({"timestamp_us": 1 << 32}, "timestamp_us"),
        ({"raw": F.RAW_MAX + 1}, "raw"),
        ({"raw": F.RAW_MIN - 1}, "raw"),
        ({"status": 256}, "status"),
    ],
)
def test_out_of_range_field_is_named(kwargs: dict, field: str) -> None:
    args = {"seq": 0, "timestamp_us": 0, "raw": 0, "status": 0, **kwargs}
    with pytest.raises(ValueError, match=field):
        F.encode_frame(**args)


def test_baud_budget_at_2khz() -> None:
    assert F.line_load(2000, 921_600) == pytest.approx(300_000 / 921_600)
    assert F.line_load(2000, 921_600) < 0.5  # the documented headroom
    assert F.line_load(2000, 230_400) > 1.0  # documented as too slow
