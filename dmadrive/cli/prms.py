"""``dmadrive prms stream``: read the PRMS force stream and report what arrived.

Without ``--port`` it starts the simulated PRMS device on 127.0.0.1 and reads it through
the same reader a real serial port uses (``socket://`` URL), so the whole path is exercised.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer

from .. import rt
from ..config import Config
from ..prms import PrmsEvent, PrmsReader, PrmsSample, reader_from_config
from . import app
from .common import (
    CONFIG_OPTION,
    JSON_OPTION,
    CommandFailed,
    echo_json,
    file_names,
    get_config,
    require_positive,
)

prms_app = typer.Typer(help="The PRMS force stream (serial, 2 kHz).", no_args_is_help=True)
app.add_typer(prms_app, name="prms")

_LIVE_PERIOD_S = 0.25
_TS_MODULO = 1 << 32


@dataclass
class _Summary:
    """Force range and the delivered rate measured on the device clock."""

    first_ts_us: int | None = None
    last_ts_us: int = 0
    span_us: int = 0  # unwrapped device time from the first to the last sample
    force_min_n: float = math.inf
    force_max_n: float = -math.inf
    last_force_n: float = math.nan

    def add(self, s: PrmsSample) -> None:
        if self.first_ts_us is None:
            self.first_ts_us = s.timestamp_us
        else:
            self.span_us += (s.timestamp_us - self.last_ts_us) % _TS_MODULO
        self.last_ts_us = s.timestamp_us
        self.last_force_n = s.force_n
        if s.force_n < self.force_min_n:
            self.force_min_n = s.force_n
        if s.force_n > self.force_max_n:
            self.force_max_n = s.force_n


@prms_app.command("stream")
def stream(
    port: str = typer.Option(
        None,
        "--port",
        help="pyserial URL (/dev/ttyUSB0, socket://host:port, rfc2217://...). Default: the config's [prms] url if "
        "the file has one, else the simulated device.",
    ),
    duration: float = typer.Option(5.0, "--duration", help="How long to read, s."),
    config: Path = CONFIG_OPTION,
    json_out: bool = JSON_OPTION,
) -> None:
    """Read the stream for a while; report samples, rate, losses, errors and force range."""
    require_positive(duration, "--duration")
    cfg = get_config(config)
    if port is None and file_names(config, "prms", "url"):
        port = cfg.prms.url  # the config names the bench's PRMS port: read that one
    live = not json_out and sys.stderr.isatty()
    report = rt.run(_stream(cfg, port, duration, live))
    if json_out:
        echo_json(report)
        if not report["samples"]:
            raise CommandFailed()
        return
    typer.echo(
        f"{report['samples']} samples in {report['duration_s']:.2f} s at {report['rate_hz']:.1f} Hz "
        f"(device clock) from {report['url']}"
    )
    typer.echo(
        "lost {lost}  crc_errors {crc_errors}  gaps {gaps}  resyncs {resyncs}  "
        "skipped_bytes {skipped_bytes}  stalls {stalls}  disconnects {disconnects}".format(**report)
    )
    if report["samples"]:
        typer.echo(f"force {report['force_min_n']:.2f} .. {report['force_max_n']:.2f} N")
    else:
        raise CommandFailed(f"no PRMS sample arrived from {report['url']} in {report['duration_s']:.2f} s")


async def _stream(cfg: Config, port: str | None, duration_s: float, live: bool) -> dict[str, Any]:
    device = None
    if port is None:
        # No port was chosen: the simulated device, through the backend selector.
        from ..backend import simulated_prms_device

        device = simulated_prms_device(cfg)
        port = device.url
    reader = reader_from_config(cfg.prms, port)
    try:
        await reader.open()
        summary = _Summary()
        t0 = time.monotonic()
        try:
            async with asyncio.timeout(duration_s):
                await _consume(reader, summary, live)
        except TimeoutError:
            pass
        elapsed_s = time.monotonic() - t0
    finally:
        await reader.close()
        if device is not None:
            device.stop()
    if live:
        sys.stderr.write("\n")
    stats = reader.stats.as_dict()
    n = stats["samples"]
    rate_hz = (n - 1) / (summary.span_us * 1e-6) if n > 1 and summary.span_us else math.nan
    return {
        "url": port,
        "simulated": device is not None,
        "duration_s": elapsed_s,
        "samples": n,
        "rate_hz": rate_hz,
        "wall_rate_hz": n / elapsed_s if elapsed_s > 0 else math.nan,
        **{
            k: stats[k]
            for k in (
                "lost",
                "crc_errors",
                "gaps",
                "resyncs",
                "skipped_bytes",
                "sequence_resets",
                "stalls",
                "disconnects",
                "reconnects",
            )
        },
        "force_min_n": summary.force_min_n if n else math.nan,
        "force_max_n": summary.force_max_n if n else math.nan,
    }


async def _consume(reader: PrmsReader, summary: _Summary, live: bool) -> None:
    last_live = time.monotonic()
    count_at_last = 0
    async for event in reader:
        if type(event) is PrmsSample:
            summary.add(event)
        elif live:
            _say(event)
        if live and (now := time.monotonic()) - last_live >= _LIVE_PERIOD_S:
            rate = (reader.stats.samples - count_at_last) / (now - last_live)
            sys.stderr.write(
                f"\r{rate:8.1f} Hz   force {summary.last_force_n:9.2f} N   "
                f"lost {reader.stats.lost}  crc {reader.stats.crc_errors}   "
            )
            sys.stderr.flush()
            last_live, count_at_last = now, reader.stats.samples


def _say(event: PrmsEvent) -> None:
    sys.stderr.write(f"\n{event}\n")


__all__ = ["prms_app", "stream"]
