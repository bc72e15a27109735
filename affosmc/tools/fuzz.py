"""Frames for fuzzing the daemon's supervision and step: random and structure-aware, seeded.

``FrameFuzzer(seed).frame()`` returns one frame-like object (mostly ``can.Message``) of a
randomly chosen kind:

- ``random``: random standard or extended ID, DLC 0..8, random payload and flags;
- ``own_random``: random payload of the right length on one of the supervised IDs (CRC
  right by chance 1 in 256);
- ``valid_wild``: right ID and DLC, a CRC that is right and an in-sequence counter over a
  random payload: any raw value, the extremes of every signal's range included (the sensors and
  VehicleMotion: speeds not valid, not available, implausibly high or jumping);
- ``valid_extreme``: the same with every value at the raw minimum, maximum or zero;
- ``wrong_dlc``: right ID, a CRC right for the data, but a length other than the DBC's, or a
  DLC field that disagrees with the data;
- ``counter_walk``: a good frame whose counter repeats, jumps or walks backwards;
- ``status_wild``: DamperStatus with a good CRC and steps 9..15, fault flags set;
- ``flags``: remote, error (random error class and data) or extended frames on our IDs;
- ``not_a_frame``: objects that are no frame at all (None, a string, a frame with data None).

Used by ``benchmarks/fuzz_supervision.py`` (≥ 1 000 000 frames) and the Hypothesis property
test of the suite (``tests/test_supervision_fuzz.py``).
"""

from __future__ import annotations

import logging
import random
from typing import Any

import can

from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.e2e import COUNTER_MODULO, profile2_crc

LOG = logging.getLogger(__name__)

KINDS = ("random", "own_random", "valid_wild", "valid_extreme", "wrong_dlc", "counter_walk", "status_wild",
         "flags", "not_a_frame")
SUPERVISED = (registry.SENSOR_ACCEL, registry.SENSOR_STROKE, registry.DAMPER_STATUS, registry.VEHICLE_MOTION)
# The supervised messages whose values are measurements (valid_wild, valid_extreme).
VALUED = (registry.SENSOR_ACCEL, registry.SENSOR_STROKE, registry.VEHICLE_MOTION)


def _with_crc(data: bytearray, data_id: int) -> bytes:
    if data:
        data[0] = profile2_crc(data, data_id) if len(data) >= 2 else 0
    return bytes(data)


class FrameFuzzer:
    """Seeded source of fuzz frames (see the module doc); keeps one counter per supervised message."""

    def __init__(self, seed: int = 0, weights: dict[str, float] | None = None) -> None:
        self.rng = random.Random(seed)
        self.codecs = [FrameCodec(name) for name in SUPERVISED]
        self.valued = [c for c in self.codecs if c.name in VALUED]
        self.status = self.codecs[SUPERVISED.index(registry.DAMPER_STATUS)]
        self.counter = {c.frame_id: 0 for c in self.codecs}
        w = weights or {}
        self.kinds = list(KINDS)
        self.weights = [w.get(k, 1.0) for k in self.kinds]

    def frame(self, kind: str | None = None) -> Any:
        kind = kind or self.rng.choices(self.kinds, self.weights)[0]
        return getattr(self, f"_{kind}")()

    def _msg(self, arb: int, data: bytes, **kw: Any) -> can.Message:
        return can.Message(arbitration_id=arb, data=data, is_extended_id=kw.pop("is_extended_id", False),
                           check=False, **kw)

    def _next_counter(self, codec: FrameCodec) -> int:
        c = self.counter[codec.frame_id]
        self.counter[codec.frame_id] = (c + 1) % COUNTER_MODULO
        return c

    def _good(self, codec: FrameCodec, payload: bytearray, counter: int | None = None) -> can.Message:
        counter = self._next_counter(codec) if counter is None else counter
        payload[1] = (payload[1] & 0xF0) | (counter % COUNTER_MODULO)
        return self._msg(codec.frame_id, _with_crc(payload, codec.data_id))

    def _random(self) -> can.Message:
        rng = self.rng
        ext = rng.random() < 0.3
        arb = rng.randrange(0x20000000 if ext else 0x800)
        return self._msg(arb, rng.randbytes(rng.randint(0, 8)), is_extended_id=ext)

    def _own_random(self) -> can.Message:
        codec = self.rng.choice(self.codecs)
        return self._msg(codec.frame_id, self.rng.randbytes(codec.dlc))

    def _valid_wild(self) -> can.Message:
        codec = self.rng.choice(self.valued)
        return self._good(codec, bytearray(self.rng.randbytes(codec.dlc)))

    def _valid_extreme(self) -> can.Message:
        codec = self.rng.choice(self.valued)
        x = 0
        for f in codec.fields:  # these signals are Intel (little-endian) in this DBC
            raw = self.rng.choice((f.raw_min, f.raw_max, 0))
            x |= (raw & f.mask) << f.shift
        return self._good(codec, bytearray(x.to_bytes(codec.dlc, "little")))

    def _wrong_dlc(self) -> can.Message:
        rng = self.rng
        codec = rng.choice(self.codecs)
        length = rng.choice([n for n in range(9) if n != codec.dlc])
        data = _with_crc(bytearray(rng.randbytes(length)), codec.data_id)
        msg = self._msg(codec.frame_id, data)
        if rng.random() < 0.5:  # right length, a DLC field that says otherwise
            msg = self._good(codec, bytearray(rng.randbytes(codec.dlc)))
            msg.dlc = rng.choice([n for n in range(16) if n != codec.dlc])
        return msg

    def _counter_walk(self) -> can.Message:
        rng = self.rng
        codec = rng.choice(self.codecs)
        step = rng.choice((0, 0, -1, 2, 3, 5, 8, 15))
        self.counter[codec.frame_id] = (self.counter[codec.frame_id] + step) % COUNTER_MODULO
        return self._good(codec, bytearray(rng.randbytes(codec.dlc)))

    def _status_wild(self) -> can.Message:
        codec = self.status
        payload = bytearray(self.rng.randbytes(codec.dlc))
        payload[1] |= 0xF0  # ActualStepFL = 15 and the rest random
        return self._good(codec, payload)

    def _flags(self) -> can.Message:
        rng = self.rng
        codec = rng.choice(self.codecs)
        which = rng.randrange(3)
        if which == 0:
            return self._msg(codec.frame_id, b"", is_remote_frame=True, dlc=codec.dlc)
        if which == 1:
            return self._msg(rng.randrange(0x200), rng.randbytes(rng.randint(0, 8)), is_error_frame=True)
        return self._msg(codec.frame_id, bytes(self._good(codec, bytearray(rng.randbytes(codec.dlc))).data),
                         is_extended_id=True)

    def _not_a_frame(self) -> Any:
        which = self.rng.randrange(3)
        if which == 0:
            return None
        if which == 1:
            return "not a frame"
        msg = self._msg(self.codecs[0].frame_id, b"")
        msg.data = None  # type: ignore[assignment]
        return msg
