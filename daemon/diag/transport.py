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
"""

from __future__ import annotations

import collections
import logging
from typing import Any

import can
import isotp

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


class IsoTpPort:
    """One ISO-TP endpoint of the ECU over the loop's frames (see the module doc)."""

    def __init__(self, ids: DiagIds, inbox_frames: int = INBOX_FRAMES) -> None:
        self.ids = ids
        self._inbox: collections.deque[can.Message] = collections.deque()
        self._inbox_frames = inbox_frames
        self._outbox: list[can.Message] = []
        self.functional: collections.deque[bytes] = collections.deque(maxlen=FUNCTIONAL_REQUESTS)
        self.dropped = 0  # frames dropped because the inbox was full, functional requests beyond the last 8
        self.busy_dropped = 0  # complete requests dropped: more than PENDING_REQUESTS waited (a flooding tester)
        self.errors = 0  # ISO-TP protocol errors (timeouts, wrong sequence, overflow)
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=ids.physical_response,
                                rxid=ids.physical_request)
        self.tl = isotp.TransportLayerLogic(rxfn=self._rx, txfn=self._tx, address=address,
                                            error_handler=self._error, params=PARAMS)

    @property
    def frame_ids(self) -> tuple[int, ...]:
        return (self.ids.physical_request, self.ids.functional_request)

    def put(self, msg: can.Message) -> None:
        """A received diagnostic frame (from the loop)."""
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
        self._inbox.append(msg)

    @property
    def busy(self) -> bool:
        """Frames to process, or a transfer in progress."""
        return bool(self._inbox) or self.tl.is_rx_active() or self.tl.transmitting()

    def process(self) -> None:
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
        if not self._inbox:
            return None
        msg = self._inbox.popleft()
        return isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=len(msg.data), data=bytes(msg.data),
                                extended_id=False)

    def _tx(self, msg: isotp.CanMessage) -> None:
        self._outbox.append(can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data),
                                        is_extended_id=False, dlc=len(msg.data)))

    def _error(self, exc: Exception) -> None:
        self.errors += 1
        LOG.debug("ISO-TP: %s", exc)
