"""The monitoring console (textual): live plots, controller states, cycle timing, events,
and the trial's result beside the model. It watches; it has no way to command anything
(its only key is ``q``; its sources only receive, see :mod:`dmadrive.console.sources`)."""

from __future__ import annotations

import math
from typing import Any, ClassVar

from rich.text import Text
from textual.app import App, ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Footer, Header, Label, RichLog, Static

from .state import ConsoleState

__all__ = ["REFRESH_HZ", "ConsoleApp"]

REFRESH_HZ = 10.0
_PLOT_POINTS = 120  # about a plot's width in columns: more points only cost time
_LEVEL_STYLE = {2: "", 3: "yellow", 4: "bold red", 5: "bold red"}


def _f(x: Any, spec: str = ".1f", unit: str = "") -> str:
    if isinstance(x, (int, float)) and math.isfinite(x):
        return f"{x:{spec}}{unit}"
    return "-"


def _num(x: Any) -> float:
    """A figure of the result: a float, or NaN when absent or not a number."""
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else math.nan


def _thin(values: list[float], n: int = _PLOT_POINTS) -> list[float]:
    """At most ``n`` points: each bucket's value farthest from zero (a peak survives)."""
    if len(values) <= n:
        return values
    step = len(values) / n
    return [max(values[int(i * step) : int((i + 1) * step)] or [0.0], key=abs) for i in range(n)]


_BLOCKS = " ▁▂▃▄▅▆▇█"


class Plot(Static):
    """A bar plot of the last values, ``rows`` high, one colour: a few hundred characters
    a frame (textual's Sparkline blends a colour per column, ten times the cost here)."""

    DEFAULT_CSS = "Plot { height: 3; }"

    def __init__(self, *, id: str, min_span: float, rows: int = 3) -> None:
        super().__init__(id=id)
        self.rows = rows
        self.min_span = min_span  # the scale never zooms below this: noise at rest stays small
        self.data: list[float] = []

    def set_data(self, values: list[float]) -> None:
        self.data = values
        width = max(1, self.size.width or _PLOT_POINTS)
        pts = _thin(values, width)
        if not pts:
            self.update("")
            return
        lo, hi = min(0.0, min(pts)), max(0.0, max(pts))
        span = max(hi - lo, self.min_span)
        levels = [round((v - lo) / span * self.rows * 8) for v in pts]
        lines = ["".join(_BLOCKS[min(8, max(0, lv - 8 * r))] for lv in levels) for r in reversed(range(self.rows))]
        self.update(Text("\n".join(lines), style="green"))


class ConsoleApp(App[None]):
    """``source`` is a :class:`~dmadrive.console.sources.ReplaySource`,
    :class:`~dmadrive.console.sources.TelemetrySource` or
    :class:`~dmadrive.console.sources.DemoSource`."""

    TITLE = "dmadrive console"
    CSS = """
    #plots { width: 2fr; }
    #side { width: 1fr; min-width: 34; }
    Plot { margin-bottom: 1; width: 1fr; }
    #plots Label { width: 1fr; height: 1; }
    .panel { border: round $accent; padding: 0 1; margin-bottom: 1; width: 1fr; }
    #controllers { height: 5; }
    #timing { height: 8; }
    #trial { height: 8; }
    #events { height: 10; border: round $accent; }
    """
    BINDINGS: ClassVar = [("q", "quit", "Quit")]
    ENABLE_COMMAND_PALETTE = False  # one key, q: nothing else to run from here

    def __init__(self, source: Any, refresh_hz: float = REFRESH_HZ) -> None:
        super().__init__()
        self.source = source
        self.state = ConsoleState()
        self.refresh_hz = refresh_hz
        self.ticks = 0
        self._events_shown = 0
        self._shown: dict[str, Any] = {}
        summary = getattr(source, "summary", None)
        if summary:
            self.state.set_result(summary)

    def compose(self) -> ComposeResult:
        yield Header()
        with Horizontal():
            with Vertical(id="plots"):
                for wid, title, span in (
                    ("force", "PRMS force, N", 20.0),
                    ("sun-speed", "sun speed, rad/s", 5.0),
                    ("ring-speed", "ring speed, rad/s", 5.0),
                    ("sun-current", "sun current, A", 0.5),
                    ("ring-current", "ring current, A", 0.5),
                ):
                    yield Label(title, id=f"{wid}-label")
                    yield Plot(id=wid, min_span=span)
            with Vertical(id="side"):
                yield Static(id="controllers", classes="panel")
                yield Static(id="timing", classes="panel")
                yield Static(id="trial", classes="panel")
        yield RichLog(id="events", max_lines=200, markup=False)
        yield Footer()

    def on_mount(self) -> None:
        self.sub_title = getattr(self.source, "description", "")
        self._timer = self.set_interval(1.0 / self.refresh_hz, self.tick)
        self.tick()

    def on_unmount(self) -> None:
        self._timer.stop()
        self.source.close()

    def _text(self, selector: str, text: str) -> None:
        # Only what changed is updated: an update costs a layout and a render of the widget,
        # most of the console's CPU at 10 Hz.
        if self._shown.get(selector) != text:
            self._shown[selector] = text
            self.query_one(selector, Static).update(text)

    def _plot(self, selector: str, values: list[float]) -> None:
        key = (len(values), values[-1] if values else None, values[0] if values else None)
        if self._shown.get(selector) != key:
            self._shown[selector] = key
            self.query_one(selector, Plot).set_data(values)

    def tick(self) -> None:
        """Take what the source has, redraw (called at ``refresh_hz``)."""
        st = self.state
        for topic, t_ns, body in self.source.poll():
            st.feed(topic, t_ns, body)
        if not self.screen.is_mounted or not self.query("#force"):
            return  # closing: the widgets are gone
        self.ticks += 1
        self._plot("#force", st.force.window())
        for role in ("sun", "ring"):
            self._plot(f"#{role}-speed", st.speed[role].window())
            self._plot(f"#{role}-current", st.current[role].window())
        self._text(
            "#force-label",
            f"PRMS force, N   now {_f(st.force.last)}   peak {_f(st.peak_force_n)}   observer {_f(st.estimate_n)}",
        )
        for role in ("sun", "ring"):
            self._text(f"#{role}-speed-label", f"{role} speed, rad/s   {_f(st.speed[role].last, '.2f')}")
            self._text(f"#{role}-current-label", f"{role} current, A   {_f(st.current[role].last, '.3f')}")
        self._text("#controllers", f"[b]controllers[/b]\nsun   {st.status['sun']}\nring  {st.status['ring']}")
        self._text(
            "#timing",
            f"[b]cycle timing[/b]\nrate      {_f(st.rate_hz, '.0f', ' Hz')}\ncycles    {st.cycles}\n"
            f"missed    {st.missed}\np99 react {_f(st.p99_latency_s * 1e6, '.0f', ' µs')}\n"
            f"bus load  {_f(st.bus_load() * 100, '.0f', ' %')}",
        )
        r = st.result
        model, peak, delay = (_num(r.get(k)) for k in ("model_peak_force_n", "peak_force_n", "detection_delay_s"))
        err = (peak - model) / model if model > 0 else math.nan
        self._text(
            "#trial",
            f"[b]trial[/b] {r.get('status', 'running')}\npeak      {_f(peak, '.1f', ' N')}\n"
            f"model     {_f(model, '.1f', ' N')}  ({_f(err * 100, '+.1f', ' %')})\n"
            f"detection {_f(delay * 1e3, '.1f', ' ms')}\n"
            f"source    {getattr(self.source, 'status', 'recorded')}",
        )
        log = self.query_one("#events", RichLog)
        fresh = min(st.events_total - self._events_shown, len(st.events))
        for level, message in list(st.events)[len(st.events) - fresh :] if fresh > 0 else []:
            log.write(Text(message, style=_LEVEL_STYLE.get(level, "")))
        self._events_shown = st.events_total
