"""What every command shares: the exit-code policy, JSON output, config loading, option checks.

Exit codes (the README's table; every command follows them through :func:`command` and
:func:`run_cli`, the only places that turn an outcome into a status):

==== =====================================================================================
0    done: every trial completed (``run``), the loop kept time (``timing``), both
     controllers answered (``bus scan``), samples arrived (``prms stream``)
1    done, and the outcome is a failure: a trial aborted, invalid or failed; missed cycles
     or faults in ``timing``; sun or ring not heard; no PRMS sample; or an unexpected error
2    bad input or set-up: a config field, an option, a start-up error (a controller's
     protocol version, the SYNC period on the bus, a port that cannot be opened)
130  interrupted (SIGINT, Ctrl-C)
143  terminated (SIGTERM); 129 for SIGHUP. Both stop a run exactly as Ctrl-C does.
==== =====================================================================================

Every error is one line: ``error: <what>`` on stderr, or with ``--json`` one JSON object
``{"error": ..., "field": ...}`` on stdout (``field`` names the option or config field at
fault, or is null); the exit code is the same either way.
"""

from __future__ import annotations

import functools
import json
import math
import os
import signal
import sys
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import typer

from .. import stop_signals
from ..config import Config, load_config
from ..errors import DmadriveError, UserError, error_field

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2

JSON_OPTION = typer.Option(False, "--json", help="Print one JSON object instead of human output.")
CONFIG_OPTION = typer.Option(None, "--config", help="Bench config (TOML). Default: the simulated bench.")

#: set to 1 to see the traceback of an unexpected error instead of its one line
TRACEBACK_ENV = "DMADRIVE_TRACEBACK"

F = TypeVar("F", bound=Callable[..., Any])


class CommandFailed(Exception):
    """The command ran and printed its outcome, and that outcome is a failure (exit 1).
    The message, if any, is printed as the error line."""


class Interrupted(Exception):
    """Ctrl-C, SIGTERM or SIGHUP stopped a command (not a ``KeyboardInterrupt``, so that
    typer does not swallow it into a bare 130). ``run_dir`` is the run folder, if any."""

    def __init__(self, run_dir: Path | None = None) -> None:
        super().__init__(stop_signals.stop_reason())
        self.run_dir = run_dir


def command(fn: F) -> F:
    """Wrap a command: SIGTERM and SIGHUP are handled like Ctrl-C while it runs, and a
    Ctrl-C reaches :func:`run_cli` as :class:`Interrupted`. :func:`apply_policy` puts it
    on every registered command."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with stop_signals.like_ctrl_c():
            try:
                return fn(*args, **kwargs)
            except KeyboardInterrupt:
                raise Interrupted() from None

    wrapper.dmadrive_policy = True  # type: ignore[attr-defined]  # checked by the tests
    return wrapper  # type: ignore[return-value]


def apply_policy(app: typer.Typer) -> None:
    """Wrap every command registered on ``app`` and its groups with :func:`command`
    (those already wrapped are left alone), so that a command module added later follows
    the policy without having to remember the decorator."""
    for info in app.registered_commands:
        if info.callback is not None and not getattr(info.callback, "dmadrive_policy", False):
            info.callback = command(info.callback)
    for group in app.registered_groups:
        if group.typer_instance is not None:
            apply_policy(group.typer_instance)


def run_cli(app: Any, argv: Sequence[str] | None = None) -> int:
    """Run the typer ``app`` on ``argv`` and return the exit code of the policy above,
    having printed the one error line if there was one."""
    args = list(sys.argv[1:] if argv is None else argv)
    json_mode = "--json" in args
    try:
        rv = app(args=args, standalone_mode=False, prog_name="dmadrive")
    except CommandFailed as exc:
        if str(exc):
            report_error(str(exc), None, json_mode)
        return EXIT_FAILED
    except Interrupted as exc:
        what = str(exc)
        if json_mode:
            echo_json(
                {
                    "error": what,
                    "field": None,
                    "signal": stop_signals.exit_code() - 128,
                    "run_dir": str(exc.run_dir) if exc.run_dir else None,
                }
            )
        else:
            # "interrupted" first whatever stopped it, so one pattern finds the line in a log.
            sig = stop_signals.received()
            head = "interrupted" if sig is None else f"interrupted ({signal.Signals(sig).name}: {what})"
            typer.echo(f"{head}, run folder: {exc.run_dir}" if exc.run_dir else head, err=True)
        return stop_signals.exit_code()
    except KeyboardInterrupt:  # outside a command (start-up, completion)
        typer.echo("interrupted", err=True)
        return 130
    except DmadriveError as exc:  # UserError, and set-up errors such as ActuatorError
        report_error(str(exc), error_field(exc), json_mode)
        return EXIT_USAGE
    except typer.TyperException as exc:  # click's usage errors: unknown option, bad value
        if type(exc).__name__ == "NoArgsIsHelpError":  # `dmadrive` alone: the help, as it is
            typer.echo(exc.format_message(), err=True)
            return EXIT_USAGE
        report_error(exc.format_message(), _param_of(exc), json_mode)
        return EXIT_USAGE if getattr(exc, "exit_code", 2) == 2 else EXIT_FAILED
    except typer.Abort:  # a confirmation answered no
        report_error("aborted: not confirmed", None, json_mode)
        return EXIT_FAILED
    except Exception as exc:
        if os.environ.get(TRACEBACK_ENV) == "1":
            raise
        report_error(f"{type(exc).__name__}: {exc} (set {TRACEBACK_ENV}=1 for the traceback)", None, json_mode)
        return EXIT_FAILED
    return rv if isinstance(rv, int) else EXIT_OK


def _param_of(exc: Exception) -> str | None:
    param = getattr(exc, "param", None)
    opts = getattr(param, "opts", None)
    if opts:
        return str(max(opts, key=len))
    option = getattr(exc, "option_name", None)
    return str(option) if option else None


def report_error(message: str, field: str | None, json_mode: bool) -> None:
    """The one error line: stderr ``error: ...``, or a JSON object on stdout."""
    text = "; ".join(line.strip() for line in message.splitlines() if line.strip()) or "error"
    if json_mode:
        typer.echo(json.dumps({"error": text, "field": field}))
    else:
        typer.echo(f"error: {text}", err=True)


def _clean(obj: Any) -> Any:
    # JSON has no NaN/inf: emit null so every consumer can parse the output.
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        return _clean(obj.item())
    return obj


def echo_json(obj: Any) -> None:
    typer.echo(json.dumps(_clean(obj), indent=2))


def get_config(path: Path | None, overrides: dict[str, Any] | None = None) -> Config:
    return load_config(path, overrides)


def bench_overrides(*, k_h: float | None, clock: str | None, backend: str | None, out: Path | None) -> dict[str, Any]:
    """The config overrides that every bench command's options share (``--k-h``, ``--clock``,
    ``--backend``, ``--out``), checked; a command adds its own to the dict it returns."""
    over: dict[str, Any] = {"experiment": {}, "target": {}, "sim": {}, "backend": {}}
    if k_h is not None:
        over["target"]["k_h_n_per_m"] = k_h
    if clock is not None:
        if clock not in ("lockstep", "realtime"):
            raise UserError(f"--clock: must be lockstep or realtime, got {clock!r}")
        over["sim"]["clock"] = clock
    if backend is not None:
        if backend not in ("sim", "hardware"):
            raise UserError(f"--backend: must be sim or hardware, got {backend!r}")
        over["backend"]["kind"] = backend
    if out is not None:
        over["experiment"]["out_dir"] = str(out)
    return over


def file_names(config: Path | None, section: str, key: str | None = None) -> bool:
    """Whether the config file itself (not the defaults) sets ``[section]`` (or its ``key``):
    a file that names the bench's bus or serial port means that bus, not the simulated one."""
    if config is None:
        return False
    data = tomllib.loads(config.read_text(encoding="utf-8"))  # already validated by load_config
    part = data.get(section)
    return isinstance(part, dict) and (key is None or key in part)


def parse_float_list(text: str, name: str) -> list[float]:
    """``"5,12,20"`` -> [5.0, 12.0, 20.0]; a bad item names the option."""
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        try:
            out.append(float(item))
        except ValueError:
            raise UserError(f"{name}: not a number: {item!r}") from None
    if not out:
        raise UserError(f"{name}: empty list")
    return out


def require_positive(value: float | None, name: str) -> None:
    if value is not None and not value > 0:
        raise UserError(f"{name}: must be > 0, got {value}")


def writable_dir(path: Path, name: str) -> Path:
    """``path`` as a folder this process can write into, created if missing; a
    :class:`UserError` naming ``name`` otherwise (a file, /proc, no permission)."""
    if path.exists() and not path.is_dir():
        raise UserError(f"{name}: {path} is a file, not a folder", field=name)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{name}: cannot create the folder {path}: {exc.strerror or exc}", field=name) from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UserError(f"{name}: cannot write into {path}", field=name)
    return path
