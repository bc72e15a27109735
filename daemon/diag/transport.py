"""ISO-TP (ISO 15765-2) for the UDS server, fed by the daemon loop's own frames.

The loop is the only place that touches the bus: it hands every diagnostic frame to
:meth:`IsoTpPort.put` and sends what :meth:`IsoTpPort.take_frames` returns. In between,
``can-isotp``'s non-threaded :class:`isotp.TransportLayerLogic` runs on those queues
(``process()`` never blocks: its receive function pops the inbox, its transmit function
appends to the outbox). The inbox is bounded: under a flood the oldest frames are dropped
and counted, so the work per loop pass is bounded too. A long request comes in blocks of
``BLOCK_FRAMES`` consecutive frames, each after a flow control frame of ours, so it fits the inbox.

Functional requests (``0x7DF``) are single frames only (ISO 15765-2 §9.6.2); they are
unpacked here and answered on the physical response ID.

The receive timers N_Cr (a tester's next consecutive frame) and N_Bs (its flow control frame)
run on the bus's time as the loop has read it (:class:`BusClock`), not on the time the loop
gets round to a frame: a loop that falls behind (a backlog of sensor frames in the socket)
does not take a tester's frame that was on the bus in time for a late one. A frame is judged
at its bus time (``frame_time``: its bus timestamp, the receive time when it has none or one
not to be trusted); between frames the clock is the newest bus time the loop has read while it
reads a backlog, else the loop's clock. A timer started by a frame received starts at that
frame's bus time, one started by a frame of ours (our flow control, first frame, a block's last
consecutive frame) at the pass's time, when it goes out. All of it on the controller's clock,
so in slow motion (``run.time_scale``) the timers stretch with the daemon's other bounds.
can-isotp's own pacing (STmin between our consecutive frames, the rate limit) stays on its clock.
"""

from __future__ import annotations

import collections
import importlib.metadata
import logging
import time
from collections.abc import Callable
from typing import Any

import can
import isotp
from isotp.tools import Timer

from affosmc.daemon.diag.server import MAX_RESPONSE_BYTES
from affosmc.dbc.registry import DiagIds

LOG = logging.getLogger(__name__)

INBOX_FRAMES = 64  # frames kept between two loop passes; older ones are dropped under a flood
BLOCK_FRAMES = INBOX_FRAMES // 2  # consecutive frames a tester sends per flow control frame (ISO 15765-2 BS)
# Longer requests are refused with a flow-control overflow. The longest request this ECU takes is
# the calibration write (DID 0x0200: 3 + 8 bytes a gain, 127 gains at this limit).
MAX_REQUEST_BYTES = 1024
PADDING = 0xCC  # frames are padded to 8 bytes
ISOTP_LOGGER = f"{__name__}.isotp"  # can-isotp logs every bad frame as a warning: counted instead, see errors
logging.getLogger(ISOTP_LOGGER).setLevel(logging.ERROR)

PARAMS: dict[str, Any] = {
    "stmin": 0,  # ms the tester waits between consecutive frames to us
    # The tester sends this many consecutive frames, then waits for our next flow control frame, which
    # goes out once the loop has taken them: a long request (the calibration write is 70-150 frames)
    # never outruns the bounded inbox, however long the loop's diagnostic budget keeps it waiting.
    "blocksize": BLOCK_FRAMES,
    "tx_padding": PADDING,
    "tx_data_min_length": 8,
    "max_frame_size": MAX_REQUEST_BYTES,
    "rx_flowcontrol_timeout": 1000,  # ms (N_Bs)
    "rx_consecutive_frame_timeout": 1000,  # ms (N_Cr)
    "blocking_send": False,
    "logger_name": ISOTP_LOGGER,
    # Answers go out at most at 100 kbit/s (a fifth of the bus) averaged over 4 ms: a long answer's
    # consecutive frames are spread over the loop's passes instead of sent in one.
    "rate_limit_enable": True,
    "rate_limit_max_bitrate": 100_000,
    "rate_limit_window_size": 0.004,
}


def paced_s(n_bytes: int) -> float:
    """s the transport's pacing takes to send an answer of ``n_bytes`` (8-byte frames at the rate limit):
    a single frame up to 7 bytes, else a first frame of 6 and consecutive frames of 7 each."""
    frames = 1 if n_bytes <= 7 else 1 + -(-(n_bytes - 6) // 7)
    return frames * 8 * 8 / PARAMS["rate_limit_max_bitrate"]


def single_frame_payload(data: bytes) -> bytes | None:
    """The payload of an ISO-TP single frame (classical CAN), or None when it is not one."""
    if not data:
        return None
    pci, length = data[0] >> 4, data[0] & 0x0F
    if pci != 0 or not 1 <= length <= len(data) - 1 or length > 7:
        return None
    return bytes(data[1: 1 + length])


FUNCTIONAL_REQUESTS = 8  # functional requests kept between two passes (the oldest dropped beyond)
PENDING_REQUESTS = 8  # complete physical requests kept between two passes (the oldest dropped beyond)
# can-isotp's receive timers, N_Cr and N_Bs (TransportLayerLogic attributes), run on the bus clock.
# timer_tx_stmin is not one of them: it paces our own consecutive frames, on can-isotp's clock.
RX_TIMERS = ("timer_rx_cf", "timer_rx_fc")


class IsoTpIncompatibleError(RuntimeError):
    """The installed can-isotp does not keep its receive timers where the port runs them on the bus clock."""


class BusClock:
    """The clock of the port's ISO-TP receive timers: s on the controller's clock (see the module doc).

    ``now_s`` is what a timer is judged on: the bus time of the frame being processed, else the
    pass's bus time (the newest the loop has read while it reads a backlog, else the loop's clock).
    A timer started while a received frame is processed (``receiving``) starts at that frame's bus
    time; any other start is for a frame of ours and starts at ``pass_s``, when that frame goes out.
    """

    def __init__(self, now_s: float) -> None:
        self.now_s = now_s
        self.pass_s = now_s
        self.receiving = False

    def start_s(self) -> float:
        return self.now_s if self.receiving else self.pass_s


class BusClockTimer(Timer):
    """can-isotp's :class:`Timer` on a :class:`BusClock` instead of ``time.perf_counter_ns``.

    Every method the transport layer calls is this class's own, so a can-isotp whose Timer reads
    its clock elsewhere cannot take it back. Times are kept in ns, as Timer's.
    """

    def __init__(self, clock: BusClock, timeout: float) -> None:
        self.clock = clock
        super().__init__(timeout)

    def set_timeout(self, timeout: float) -> None:
        self.timeout = int(timeout * 1e9)

    def start(self, timeout: float | None = None) -> None:
        if timeout is not None:
            self.set_timeout(timeout)
        self.start_time = round(self.clock.start_s() * 1e9)

    def stop(self) -> None:
        self.start_time = None

    def is_stopped(self) -> bool:
        return self.start_time is None

    def elapsed_ns(self) -> int:
        """ns since the start on the bus clock; 0 when stopped or when the clock is not there yet (a frame
        read behind a backlog that was on the bus before a frame of ours went out)."""
        if self.start_time is None:
            return 0
        return max(0, round(self.clock.now_s * 1e9) - self.start_time)

    def elapsed(self) -> float:
        return self.elapsed_ns() / 1e9

    def remaining_ns(self) -> int:
        return 0 if self.start_time is None else max(0, self.timeout - self.elapsed_ns())

    def remaining(self) -> float:
        return self.remaining_ns() / 1e9

    def is_timed_out(self) -> bool:
        return self.start_time is not None and (self.elapsed_ns() > self.timeout or self.timeout == 0)


def _rx_timer(name: str) -> property:
    """A receive timer attribute of :class:`_BusClockLogic`: can-isotp assigns a fresh Timer at every
    (re)start (``_start_rx_cf_timer``, ``_start_rx_fc_timer``, ``load_params``); each is taken over as a
    :class:`BusClockTimer` with its timeout (and started on the bus clock if it came started)."""

    def get(self: _BusClockLogic) -> Timer:
        try:
            timer: Timer = self.__dict__[name]
        except KeyError:
            raise AttributeError(name) from None
        return timer

    def put(self: _BusClockLogic, timer: Timer) -> None:
        if not isinstance(timer, BusClockTimer):
            own = BusClockTimer(self.bus_clock, timer.timeout / 1e9)
            if timer.start_time is not None:
                own.start()
            timer = own
        self.__dict__[name] = timer

    return property(get, put)


class _BusClockLogic(isotp.TransportLayerLogic):
    """can-isotp's non-threaded logic with N_Cr and N_Bs on a :class:`BusClock`.

    The attributes and the one method this relies on are checked at construction
    (:class:`IsoTpIncompatibleError`); ``tests/test_diag_server.py`` pins the behaviour.
    """

    timer_rx_cf = _rx_timer("timer_rx_cf")
    timer_rx_fc = _rx_timer("timer_rx_fc")

    def __init__(self, clock: BusClock, **kwargs: Any) -> None:
        self.bus_clock = clock
        if not callable(getattr(isotp.TransportLayerLogic, "_process_rx", None)):
            raise IsoTpIncompatibleError(f"can-isotp {_isotp_version()}: TransportLayerLogic has no _process_rx")
        super().__init__(**kwargs)
        for name in RX_TIMERS:
            if not isinstance(self.__dict__.get(name), BusClockTimer):
                raise IsoTpIncompatibleError(f"can-isotp {_isotp_version()}: TransportLayerLogic sets no {name} "
                                             "Timer; its receive timers cannot run on the bus clock")

    def _process_rx(self, msg: isotp.CanMessage) -> Any:
        """One received frame (a timer started meanwhile starts at its bus time)."""
        self.bus_clock.receiving = True
        try:
            return super()._process_rx(msg)
        finally:
            self.bus_clock.receiving = False


def _isotp_version() -> str:
    try:
        return importlib.metadata.version("can-isotp")
    except importlib.metadata.PackageNotFoundError:
        return "(version unknown)"


class IsoTpPort:
    """One ISO-TP endpoint of the ECU over the loop's frames (see the module doc)."""

    def __init__(self, ids: DiagIds, inbox_frames: int = INBOX_FRAMES,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.ids = ids
        self.clock = clock  # s, the times of a put or process called without them (the loop always gives them)
        self._inbox: collections.deque[tuple[can.Message, float]] = collections.deque()
        self._inbox_frames = inbox_frames
        self._outbox: list[can.Message] = []
        self.functional: collections.deque[bytes] = collections.deque(maxlen=FUNCTIONAL_REQUESTS)
        self.dropped = 0  # frames dropped because the inbox was full, functional requests beyond the last 8
        self.busy_dropped = 0  # complete requests dropped: more than PENDING_REQUESTS waited (a flooding tester)
        self.errors = 0  # ISO-TP protocol errors (timeouts, wrong sequence, overflow)
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=ids.physical_response,
                                rxid=ids.physical_request)
        self.bus_clock = BusClock(clock())
        self._idle_s = self.bus_clock.now_s  # the pass's bus time (process), the clock once the inbox is empty
        self.tl = _BusClockLogic(self.bus_clock, rxfn=self._rx, txfn=self._tx, address=address,
                                 error_handler=self._error, params=PARAMS)

    @property
    def frame_ids(self) -> tuple[int, ...]:
        return (self.ids.physical_request, self.ids.functional_request)

    def put(self, msg: can.Message, bus_s: float | None = None) -> None:
        """A received diagnostic frame (from the loop), on the bus at ``bus_s`` (``frame_time``, the
        controller's clock; default ``clock()``)."""
        if msg.arbitration_id == self.ids.functional_request:
            payload = single_frame_payload(bytes(msg.data))
            if payload is not None:
                if len(self.functional) == FUNCTIONAL_REQUESTS:
                    self.dropped += 1  # the oldest goes
                self.functional.append(payload)
            return
        if len(self._inbox) >= self._inbox_frames:
            self._inbox.popleft()
            self.dropped += 1
        self._inbox.append((msg, self.clock() if bus_s is None else bus_s))

    @property
    def busy(self) -> bool:
        """Frames to process, or a transfer in progress."""
        return bool(self._inbox) or self.tl.is_rx_active() or self.tl.transmitting()

    def process(self, now_s: float | None = None, bus_s: float | None = None) -> None:
        """Run ISO-TP on the inbox: a pass at ``now_s`` (the loop's clock; default ``clock()``), when the
        frames it sends go out. ``bus_s``: while the loop reads a backlog, the newest bus time it has read
        (the receive timers' clock between frames); None when it is caught up (then ``now_s`` is)."""
        now = self.clock() if now_s is None else now_s
        clock = self.bus_clock
        clock.pass_s = now
        clock.now_s = now if bus_s is None else bus_s
        self._idle_s = clock.now_s
        self.tl.process(rx_timeout=0.0)
        while self.tl.rx_queue.qsize() > PENDING_REQUESTS:  # more than a tester can have asked and waited for
            self.tl.recv(block=False)  # the oldest goes
            self.busy_dropped += 1

    def request(self) -> bytes | None:
        """The next complete physical request, or None."""
        data = self.tl.recv(block=False)
        return None if data is None else bytes(data)

    def queued_answers(self) -> int:
        """Answers queued and not yet sent, the one being sent (or held back by the pacing) included."""
        tl = self.tl
        sending = tl.tx_state != tl.TxState.IDLE or tl.tx_standby_msg is not None
        return tl.tx_queue.qsize() + (1 if sending else 0)

    def send(self, payload: bytes) -> None:
        """Queue a response (sent by the next ``process``); ValueError when it is longer than ISO-TP carries
        (the server answers 0x14 instead: never a cut answer)."""
        if len(payload) > MAX_RESPONSE_BYTES:
            raise ValueError(f"a {len(payload)}-byte answer: ISO-TP carries {MAX_RESPONSE_BYTES} bytes at most")
        self.tl.send(payload)

    def take_frames(self) -> list[can.Message]:
        out, self._outbox = self._outbox, []
        return out

    def _rx(self, _timeout: float) -> isotp.CanMessage | None:
        """The next frame of the inbox; the receive timers' clock is its bus time until the next one, and the
        pass's bus time once the inbox is empty."""
        if not self._inbox:
            self.bus_clock.now_s = self._idle_s
            return None
        msg, self.bus_clock.now_s = self._inbox.popleft()
        return isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=len(msg.data), data=bytes(msg.data),
                                extended_id=False)

    def _tx(self, msg: isotp.CanMessage) -> None:
        self._outbox.append(can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data),
                                        is_extended_id=False, dlc=len(msg.data)))

    def _error(self, exc: Exception) -> None:
        self.errors += 1
        LOG.debug("ISO-TP: %s", exc)
