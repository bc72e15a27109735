"""Fault injection at the emulator's bus edge: transforms of the outgoing frames of one tick.

Faults never touch the physics: the plant, the stepper and the sensors run as in a healthy
car, and only what leaves the emulator is altered, after the codec has encoded it. Each fault
is active in ``[start_s, start_s + duration_s)`` of scenario time (``duration_s`` None = until
the end). ``FaultInjector.apply(t_s, frames, dt_s)`` takes the frames one tick would send (``can.Message``,
the one frame type of every bus edge) and returns the frames to put on the bus; it never opens a
bus, so every kind is tested offline.

Kinds (``message`` is a DBC message name the emulator sends, or ``all``):

- ``drop``: the frames of ``message`` are not sent (e.g. SensorAccel for 50 ms).
- ``silence``: nothing at all is sent (default ``message: all``).
- ``bad_crc``: byte 0 (the E2E CRC) of ``message`` is inverted; with ``probability`` < 1 only
  that share of the frames, drawn from a generator seeded with ``seed`` (sporadic CRC errors).
  ``drop`` takes ``probability`` and ``seed`` the same way (sporadic losses).
- ``counter_freeze``: the alive counter of ``message`` stays at its value when the fault
  starts; the CRC is recomputed, so the receiver sees a valid frame with a repeated counter.
- ``counter_jump``: the counter is offset by ``jump`` (1..15, default 5) while active; CRC valid.
- ``implausible``: ``signal`` (a payload signal name, or ``all`` of the message's signals) is
  set to ``value`` (SI; default the DBC maximum, which the codec saturates to the largest raw
  value) and the frame is re-encoded with its own counter, so CRC and counter are valid.
- ``wrong_dlc``: the payload is cut (or zero-padded) to ``dlc`` bytes (default DLC - 1).
- ``garbage``: extra frames at ``rate_hz``; each is one of ``kinds``: ``random_id`` (random
  standard ID, random DLC and payload), ``own_id`` (random payload of the right DLC on one of
  our own IDs), ``error`` (an error frame), ``remote`` (a remote frame on one of our IDs),
  ``extended`` (a random 29-bit ID). Seeded: the same config gives the same garbage.
"""

from __future__ import annotations

import random
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.e2e import profile2_crc

KINDS = ("drop", "silence", "bad_crc", "counter_freeze", "counter_jump", "implausible", "wrong_dlc", "garbage")
GARBAGE_KINDS = ("random_id", "own_id", "error", "remote", "extended")
ALL = "all"

# Messages the emulator sends (the only ones a fault may name).
EMULATOR_MESSAGES = (registry.SENSOR_ACCEL, registry.SENSOR_STROKE, registry.DAMPER_STATUS, registry.VEHICLE_MOTION,
                     registry.EMU_TRUTH)

# Keys each kind takes besides kind, start_s and duration_s.
KIND_KEYS: dict[str, tuple[str, ...]] = {
    "drop": ("message", "probability", "seed"),
    "silence": ("message",),
    "bad_crc": ("message", "probability", "seed"),
    "counter_freeze": ("message",),
    "counter_jump": ("message", "jump"),
    "implausible": ("message", "signal", "value"),
    "wrong_dlc": ("message", "dlc"),
    "garbage": ("rate_hz", "kinds", "seed"),
}
DEFAULT_MESSAGE = {"silence": ALL, "garbage": ALL}  # every other kind needs ``message``


def frame(frame_id: int, data: bytes = b"", *, extended: bool = False, remote: bool = False,
          error: bool = False, dlc: int | None = None) -> can.Message:
    """A classical CAN frame as python-can carries it; a standard ID unless ``extended``.

    ``dlc`` None = ``len(data)`` (a remote frame has a DLC but no data). python-can's own
    default is an extended ID, which no frame of this bus has.
    """
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended, is_remote_frame=remote,
                       is_error_frame=error, dlc=dlc)


@dataclass
class Fault:
    """One configured fault (validated by ``affosmc.emulator.settings``)."""

    kind: str
    start_s: float = 0.0
    duration_s: float | None = None
    message: str = ALL
    jump: int = 5
    signal: str = ALL
    value: float | None = None
    dlc: int | None = None
    rate_hz: float = 100.0
    probability: float = 1.0  # share of the matching frames altered (drop, bad_crc)
    kinds: tuple[str, ...] = GARBAGE_KINDS
    seed: int = 0
    injected: int = 0  # frames altered, dropped or added so far
    _frozen: dict[int, int] = field(default_factory=dict, repr=False)

    def active(self, t_s: float) -> bool:
        """True while ``t_s`` (scenario time) is inside the fault's window."""
        if t_s < self.start_s - 1e-12:
            return False
        return self.duration_s is None or t_s < self.start_s + self.duration_s - 1e-12

    def matches(self, msg: can.Message, ids: Mapping[int, str]) -> bool:
        return self.message == ALL or ids.get(msg.arbitration_id) == self.message

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "message": self.message, "start_s": self.start_s,
                "duration_s": self.duration_s, "injected": self.injected}


def fault_from_mapping(entry: Mapping[str, Any]) -> Fault:
    """A Fault from a validated config entry (keys as in the config file)."""
    kind = str(entry["kind"])
    values: dict[str, Any] = {"kind": kind, "start_s": float(entry.get("start_s") or 0.0),
                              "duration_s": entry.get("duration_s"),
                              "message": entry.get("message") or DEFAULT_MESSAGE.get(kind, ALL)}
    for key in KIND_KEYS[kind]:
        if key != "message" and entry.get(key) is not None:
            values[key] = tuple(entry[key]) if key == "kinds" else entry[key]
    return Fault(**values)


class FaultInjector:
    """Applies a list of faults to the frames of each tick; counts what each one did."""

    def __init__(self, faults: Iterable[Fault], codecs: Mapping[str, FrameCodec] | None = None) -> None:
        self.faults = list(faults)
        self._codecs = dict(codecs) if codecs else {name: FrameCodec(name) for name in EMULATOR_MESSAGES}
        self._ids = {c.frame_id: name for name, c in self._codecs.items()}
        self._rng = {id(f): random.Random(f.seed) for f in self.faults}
        self._credit = {id(f): 0.0 for f in self.faults}

    def apply(self, t_s: float, frames: Sequence[can.Message], dt_s: float) -> list[can.Message]:
        """The frames to send at ``t_s`` instead of ``frames`` (one tick of ``dt_s``)."""
        out = list(frames)
        for fault in self.faults:
            if not fault.active(t_s):
                fault._frozen.clear()
                continue
            out = self._apply_one(fault, out, dt_s)
        return out

    def _apply_one(self, fault: Fault, frames: list[can.Message], dt_s: float) -> list[can.Message]:
        if fault.kind == "garbage":
            extra = self._garbage(fault, dt_s)
            fault.injected += len(extra)
            return frames + extra
        out: list[can.Message] = []
        for msg in frames:
            if msg.is_error_frame or msg.is_remote_frame or not fault.matches(msg, self._ids):
                out.append(msg)
                continue
            if fault.probability < 1.0 and self._rng[id(fault)].random() >= fault.probability:
                out.append(msg)
                continue
            fault.injected += 1
            if fault.kind in ("drop", "silence"):
                continue
            out.append(self._alter(fault, msg))
        return out

    def _alter(self, fault: Fault, msg: can.Message) -> can.Message:
        data = bytearray(msg.data)
        name = self._ids.get(msg.arbitration_id)
        if fault.kind == "bad_crc":
            data[0] ^= 0xFF
        elif fault.kind == "wrong_dlc":
            want = len(data) - 1 if fault.dlc is None else fault.dlc
            data = data[:want] + bytearray(max(0, want - len(data)))
        elif name is not None and len(data) >= 2:
            codec = self._codecs[name]
            if fault.kind == "counter_freeze":
                frozen = fault._frozen.setdefault(msg.arbitration_id, data[1] & 0x0F)
                data[1] = (data[1] & 0xF0) | frozen
            elif fault.kind == "counter_jump":
                data[1] = (data[1] & 0xF0) | (((data[1] & 0x0F) + fault.jump) % registry.COUNTER_MODULO)
            elif fault.kind == "implausible":
                data = bytearray(self._implausible(fault, codec, bytes(data)))
            data[0] = profile2_crc(data, codec.data_id)
        return frame(msg.arbitration_id, bytes(data), extended=msg.is_extended_id)

    @staticmethod
    def _implausible(fault: Fault, codec: FrameCodec, data: bytes) -> bytes:
        values, counter, _ok = codec.decode(data)
        for i, sig in enumerate(codec.signals):
            if fault.signal in (ALL, sig):
                values[i] = codec.max_si[i] if fault.value is None else fault.value
        return codec.encode(values, counter)

    def _garbage(self, fault: Fault, dt_s: float) -> list[can.Message]:
        key = id(fault)
        self._credit[key] += fault.rate_hz * dt_s
        count = int(self._credit[key] + 1e-9)
        self._credit[key] -= count
        rng = self._rng[key]
        own = sorted(self._codecs.values(), key=lambda c: c.frame_id)
        return [garbage_frame(rng, rng.choice(fault.kinds), own) for _ in range(count)]


def garbage_frame(rng: random.Random, kind: str, own: Sequence[FrameCodec]) -> can.Message:
    """One garbage frame of ``kind`` (see the module docstring)."""
    if kind == "random_id":
        dlc = rng.randint(0, 8)
        return frame(rng.randint(0, 0x7FF), rng.randbytes(dlc))
    if kind == "own_id":
        codec = rng.choice(own)
        return frame(codec.frame_id, rng.randbytes(codec.dlc))
    if kind == "error":
        return frame(0, b"", error=True)
    if kind == "remote":
        codec = rng.choice(own)
        return frame(codec.frame_id, b"", remote=True, dlc=codec.dlc)
    if kind == "extended":
        dlc = rng.randint(0, 8)
        return frame(rng.randint(0, 0x1FFFFFFF), rng.randbytes(dlc), extended=True)
    raise ValueError(f"unknown garbage kind {kind!r}; one of {', '.join(GARBAGE_KINDS)}")
