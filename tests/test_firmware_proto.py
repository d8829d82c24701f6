"""firmware_proto/: the generated C codec is current, compiles, and agrees with the golden
vectors and with the Python codec byte for byte; PROTOCOL.md documents every state and fault."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

import firmware_proto
from dmadrive import protocol as P
from firmware_proto import codegen

VECTORS: dict[str, Any] = json.loads(firmware_proto.VECTORS_PATH.read_text())
CC = shutil.which("cc")
NODE_ID = 3  # node-addressed vectors are checked as frames of this node


def to_message(vec: dict[str, Any]) -> P.Message:
    """The dmadrive.protocol message a golden vector describes."""
    s = vec["signals"]
    name = vec["message"]
    if name == "SYNC":
        return P.Sync(s["Cycle"])
    if name == "COMMAND":
        return P.Command(s["Cycle"], s["TauSun"], s["TauRing"])
    if name == "FEEDBACK":
        status = P.FeedbackStatus(0)
        for member in P.FeedbackStatus:
            if s["Status" + "".join(w.capitalize() for w in member.name.split("_"))]:
                status |= member
        return P.Feedback(NODE_ID, s["Cycle"], s["Position"], s["Velocity"], s["Current"], status)
    if name == "HEARTBEAT":
        faults = P.Fault(0)
        for member in P.Fault:
            if s["Fault" + "".join(w.capitalize() for w in member.name.split("_"))]:
                faults |= member
        return P.Heartbeat(NODE_ID, P.ControllerState(s["State"]), faults, s["ProtocolVersion"])
    if name == "STATE_REQUEST":
        return P.StateRequest(NODE_ID, P.StateRequestKind(s["Request"]))
    if name == "ARM":
        return P.Arm(NODE_ID, s["Cycle"], s["CutoffAfter"])
    if name == "ARM_REPLY":
        return P.ArmReply(NODE_ID, s["Cycle"], s["CutoffAfter"], bool(s["Ok"]), bool(s["Armed"]))
    param = P.Param(s["Param"])
    value = next((v for k, v in s.items() if k not in ("Param", "Ok", "ReplyReserved")), None)
    if name == "PARAM_SET":
        return P.ParamSet(NODE_ID, param, value)  # type: ignore[arg-type]
    if name == "PARAM_GET":
        return P.ParamGet(NODE_ID, param)
    assert name == "PARAM_REPLY"
    return P.ParamReply(NODE_ID, param, value, bool(s["Ok"]))  # type: ignore[arg-type]


def test_checked_in_c_codec_equals_a_fresh_generation() -> None:
    assert codegen.differences() == [], "run: python -m firmware_proto.codegen"


def test_vectors_are_what_the_dbc_encodes() -> None:
    fresh = codegen.make_vectors()
    assert fresh["vectors"] == VECTORS["vectors"], "protocol change? run: python -m firmware_proto.codegen --vectors"
    assert VECTORS["protocol_version"] == P.PROTOCOL_VERSION


def test_every_message_has_golden_vectors() -> None:
    assert {v["message"] for v in VECTORS["vectors"]} == {m.name for m in P.database().messages}


@pytest.mark.parametrize("vec", VECTORS["vectors"], ids=[v["name"] for v in VECTORS["vectors"]])
def test_python_codec_agrees_with_the_vector(vec: dict[str, Any]) -> None:
    msg = to_message(vec)
    frame = P.encode(msg)
    assert bytes(frame.data).hex() == vec["data"]
    expected_id = vec["frame_id"] | (NODE_ID if vec["node_addressed"] else 0)
    assert frame.arbitration_id == expected_id
    back = P.decode(frame)
    assert type(back) is type(msg)
    numbers = [float(v) for v in dataclasses.astuple(msg)]  # every field is a number or an int enum
    assert [float(v) for v in dataclasses.astuple(back)] == pytest.approx(numbers, rel=1e-12, abs=1e-12)


def _compile(tmp_path: Path, source_dir: Path) -> Path:
    if CC is None:
        pytest.skip("no C compiler (cc) on PATH: the generated codec is not compiled here")
    exe = tmp_path / "test_vectors"
    cmd = [
        CC,
        "-std=c99",
        "-Wall",
        "-Werror",
        "-Wextra",
        "-pedantic",
        "-I",
        str(firmware_proto.C_DIR),
        str(firmware_proto.C_DIR / "dmadrive_can.c"),
        str(source_dir / "test_vectors.c"),
        "-o",
        str(exe),
        "-lm",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return exe


def test_c_program_agrees_with_vectors_and_python_byte_for_byte(tmp_path: Path) -> None:
    exe = _compile(tmp_path, firmware_proto.C_DIR)
    result = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr + result.stdout
    lines = result.stdout.splitlines()
    assert lines[-1] == "0 failures"
    packed = dict(line.split(" ") for line in lines[:-1])
    assert len(packed) == len(VECTORS["vectors"])
    for vec in VECTORS["vectors"]:
        assert packed[vec["name"]] == vec["data"], vec["name"]
        assert packed[vec["name"]] == bytes(P.encode(to_message(vec)).data).hex(), vec["name"]


def test_c_program_detects_a_wrong_vector(tmp_path: Path) -> None:
    # The check must be able to fail: flip one payload bit of one vector.
    vectors = json.loads(json.dumps(VECTORS))
    vec = next(v for v in vectors["vectors"] if v["name"] == "feedback_typical")
    data = bytearray.fromhex(vec["data"])
    data[5] ^= 0x10
    vec["data"] = data.hex()
    (tmp_path / "test_vectors.c").write_text(codegen.render(vectors)["test_vectors.c"])
    exe = _compile(tmp_path, tmp_path)
    result = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert result.returncode != 0
    assert "FAIL feedback_typical: packed bytes" in result.stderr


def test_protocol_md_documents_every_state_fault_and_message() -> None:
    text = firmware_proto.PROTOCOL_MD_PATH.read_text()
    for member in [*P.ControllerState, *P.Fault, *P.FeedbackStatus, *P.StateRequestKind, *P.Param]:
        assert f"`{member.name}`" in text, member.name
    for msg in P.database().messages:
        assert f"`{msg.name}`" in text and f"0x{msg.frame_id:03X}" in text, msg.name


def test_codegen_check_mode_reports_a_stale_file(tmp_path: Path) -> None:
    for path in firmware_proto.C_DIR.iterdir():
        shutil.copy(path, tmp_path / path.name)
    assert codegen.differences(tmp_path) == []
    (tmp_path / "dmadrive_can.h").write_text("/* edited by hand */\n")
    assert codegen.differences(tmp_path) == ["dmadrive_can.h"]
