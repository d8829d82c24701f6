"""One motor controller on the bus, as the host sees it: state, faults, heartbeat, parameters.

A :class:`MotorController` listens on a :class:`~dmadrive.canbus.CanLink` for its node's
HEARTBEAT and PARAM_REPLY frames (the arbitration id says which node sent them, so only
its own frames are decoded) and keeps ``state``, ``faults`` and the time of the last
heartbeat current without anybody having to consume the frame stream. The per-cycle
frames (SYNC, FEEDBACK, COMMAND) belong to :class:`~dmadrive.actuator.Actuator`, which
drives both controllers as one device.

What the controller does with each request is firmware_proto/PROTOCOL.md's business; this
proxy sends the request, and for parameters waits for the reply with a timeout and says
clearly which node and parameter failed.
"""

from __future__ import annotations

import asyncio
from collections import deque
from dataclasses import dataclass
from typing import Literal

import can

from . import protocol
from .canbus import CanLink
from .errors import DmadriveError
from .protocol import ControllerState, Fault, FunctionCode, Param, StateRequestKind

Role = Literal["sun", "ring"]

DEFAULT_PARAM_TIMEOUT_S = 0.1
"""A PARAM_REPLY comes within one period of the request; 100 ms allows for a busy bus."""

DEFAULT_RETRIES = 2
"""Parameter requests sent again after a timeout: CAN retransmits a frame that was not
acknowledged, but a frame lost to a bus error, a full receive buffer or a bridge is lost."""


class MotorError(DmadriveError):
    """A controller did not do what was asked; the message names the node and its role."""


class ParamTimeout(MotorError, TimeoutError):
    """No PARAM_REPLY within the timeout."""


class ParamRejected(MotorError):
    """The controller answered ``ok = 0``: it refused the value and kept its own."""


class ArmRejected(MotorError):
    """The controller refused an ARM, or its read-back is not the arm that was sent."""


# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class HeartbeatLost:
    """No HEARTBEAT from ``node_id`` for longer than the heartbeat timeout."""

    node_id: int
    role: str
    silent_s: float


@dataclass(frozen=True, slots=True)
class StateChanged:
    """A HEARTBEAT reported a state other than the previous one (``previous`` None: first)."""

    node_id: int
    role: str
    previous: ControllerState | None
    state: ControllerState
    faults: Fault


@dataclass(frozen=True, slots=True)
class ControllerFaulted:
    """The controller entered FAULT (from its HEARTBEAT or its FEEDBACK status)."""

    node_id: int
    role: str
    faults: Fault


MotorEvent = HeartbeatLost | StateChanged | ControllerFaulted


# --------------------------------------------------------------------------- proxy


class MotorController:
    """Proxy of the controller at ``node_id``.

    :param heartbeat_timeout_s: silence after which :meth:`check_heartbeat` reports
        :class:`HeartbeatLost` (once per silence), s.
    :param param_timeout_s: default timeout of :meth:`get_param` / :meth:`set_param`, on
        the link's clock, s.

    Attributes kept current from the controller's HEARTBEATs: ``state`` (``None`` until
    the first one), ``faults``, ``protocol_version``, ``last_heartbeat_s`` (link clock),
    ``heartbeats`` (count).
    """

    def __init__(
        self,
        link: CanLink,
        node_id: int,
        role: Role,
        *,
        heartbeat_timeout_s: float = 0.5,
        param_timeout_s: float = DEFAULT_PARAM_TIMEOUT_S,
    ) -> None:
        if type(node_id) is not int or not 1 <= node_id <= protocol.MAX_NODE_ID:
            raise ValueError(f"node_id: must be an integer in [1, {protocol.MAX_NODE_ID}], got {node_id!r}")
        if not heartbeat_timeout_s > 0:
            raise ValueError(f"heartbeat_timeout_s: must be > 0, got {heartbeat_timeout_s}")
        if not param_timeout_s > 0:
            raise ValueError(f"param_timeout_s: must be > 0, got {param_timeout_s}")
        self.link = link
        self.node_id = node_id
        self.role: str = role
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.param_timeout_s = param_timeout_s
        self.state: ControllerState | None = None
        self.faults = Fault(0)
        self.protocol_version: int | None = None
        self.last_heartbeat_s: float | None = None
        self.heartbeats = 0
        self._created_s = link.clock.now()
        self._heartbeat_id = protocol.frame_id(FunctionCode.HEARTBEAT, node_id)
        self._reply_id = protocol.frame_id(FunctionCode.PARAM_REPLY, node_id)
        self._arm_reply_id = protocol.frame_id(FunctionCode.ARM_REPLY, node_id)
        self._arm_pending: asyncio.Future[protocol.ArmReply] | None = None
        self._pending: dict[Param, asyncio.Future[protocol.ParamReply]] = {}
        self._state_waiters: list[tuple[frozenset[ControllerState], asyncio.Future[ControllerState]]] = []
        self._events: deque[MotorEvent] = deque(maxlen=256)
        self._lost = False
        self._lock: asyncio.Lock | None = None
        self._remove_listener = link.add_listener(
            self._on_frame, ids=(self._heartbeat_id, self._reply_id, self._arm_reply_id)
        )

    def __repr__(self) -> str:
        state = self.state.name if self.state is not None else "unknown"
        return f"MotorController(node {self.node_id}, {self.role}, {state})"

    @property
    def name(self) -> str:
        """``node 1 (sun)``: how errors and logs name this controller."""
        return f"node {self.node_id} ({self.role})"

    def close(self) -> None:
        """Stop listening; pending parameter requests fail with :class:`MotorError`."""
        self._remove_listener()
        for param, fut in list(self._pending.items()):
            if not fut.done():
                fut.set_exception(MotorError(f"{self.name}: closed while waiting for {param.name}"))
        self._pending.clear()

    # ---------------------------------------------------------------- receiving

    def _on_frame(self, frame: can.Message) -> None:
        aid = frame.arbitration_id
        if aid != self._heartbeat_id and aid != self._reply_id and aid != self._arm_reply_id:
            return
        try:
            msg = protocol.decode(frame)
        except protocol.DecodeError:
            self.link.stats.decode_errors += 1
            return
        if isinstance(msg, protocol.Heartbeat):
            self._on_heartbeat(msg, frame.timestamp)
        elif isinstance(msg, protocol.ParamReply):
            fut = self._pending.get(msg.param)
            if fut is not None and not fut.done():
                fut.set_result(msg)
        elif isinstance(msg, protocol.ArmReply):
            arm = self._arm_pending
            if arm is not None and not arm.done():
                arm.set_result(msg)

    def _on_heartbeat(self, hb: protocol.Heartbeat, t: float) -> None:
        previous = self.state
        self.state = hb.state
        self.faults = hb.faults
        self.protocol_version = hb.protocol_version
        self.last_heartbeat_s = t
        self.heartbeats += 1
        self._lost = False
        if hb.state is not previous:
            self._events.append(StateChanged(self.node_id, self.role, previous, hb.state, hb.faults))
            if hb.state is ControllerState.FAULT:
                self._events.append(ControllerFaulted(self.node_id, self.role, hb.faults))
        if self._state_waiters:
            keep = []
            for states, fut in self._state_waiters:
                if fut.done():
                    continue
                if hb.state in states:
                    fut.set_result(hb.state)
                else:
                    keep.append((states, fut))
            self._state_waiters = keep

    def note_feedback_fault(self) -> None:
        """The FEEDBACK status said FAULT before any HEARTBEAT did (it comes every cycle,
        the heartbeat on change): report it now, the heartbeat will follow with the bits."""
        if self.state is not ControllerState.FAULT:
            self._events.append(ControllerFaulted(self.node_id, self.role, self.faults))
            self.state = ControllerState.FAULT

    def check_heartbeat(self, now_s: float | None = None) -> HeartbeatLost | None:
        """Report a heartbeat timeout once per silence (also queued in :meth:`take_events`)."""
        now = self.link.clock.now() if now_s is None else now_s
        last = self.last_heartbeat_s if self.last_heartbeat_s is not None else self._created_s
        silent = now - last
        if silent <= self.heartbeat_timeout_s or self._lost:
            return None
        self._lost = True
        ev = HeartbeatLost(self.node_id, self.role, silent)
        self._events.append(ev)
        return ev

    @property
    def online(self) -> bool:
        """Heard a heartbeat within the heartbeat timeout."""
        if self.last_heartbeat_s is None:
            return False
        return self.link.clock.now() - self.last_heartbeat_s <= self.heartbeat_timeout_s

    def take_events(self) -> list[MotorEvent]:
        """Events since the last call, oldest first."""
        if not self._events:
            return []
        out = list(self._events)
        self._events.clear()
        return out

    # ---------------------------------------------------------------- requests

    def request(self, kind: StateRequestKind) -> bool:
        """Send a STATE_REQUEST (enable, disable, clear faults) now; synchronous so that
        it works from a ``finally``. Returns whether python-can accepted the frame."""
        return self.link.send(protocol.encode(protocol.StateRequest(self.node_id, StateRequestKind(kind))))

    def enable(self) -> bool:
        return self.request(StateRequestKind.ENABLE)

    def disable(self) -> bool:
        return self.request(StateRequestKind.DISABLE)

    def clear_faults(self) -> bool:
        return self.request(StateRequestKind.CLEAR_FAULTS)

    async def wait_state(self, *states: ControllerState, timeout_s: float) -> ControllerState:
        """Wait until a HEARTBEAT reports one of ``states`` (returns at once if the last did).

        Raises :class:`MotorError` naming the node, the wanted and the last state on timeout.
        """
        wanted = frozenset(states)
        if self.state in wanted:
            return self.state
        fut: asyncio.Future[ControllerState] = asyncio.get_running_loop().create_future()
        self._state_waiters.append((wanted, fut))
        if not await self.link.wait(fut, timeout_s):
            fut.cancel()
            want = " or ".join(sorted(s.name for s in wanted))
            raise MotorError(f"{self.name}: not {want} within {_ms(timeout_s)}; {self._last_heard()}")
        return fut.result()

    def _last_heard(self) -> str:
        if self.state is None or self.last_heartbeat_s is None:
            return "never heard from it"
        ago = self.link.clock.now() - self.last_heartbeat_s
        faults = f", faults {_fault_names(self.faults)}" if self.faults else ""
        return f"last heartbeat {_ms(ago)} ago said {self.state.name}{faults}"

    async def get_param(self, param: Param, timeout_s: float | None = None, retries: int = DEFAULT_RETRIES) -> float:
        """Read one parameter (its unit is the name's suffix). Raises :class:`ParamTimeout`.

        ``timeout_s`` is per attempt; after a timeout the request is sent again up to
        ``retries`` times (reading and writing a parameter are idempotent)."""
        msg = protocol.ParamGet(self.node_id, Param(param))
        reply = await self._transact(Param(param), msg, "PARAM_GET", timeout_s, retries)
        return reply.value

    async def set_param(
        self, param: Param, value: float, timeout_s: float | None = None, retries: int = DEFAULT_RETRIES
    ) -> float:
        """Write one parameter and return the value the controller now holds (quantised
        by the DBC scaling). A value outside the DBC range raises
        :class:`~dmadrive.protocol.OutOfRange` before anything is sent; a refusal raises
        :class:`ParamRejected`; no reply, :class:`ParamTimeout` (timeout and retries as
        for :meth:`get_param`).
        """
        param = Param(param)
        msg = protocol.ParamSet(self.node_id, param, value)
        protocol.check_range(msg)
        reply = await self._transact(param, msg, "PARAM_SET", timeout_s, retries)
        if not reply.ok:
            raise ParamRejected(f"{self.name}: refused {param.name} = {value!r}; it keeps {reply.value!r}")
        return reply.value

    async def set_trial_speed_limit(
        self, speed_rad_s: float, timeout_s: float | None = None, retries: int = DEFAULT_RETRIES
    ) -> float:
        """Write this trial's speed envelope (|motor speed|, rad/s; PROTOCOL.md, "Envelope")
        and return the value the controller read back, which must not exceed what was asked
        (the DBC's 0.1 rad/s grid rounds; anything above would widen the envelope)."""
        held = await self.set_param(Param.TRIAL_SPEED_LIMIT_RAD_S, speed_rad_s, timeout_s, retries)
        if held > speed_rad_s + 0.05:  # half the wire resolution
            raise ArmRejected(f"{self.name}: trial speed limit read back as {held:g} rad/s, asked {speed_rad_s:g}")
        return held

    async def arm_cutoff(
        self, reference_cycle: int, cutoff_after: int, timeout_s: float | None = None, retries: int = DEFAULT_RETRIES
    ) -> protocol.ArmReply:
        """Arm the cut-off at SYNC ``reference_cycle + cutoff_after`` (``cutoff_after`` SYNCs
        after the reference, which must be a SYNC the controller has seen, at most 127
        cycles old; 0 disarms) and wait for its ARM_REPLY. Raises :class:`ArmRejected` if
        the controller refused it or read back another arm (a disarm reads back as
        0 + 0, not armed), :class:`ParamTimeout` if no
        reply came (sent again ``retries`` times: the same ARM is idempotent)."""
        msg = protocol.Arm(self.node_id, reference_cycle, cutoff_after)
        frame = protocol.encode(msg)  # a cut-off beyond 16 bits raises OutOfRange before sending
        if self._lock is None:
            self._lock = asyncio.Lock()
        timeout = self.param_timeout_s if timeout_s is None else timeout_s
        async with self._lock:
            fut: asyncio.Future[protocol.ArmReply] = asyncio.get_running_loop().create_future()
            self._arm_pending = fut
            try:
                for _ in range(retries + 1):
                    if not self.link.send(frame):
                        raise MotorError(f"{self.name}: could not send ARM: the bus refused the frame")
                    if await self.link.wait(fut, timeout):
                        break
                else:
                    raise ParamTimeout(f"{self.name}: no ARM_REPLY within {_ms(timeout)} ({retries + 1} attempts)")
            finally:
                self._arm_pending = None
                if not fut.done():
                    fut.cancel()
        reply = fut.result()
        if not reply.ok:
            raise ArmRejected(
                f"{self.name}: refused ARM at cycle {reference_cycle} + {cutoff_after} "
                f"(state {self.state.name if self.state is not None else 'unknown'})"
            )
        held = (reply.cycle, reply.cutoff_after, reply.armed)
        if held != ((reference_cycle, cutoff_after, True) if cutoff_after else (0, 0, False)):
            raise ArmRejected(
                f"{self.name}: ARM read back as cycle {reply.cycle} + {reply.cutoff_after} "
                f"(armed {reply.armed}), sent {reference_cycle} + {cutoff_after}"
            )
        return reply

    async def _transact(
        self, param: Param, msg: protocol.Message, what: str, timeout_s: float | None, retries: int
    ) -> protocol.ParamReply:
        timeout = self.param_timeout_s if timeout_s is None else timeout_s
        if retries < 0:
            raise ValueError(f"retries: must be >= 0, got {retries}")
        if self._lock is None:
            self._lock = asyncio.Lock()
        frame = protocol.encode(msg)
        # One request per controller at a time: a reply names its parameter but not its
        # request, so two requests in flight for one parameter could not be told apart.
        async with self._lock:
            fut: asyncio.Future[protocol.ParamReply] = asyncio.get_running_loop().create_future()
            self._pending[param] = fut
            try:
                for _ in range(retries + 1):
                    if not self.link.send(frame):
                        raise MotorError(f"{self.name}: could not send {what} {param.name}: the bus refused the frame")
                    if await self.link.wait(fut, timeout):
                        return fut.result()
                attempts = f" ({retries + 1} attempts)" if retries else ""
                raise ParamTimeout(
                    f"{self.name}: no PARAM_REPLY to {what} {param.name} within {_ms(timeout)}{attempts}"
                )
            finally:
                if self._pending.get(param) is fut:
                    del self._pending[param]
                if not fut.done():
                    fut.cancel()


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.3g} ms"


def _fault_names(faults: Fault) -> str:
    return "|".join(f.name or str(int(f)) for f in Fault if f & faults) or "none"
