"""Wire-level fault injection for the simulated bench: lost and late frames, error frames,
bus-off. Deterministic for a given seed.

Controller faults (over-current, over-temperature, a silent controller) are injected on
the simulated controllers themselves (``SimController.inject_fault``, ``set_silent``);
serial faults on the PRMS device (``PrmsFaults``). :class:`FaultPlan` gathers the three
so that tests, the config's ``[sim.faults]`` section and ``dmadrive sim serve`` use one API.
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import can

# SocketCAN error-frame classes (linux/can/error.h), as python-can reports them in the
# arbitration id of an error frame.
CAN_ERR_CRTL = 0x00000004
CAN_ERR_PROT = 0x00000008
CAN_ERR_BUSOFF = 0x00000040


def error_frame(error_class: int, now_s: float) -> can.Message:
    return can.Message(
        timestamp=now_s, arbitration_id=error_class, is_error_frame=True, is_extended_id=False, dlc=8, data=bytes(8)
    )


@dataclass
class WireFaults:
    """Faults between the simulated controllers and the wire.

    ``drop_rate`` — probability that any frame (either direction) is lost.
    ``drop_ids`` — arbitration ids whose frames are all lost (a controller's FEEDBACK id
    makes that controller look silent on the wire while it keeps running).
    ``drop_next`` — arbitration id → how many of its next frames to lose (exact faults).
    ``delay_s`` — arbitration id → extra delay of its frames toward the host.
    ``error_frame_every`` — put an error frame on the wire after every N frames (0 = never).
    ``bus_off`` — nothing passes in either direction; one bus-off error frame is reported.
    ``duplicate_every`` — every N-th frame toward the host whose id is in ``cycle_ids`` is sent
    again with the next tick's frames: the host sees that cycle's counter twice, the second
    time one cycle late (0 = never).
    ``reorder_every`` — every N-th such frame is held back and sent after the next tick's
    frames: the host sees cycle k+1 before cycle k (0 = never).
    ``cycle_ids`` — the frames the two faults above act on (the FEEDBACK ids; set by the plan).
    :meth:`error_burst` — put N error frames on the wire at once, with the next frames.
    """

    seed: int = 0
    drop_rate: float = 0.0
    drop_ids: set[int] = field(default_factory=set)
    drop_next: dict[int, int] = field(default_factory=dict)
    delay_s: dict[int, float] = field(default_factory=dict)
    error_frame_every: int = 0
    bus_off: bool = False
    duplicate_every: int = 0
    reorder_every: int = 0
    cycle_ids: set[int] = field(default_factory=set)
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0
    error_frames: int = 0
    _rng: random.Random = field(init=False, repr=False)
    _held: list[tuple[float, int, can.Message]] = field(default_factory=list, init=False, repr=False)
    _seq: itertools.count = field(default_factory=itertools.count, init=False, repr=False)
    _frames_seen: int = field(default=0, init=False, repr=False)
    _bus_off_reported: bool = field(default=False, init=False, repr=False)
    #: frames the duplicate/reorder faults send after the next tick's own frames
    _carry: list[can.Message] = field(default_factory=list, init=False, repr=False)
    _cycle_frames_seen: int = field(default=0, init=False, repr=False)
    _burst: int = field(default=0, init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)

    @property
    def inactive(self) -> bool:
        """No fault configured: frames pass untouched (frames held by an earlier delay
        still leave through :meth:`release`). Read per call, since faults may be injected
        while running; a new fault field belongs here."""
        return not (
            self.bus_off
            or self.drop_ids
            or self.drop_next
            or self.drop_rate > 0.0
            or self.delay_s
            or self.error_frame_every > 0
            or self.duplicate_every > 0
            or self.reorder_every > 0
            or bool(self._carry)
            or self._burst > 0
        )

    def error_burst(self, n: int) -> None:
        """``n`` error frames (protocol errors, as a disturbed bus gives) go out with the next
        frames toward the host."""
        self._burst += n

    def set_bus_off(self, on: bool = True) -> None:
        self.bus_off = on
        self._bus_off_reported = False

    def _lost(self, frame: can.Message) -> bool:
        if self.bus_off:
            return True
        aid = frame.arbitration_id
        if aid in self.drop_ids:
            return True
        n = self.drop_next.get(aid, 0)
        if n > 0:
            self.drop_next[aid] = n - 1
            return True
        return self.drop_rate > 0.0 and self._rng.random() < self.drop_rate

    def to_host(self, frames: Iterable[can.Message], now_s: float, tick: bool = False) -> list[can.Message]:
        """Frames from the controllers as they reach the wire (lost ones removed, late ones held).
        ``tick``: these are a SYNC tick's frames (the duplicate/reorder faults send what they
        held back after them, one cycle late)."""
        if self.inactive:
            # No wire fault configured (the usual bench): every frame goes out now.
            out: list[can.Message] = list(frames)
            for f in out:
                f.timestamp = now_s
            return out
        out = []
        # what an earlier tick held back: sent after this tick's own frames (not what this one holds)
        carried, self._carry = (self._carry, []) if tick else ([], self._carry)
        if self.bus_off and not self._bus_off_reported:
            self._bus_off_reported = True
            self.error_frames += 1
            out.append(error_frame(CAN_ERR_BUSOFF, now_s))
        if self._burst > 0:
            self.error_frames += self._burst
            out.extend(error_frame(CAN_ERR_PROT, now_s) for _ in range(self._burst))
            self._burst = 0
        for f in frames:
            if self._lost(f):
                self.dropped += 1
                continue
            delay = self.delay_s.get(f.arbitration_id, 0.0)
            if delay > 0:
                self.delayed += 1
                heapq.heappush(self._held, (now_s + delay, next(self._seq), f))
                continue
            if tick and self._reordered_or_duplicated(f):
                continue
            f.timestamp = now_s
            out.append(f)
            out.extend(self._maybe_error_frame(now_s))
        # the host gets an old cycle's counter after the new one's
        for f in carried:
            f.timestamp = now_s
            out.append(f)
        return out

    def _reordered_or_duplicated(self, frame: can.Message) -> bool:
        """Apply the duplicate/reorder faults to one frame toward the host; True when the frame
        is held back (sent with the next tick's frames instead of now)."""
        if frame.arbitration_id not in self.cycle_ids or not (self.duplicate_every or self.reorder_every):
            return False
        self._cycle_frames_seen += 1
        n = self._cycle_frames_seen
        if self.reorder_every and n % self.reorder_every == 0:
            self.reordered += 1
            self._carry.append(frame)
            return True
        if self.duplicate_every and n % self.duplicate_every == 0:
            self.duplicated += 1
            self._carry.append(
                can.Message(
                    arbitration_id=frame.arbitration_id,
                    is_extended_id=frame.is_extended_id,
                    dlc=frame.dlc,
                    data=bytes(frame.data),
                )
            )
        return False

    def from_host(self, frame: can.Message, now_s: float) -> bool:
        """True when a host frame reaches the controllers."""
        if self._lost(frame):
            self.dropped += 1
            return False
        return True

    def release(self, now_s: float) -> list[can.Message]:
        """Held (late) frames whose delay has passed."""
        out = []
        while self._held and self._held[0][0] <= now_s:
            t, _, f = heapq.heappop(self._held)
            f.timestamp = t
            out.append(f)
        return out

    def next_release_s(self) -> float | None:
        return self._held[0][0] if self._held else None

    def _maybe_error_frame(self, now_s: float) -> Sequence[can.Message]:
        if self.error_frame_every <= 0:
            return ()
        self._frames_seen += 1
        if self._frames_seen % self.error_frame_every:
            return ()
        self.error_frames += 1
        return (error_frame(CAN_ERR_PROT, now_s),)
