"""The wire protocols of the bench, defined once: the CAN database, its generated C codec,
the PRMS serial frame format and the golden vectors. Paths to the files are exported here."""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent
DBC_PATH = HERE / "dmadrive.dbc"
C_DIR = HERE / "c"
"""The C codec generated from the DBC (dmadrive_can.c/.h) and its golden-vector test program."""
VECTORS_PATH = HERE / "vectors.json"
"""Golden vectors: message, signal values, raw values and bytes, agreed on by Python and C."""
PROTOCOL_MD_PATH = HERE / "PROTOCOL.md"
