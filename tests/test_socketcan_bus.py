"""SocketCAN tier: python-can on a real Linux vcan0.

These tests need the kernel's vcan; on a kernel without CAN they skip.  Run them with

    tools/vcan-vm.sh run "$PWD" .venv/bin/python -m pytest -m socketcan

which boots a Debian kernel with vcan0 up (see docs/vcan-vm.md).  They pin down the kernel and
python-can behaviour the daemon relies on, in particular the `is_rx` quirk: on vcan every frame is
created on the local host, so python-can reports ``is_rx=False`` even for frames sent by another
socket or process.  The daemon must therefore never use ``is_rx`` to tell its own frames from the
emulator's/ECU's: it keeps ``receive_own_messages=False`` (the default) and selects what it reads
by arbitration ID with kernel filters (``can_filters``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import select
import time
from collections.abc import Iterator

import pytest

can = pytest.importorskip("can")

CHANNEL = "vcan0"
HAVE_VCAN = os.path.exists(f"/sys/class/net/{CHANNEL}")

pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(
        not HAVE_VCAN,
        reason=f"no {CHANNEL} (/sys/class/net/{CHANNEL} absent): this kernel has no vcan; "
        'run via tools/vcan-vm.sh run "$PWD" .venv/bin/python -m pytest -m socketcan',
    ),
]

# Generous: under the VM's software emulation Python runs 15-30x slower than on the host.
RX_TIMEOUT = 5.0
# How long to wait to conclude that a frame will NOT arrive.  vcan hands a sent frame to the
# receiving sockets within the kernel's softirq, microseconds after send(); this is only a margin.
SILENCE = 0.3


def _bus(**kwargs: object) -> can.BusABC:
    return can.Bus(interface="socketcan", channel=CHANNEL, **kwargs)


@pytest.fixture
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    a, b = _bus(), _bus()
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def _readable(bus: can.BusABC, timeout: float) -> bool:
    """True if the bus's raw socket has a frame queued (i.e. the kernel let one through)."""
    r, _, _ = select.select([bus.socket], [], [], timeout)
    return bool(r)


def _msg(arb_id: int, data: bytes, extended: bool = False) -> can.Message:
    return can.Message(arbitration_id=arb_id, data=data, is_extended_id=extended)


def test_two_buses_exchange_frames_both_ways(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    a.send(_msg(0x123, b"\x01\x02\x03"))
    got = b.recv(timeout=RX_TIMEOUT)
    assert got is not None
    assert (got.arbitration_id, bytes(got.data), got.is_extended_id) == (0x123, b"\x01\x02\x03", False)
    assert got.channel == CHANNEL

    b.send(_msg(0x1ABCDE00, b"\xde\xad\xbe\xef", extended=True))
    got = a.recv(timeout=RX_TIMEOUT)
    assert got is not None
    assert (got.arbitration_id, bytes(got.data), got.is_extended_id) == (
        0x1ABCDE00,
        b"\xde\xad\xbe\xef",
        True,
    )


def test_frames_arrive_in_send_order(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    for i in range(50):
        a.send(_msg(0x200, i.to_bytes(2, "little")))
    seen = []
    for _ in range(50):
        m = b.recv(timeout=RX_TIMEOUT)
        assert m is not None
        seen.append(int.from_bytes(m.data, "little"))
    assert seen == list(range(50))


def test_kernel_filter_drops_unwanted_ids() -> None:
    tx = _bus()
    rx = _bus(can_filters=[{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}])
    try:
        # python-can handed the filter to the kernel (CAN_RAW_FILTER), so it does not filter again.
        assert rx._is_filtered is True
        for arb_id in (0x100, 0x201, 0x300, 0x7FF):
            tx.send(_msg(arb_id, b"\x00"))
        tx.send(_msg(0x200, b"\x00", extended=True))  # same number, 29-bit: not a match
        # Nothing reached the socket at all: the kernel dropped the frames, not python-can.
        assert not _readable(rx, SILENCE)
        assert rx.recv(timeout=SILENCE) is None

        tx.send(_msg(0x200, b"\x42"))
        assert _readable(rx, RX_TIMEOUT)
        got = rx.recv(timeout=RX_TIMEOUT)
        assert got is not None
        assert (got.arbitration_id, bytes(got.data)) == (0x200, b"\x42")
        assert rx.recv(timeout=SILENCE) is None
    finally:
        tx.shutdown()
        rx.shutdown()


def test_kernel_mask_filter_selects_an_id_range() -> None:
    tx = _bus()
    rx = _bus(can_filters=[{"can_id": 0x300, "can_mask": 0x7F0, "extended": False}])  # 0x300..0x30F
    try:
        for arb_id in (0x2FF, 0x300, 0x305, 0x30F, 0x310, 0x700):
            tx.send(_msg(arb_id, b""))
        got = []
        while (m := rx.recv(timeout=SILENCE)) is not None:
            got.append(m.arbitration_id)
        assert got == [0x300, 0x305, 0x30F]
    finally:
        tx.shutdown()
        rx.shutdown()


def test_filter_without_extended_key_matches_both_id_lengths() -> None:
    """python-can only adds CAN_EFF_FLAG to the mask when the filter has an "extended" key:
    without it, 0x200 matches the 11-bit and the 29-bit frame alike."""
    tx = _bus()
    rx = _bus(can_filters=[{"can_id": 0x200, "can_mask": 0x7FF}])
    try:
        tx.send(_msg(0x200, b"\x01"))
        tx.send(_msg(0x200, b"\x02", extended=True))
        got = []
        while (m := rx.recv(timeout=SILENCE)) is not None:
            got.append((m.arbitration_id, m.is_extended_id))
        assert got == [(0x200, False), (0x200, True)]
    finally:
        tx.shutdown()
        rx.shutdown()


def test_own_frames_not_received_by_default(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    a.send(_msg(0x321, b"\x01"))
    assert b.recv(timeout=RX_TIMEOUT) is not None  # the frame was on the bus...
    assert a.recv(timeout=SILENCE) is None  # ...but the sender does not see it (receive_own_messages=False)


def test_is_rx_is_false_for_frames_from_another_socket_on_vcan(
    pair: tuple[can.BusABC, can.BusABC],
) -> None:
    """The quirk: python-can derives is_rx from MSG_DONTROUTE ("created on the local host"),
    and on vcan every frame is.  A frame from *another* socket therefore reports is_rx=False,
    exactly like an echo of one's own frame; on a real bus a remote node's frame reports True.
    The daemon must not use is_rx to classify frames; it filters by ID instead."""
    a, b = pair
    a.send(_msg(0x111, b"\x01"))
    got = b.recv(timeout=RX_TIMEOUT)
    assert got is not None
    assert got.is_rx is False


def test_own_echo_is_indistinguishable_by_is_rx() -> None:
    """With receive_own_messages=True the echo of one's own frame and a peer's frame both come
    back with is_rx=False: is_rx cannot separate them on vcan."""
    me = _bus(receive_own_messages=True)
    peer = _bus()
    try:
        me.send(_msg(0x0A0, b"own"))
        echo = me.recv(timeout=RX_TIMEOUT)
        peer.send(_msg(0x0B0, b"peer"))
        other = me.recv(timeout=RX_TIMEOUT)
        assert echo is not None and other is not None
        assert (echo.arbitration_id, other.arbitration_id) == (0x0A0, 0x0B0)
        assert echo.is_rx is other.is_rx is False
    finally:
        me.shutdown()
        peer.shutdown()


def _echo_process(ready: mp.synchronize.Event, n: int) -> None:
    """Separate process: answer each 0x100 frame with 0x101 carrying the same data."""
    with _bus(can_filters=[{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}]) as bus:
        ready.set()
        for _ in range(n):
            m = bus.recv(timeout=RX_TIMEOUT * 4)
            if m is None:
                os._exit(1)
            bus.send(_msg(0x101, bytes(m.data)))


def test_round_trip_between_two_processes() -> None:
    n = 100
    ctx = mp.get_context("fork")  # fork: no re-import in the child (slow under emulation)
    ready = ctx.Event()
    proc = ctx.Process(target=_echo_process, args=(ready, n), daemon=True)
    proc.start()
    try:
        assert ready.wait(RX_TIMEOUT * 4), "echo process did not start"
        with _bus(can_filters=[{"can_id": 0x101, "can_mask": 0x7FF, "extended": False}]) as bus:
            t0 = time.monotonic()
            for i in range(n):
                bus.send(_msg(0x100, i.to_bytes(4, "little")))
                r = bus.recv(timeout=RX_TIMEOUT)
                assert r is not None, f"no echo for frame {i}"
                assert (r.arbitration_id, int.from_bytes(r.data, "little")) == (0x101, i)
            assert time.monotonic() - t0 < 60
        proc.join(RX_TIMEOUT * 4)
        assert proc.exitcode == 0
    finally:
        if proc.is_alive():
            proc.kill()


def test_periodic_send_via_bcm(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """send_periodic on socketcan uses the kernel's broadcast manager (can-bcm)."""
    a, b = pair
    task = a.send_periodic(_msg(0x400, b"\x55"), period=0.05)
    try:
        seen = 0
        deadline = time.monotonic() + 10
        while seen < 5 and time.monotonic() < deadline:
            m = b.recv(timeout=RX_TIMEOUT)
            if m is not None and m.arbitration_id == 0x400:
                seen += 1
        assert seen >= 5
    finally:
        task.stop()
