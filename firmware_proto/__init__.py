"""The wire protocols of the bench, defined once: the CAN database, its generated C codec,
the PRMS serial frame format and the golden vectors. Paths to the files are exported here."""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent
DBC_PATH = HERE / "dmadrive.dbc"
