"""The UDS server without a bus: time passed in, bytes in, bytes out (S3, NRC order, fuzz); the ISO-TP port's
receive timers on the bus times the daemon loop hands it (its turn run by hand, on a virtual bus)."""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import can
import isotp
import numpy as np
import pytest
from diag_rig import SECRET, write_secret
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from isotp.tools import Timer

from affosmc.base.laws import law_mode
from affosmc.daemon.diag import service, transport
from affosmc.daemon.diag.description import load
from affosmc.daemon.diag.server import MAX_DIDS_PER_READ, MAX_RESPONSE_BYTES
from affosmc.daemon.loop import RunOptions, Stats, Stop, Window, _Loop, core_from_settings
from affosmc.daemon.main import _reload_hook, start_diagnostics
from affosmc.daemon.reload import Reloader
from affosmc.daemon.settings import load_settings, parse_settings
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.firmware_model.params import GAIN_COLUMNS, P_LAW

DESC = load()


@pytest.fixture(scope="module")
def diag(tmp_path_factory: pytest.TempPathFactory) -> service.DiagService:
    tmp = tmp_path_factory.mktemp("diag")
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                               "diag": {"store": str(tmp / "diag.sqlite"),
                                        "secret_file": write_secret(tmp / "secret"), "security_attempts": 10}})
    ctl = core_from_settings(settings)
    svc = service.from_settings(settings, ctl, 0.0)
    yield svc
    svc.close()


def _settle(svc: service.DiagService, now_s: float, first: bytes | None) -> bytes | None:
    """The final answer: after a 0x78, poll until the store has committed."""
    if first is None or not (first[0] == 0x7F and first[2] == 0x78):
        return first
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        out = svc.server.poll(now_s)
        if out:
            return out[-1]
        time.sleep(0.001)
    raise AssertionError("no final answer after 0x78")


def ask(svc: service.DiagService, now_s: float, req: bytes, functional: bool = False) -> bytes | None:
    return _settle(svc, now_s, svc.server.handle(now_s, req, functional))


def test_s3_timeout_falls_back_to_the_default_session_and_locks(diag: service.DiagService) -> None:
    t = 100.0
    assert ask(diag, t, b"\x10\x03") == b"\x50\x03\x00\x32\x01\xf4"  # P2 50 ms, P2* 5000 ms
    seed = ask(diag, t, b"\x27\x01")
    assert seed is not None and len(seed) == 2 + DESC.seed_bytes
    assert ask(diag, t, b"\x27\x02" + service.compute_key(SECRET, seed[2:])) == b"\x67\x02"
    assert diag.server.unlocked
    diag.server.poll(t + DESC.s3_s - 0.1)
    assert ask(diag, t + DESC.s3_s - 0.1, b"\x3e\x80") is None  # TesterPresent keeps the session
    diag.server.poll(t + 2 * DESC.s3_s - 0.2)
    assert diag.server.session == 0x03
    diag.server.poll(t + 2 * DESC.s3_s + 0.1)
    assert diag.server.session == 0x01 and not diag.server.unlocked


def test_nrc_order_and_sequence(diag: service.DiagService) -> None:
    t = 200.0
    ask(diag, t, b"\x10\x01")
    assert ask(diag, t, b"\x27\x01") == b"\x7f\x27\x7f"  # security access only in the extended session
    ask(diag, t, b"\x10\x03")
    assert ask(diag, t, b"\x27\x02" + b"\x00" * 32) == b"\x7f\x27\x24"  # a key before a seed
    assert ask(diag, t, b"\x27\x05") == b"\x7f\x27\x12"
    assert ask(diag, t, b"\x27\x01\x00") == b"\x7f\x27\x13"
    assert ask(diag, t, b"\x10") == b"\x7f\x10\x13"
    assert ask(diag, t, b"\x2e\x02\x00") == b"\x7f\x2e\x13"
    assert ask(diag, t, b"\x2e\x02\x00" + b"\x00" * 8) == b"\x7f\x2e\x33"  # locked before the length check
    assert ask(diag, t, b"\x31\x01\x02\x01") == b"\x7f\x31\x33"
    assert ask(diag, t, b"\x31\x04\x02\x01") == b"\x7f\x31\x12"
    assert ask(diag, t, b"\x31\x01\x99\x99") == b"\x7f\x31\x31"
    assert ask(diag, t, b"\x14\xff\xff") == b"\x7f\x14\x13"
    assert ask(diag, t, b"\x14\x12\x34\x56") == b"\x7f\x14\x31"
    assert ask(diag, t, b"\x14\xff\xff\xff") == b"\x54"  # after a 0x78 while the store commits
    assert ask(diag, t, b"\x19\x01\x08") == b"\x59\x01\x7f\x01\x00\x00"  # none confirmed after the clear
    assert ask(diag, t, b"\x11\x81") == b"\x7f\x11\x12"  # hard reset (suppressed or not) is not supported
    ask(diag, t, b"\x10\x01")


# --- fuzz ---------------------------------------------------------------------------------------

KNOWN_SIDS = [0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x2E, 0x31, 0x3E]
DIDS = [*DESC.dids, 0x0000, 0xFFFF]


def structured() -> st.SearchStrategy[bytes]:
    did = st.sampled_from(DIDS).map(lambda d: d.to_bytes(2, "big"))
    tail = st.binary(max_size=120)
    return st.one_of(
        st.binary(min_size=0, max_size=40),
        st.tuples(st.sampled_from(KNOWN_SIDS), st.integers(0, 255), tail).map(lambda t: bytes(t[:2]) + t[2]),
        st.tuples(st.just(0x22), st.lists(did, max_size=20)).map(lambda t: bytes((t[0],)) + b"".join(t[1])),
        st.tuples(st.just(0x2E), did, tail).map(lambda t: bytes((t[0],)) + t[1] + t[2]),
        st.tuples(st.just(0x27), st.sampled_from([1, 2, 3, 0x41, 0x81]), tail).map(
            lambda t: bytes(t[:2]) + t[2]),
        st.tuples(st.just(0x31), st.integers(0, 4), st.sampled_from([0x0201, 0x0202, 0x0000]), tail).map(
            lambda t: bytes(t[:2]) + t[2].to_bytes(2, "big") + t[3]),
        st.sampled_from([b"\x10\x03", b"\x10\x01", b"\x27\x01", b"\x3e\x00", b"\x11\x03"]),
    )


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(requests=st.lists(st.tuples(structured(), st.booleans()), min_size=1, max_size=8))
def test_fuzzed_requests_never_crash_and_never_change_calibration_locked(
        diag: service.DiagService, requests: list[tuple[bytes, bool]]) -> None:
    params = diag.ctl.params.copy()
    version = diag.versions.active
    t = 1000.0
    for req, functional in requests:
        t += 0.01
        resp = ask(diag, t, req, functional)
        assert not diag.server.unlocked
        if resp is not None:
            assert resp[0] in (0x7F, req[0] + 0x40)
            assert resp[:1] != b"\x7f" or resp[2] != 0x10, f"internal error on {req.hex()}"
    np.testing.assert_array_equal(diag.ctl.params, params)
    assert diag.versions.active == version
    diag.server.handle(t, b"\x10\x01")
    diag.actuator_abort()


@pytest.mark.parametrize(("end", "why"), [
    (lambda d: d.session_ended(), "session ended"),
    (lambda d: d.soft_reset(), "ECU reset"),
    (lambda d: d._actuator_step(1000.0), "a sensor message timed out"),  # no sensor frame has come
])
def test_an_aborted_actuator_test_logs_why_and_releases_every_corner(
        diag: service.DiagService, caplog: pytest.LogCaptureFixture, end: object, why: str) -> None:
    diag.actuator = service.ActuatorTest(state=1, corner=2, phase=1, phase_start_s=999.9)
    diag.ctl.step_override[2] = 8.0
    with caplog.at_level("INFO", logger=service.LOG.name):
        end(diag)  # type: ignore[operator]
    assert diag.actuator.state == 4
    assert np.all(diag.ctl.step_override == -1.0)
    assert f"actuator test RL aborted in phase 2 of 3: {why}" in caplog.text


def test_the_calibration_write_of_every_gain_fits_the_transport() -> None:
    """WriteDataByIdentifier of DID 0x0200 (SID, DID, 8 bytes a gain) is the longest request: every
    gain the controller has must fit it, or the tester's write ends in a flow-control overflow."""
    spec = DESC.did("calibration_gains")
    assert spec.size == 8 * len(set(GAIN_COLUMNS) - {"failsafe_step"})  # every gain, f64 each
    longest = 3 + max(d.size for d in DESC.dids.values())
    assert longest == 3 + spec.size <= transport.MAX_REQUEST_BYTES, (
        f"DID 0x{spec.id:04X} write is {3 + spec.size} bytes, the ISO-TP limit {transport.MAX_REQUEST_BYTES}")
    # the port takes a request as long as the limit, in blocks that fit its inbox, and refuses one
    # byte more with a flow-control overflow
    assert _reassembled(transport.MAX_REQUEST_BYTES) is True
    assert _reassembled(transport.MAX_REQUEST_BYTES + 1) is False


def _reassembled(n: int) -> bool:
    """A request of ``n`` bytes sent as a tester does: a first frame, then blocks of consecutive frames,
    each after a flow control frame of the port, each block put whole before the port runs (as a burst
    between two loop passes would arrive). True when the port reassembled it, False when it refused it."""
    port = transport.IsoTpPort(registry.diag_ids())
    ids = port.ids
    payload = bytes((0x2E, 0x02, 0x00)) + bytes(i % 251 for i in range(n - 3))
    port.put(_can(ids.physical_request, bytes((0x10 | n >> 8, n & 0xFF)) + payload[:6]))
    port.process()
    chunks = [payload[pos: pos + 7] for pos in range(6, n, 7)]
    sent = 0
    while sent < len(chunks):
        (fc,) = port.take_frames()
        assert fc.arbitration_id == ids.physical_response
        if fc.data[0] == 0x32:  # overflow: abort
            return False
        assert fc.data[0] == 0x30 and fc.data[1] == transport.BLOCK_FRAMES  # continue to send, block size
        block = chunks[sent: sent + transport.BLOCK_FRAMES]
        for k, chunk in enumerate(block, start=sent):
            port.put(_can(ids.physical_request, bytes((0x20 | (k + 1) % 16,)) + chunk))
        sent += len(block)
        port.process()
    assert port.take_frames() == []  # no flow control after the last block
    assert port.request() == payload and port.errors == 0 and port.dropped == 0
    return True


def _can(arbitration_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data.ljust(8, b"\xcc"), is_extended_id=False)


def test_a_calibration_write_after_a_reload_keeps_the_reloaded_law(tmp_path: Path) -> None:
    """SIGHUP to another law, then a calibration write: the write builds on the law running now."""
    tmp = tmp_path
    cfg = tmp / "d.yaml"
    base = (f"bus: {{interface: virtual, channel: x}}\n"
            f"diag: {{store: {tmp}/diag.sqlite, secret_file: {write_secret(tmp / 'secret')}}}\n")
    cfg.write_text(base + "controller: {law: skyhook-adaptive}\n")
    settings = load_settings(cfg)
    ctl = core_from_settings(settings)
    svc = service.from_settings(settings, ctl, 0.0, config_path=str(cfg))
    try:
        cfg.write_text(base + "controller: {law: passive-hard}\n")
        notifier = type("Quiet", (), {"reloading": lambda self: None, "ready": lambda self: None})()
        _reload_hook(Reloader(str(cfg), settings), notifier, svc)(ctl)
        reloaded = float(ctl.params[0, P_LAW])
        assert svc._law_values()["law"] == int(law_mode("passive-hard"))  # DID active_law tells the new law
        did = DESC.did("calibration_gains").id.to_bytes(2, "big")
        current = ask(svc, 1.0, b"\x22" + did)
        assert current is not None and current[0] == 0x62
        assert ask(svc, 1.0, b"\x10\x03") is not None
        seed = ask(svc, 1.0, b"\x27\x01")
        assert seed is not None
        assert ask(svc, 1.0, b"\x27\x02" + service.compute_key(SECRET, seed[2:])) == b"\x67\x02"
        assert ask(svc, 1.0, b"\x2e" + did + current[3:]) == b"\x6e" + did
        assert float(ctl.params[0, P_LAW]) == reloaded  # not the law the daemon started with
    finally:
        svc.close()


def test_a_tester_that_floods_without_waiting_for_answers_is_dropped_not_queued(tmp_path: Path) -> None:
    """A tester that does not wait: at most a few answers queue behind the pacing and a few requests wait; the
    oldest beyond are dropped and counted, so the answers never pile up."""
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                               "diag": {"store": str(tmp_path / "diag.sqlite")}})
    svc = service.from_settings(settings, core_from_settings(settings), 0.0)
    ids = registry.diag_ids()
    tester_present = can.Message(arbitration_id=ids.physical_request, data=b"\x02\x3e\x00\xcc\xcc\xcc\xcc\xcc",
                                 is_extended_id=False)
    answered = 0
    try:
        for n in range(200):
            t = 1.0 + n * 0.001
            for _ in range(10):  # ten requests a pass: a tester that does not wait for its answers
                svc.on_frame(t, tester_present)
            answered += sum(f.arbitration_id == ids.physical_response for f in svc.poll(t))
            assert svc.port.queued_answers() <= service.MAX_QUEUED_ANSWERS
            assert svc.port.tl.rx_queue.qsize() <= transport.PENDING_REQUESTS
        assert answered + svc.port.queued_answers() == svc.server.requests > 0  # every request handled is answered
        assert svc.server.requests + svc.port.busy_dropped + svc.port.dropped + svc.port.tl.rx_queue.qsize() == 2000
        assert svc.port.busy_dropped > 0
        # a tester that waits for each answer loses nothing
        def answers(t: float) -> list[bytes]:
            """Poll a sample period apart (each with its budget) until the request is answered and sent."""
            got: list[bytes] = []
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:  # the transport paces its frames on its own clock
                got += [bytes(f.data[:3]) for f in svc.poll(t) if f.arbitration_id == ids.physical_response]
                if got and not svc.port.tl.transmitting():
                    return got
                t += 0.002
                time.sleep(0.001)
            raise AssertionError(f"no answer sent within 5 s (got {got})")

        t, deadline = 2.0, time.monotonic() + 5.0
        while svc.port.busy or svc.port.tl.rx_queue.qsize():  # what the flood left: answered, sent or dropped
            assert time.monotonic() < deadline
            svc.poll(t)
            t += 0.002
            time.sleep(0.001)
        before = svc.port.busy_dropped
        for n in range(20):
            t = 3.0 + n
            svc.on_frame(t, tester_present)
            assert answers(t) == [b"\x02\x7e\x00"]
        assert svc.port.busy_dropped == before
    finally:
        svc.close()


def test_a_functional_request_beside_a_physical_one_is_answered_too(tmp_path: Path) -> None:
    """TesterPresent on the functional ID (a keep-alive) in the same pass as a physical request: both served."""
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                               "diag": {"store": str(tmp_path / "diag.sqlite")}})
    svc = service.from_settings(settings, core_from_settings(settings), 0.0)
    ids = registry.diag_ids()
    try:
        svc.on_frame(1.0, can.Message(arbitration_id=ids.physical_request, data=b"\x02\x3e\x00\xcc\xcc\xcc\xcc\xcc",
                                      is_extended_id=False))
        svc.on_frame(1.0, can.Message(arbitration_id=ids.functional_request, data=b"\x02\x3e\x00\xcc\xcc\xcc\xcc\xcc",
                                      is_extended_id=False))
        got: list[bytes] = []
        t, deadline = 1.0, time.monotonic() + 5.0
        while len(got) < 2 and time.monotonic() < deadline:  # the transport paces its frames on its own clock
            got += [bytes(f.data[:3]) for f in svc.poll(t) if f.arbitration_id == ids.physical_response]
            t += 0.002
            time.sleep(0.001)
        assert got == [b"\x02\x7e\x00"] * 2 and svc.server.requests == 2
        assert svc.port.busy_dropped == svc.port.dropped == 0
    finally:
        svc.close()


def test_a_loop_statistics_read_serves_the_p99_of_the_latest_stats_line_and_computes_none(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """DID 0x0110 on the loop thread: no percentile of the 65 536-sample windows per request; the p99
    figures are those the latest stats line computed. A request repeating a DID reads it once."""
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                               "diag": {"store": str(tmp_path / "diag.sqlite")}})
    ctl = core_from_settings(settings)
    stats = Stats()
    size = len(stats.processing_s._ring)
    for k in range(size):
        stats.processing_s.add((k % 1000) * 1e-6)
        stats.jitter_s.add((k % 100) * 1e-6)
    svc = service.from_settings(settings, ctl, 0.0, stats)
    spec = DESC.did("loop_statistics")
    did = spec.id.to_bytes(2, "big")
    try:
        stats.as_dict(ctl)  # a stats line
        expected = [round(stats.processing_p99_s * 1e6), round(stats.jitter_p99_s * 1e6)]
        assert expected == pytest.approx([np.percentile(np.arange(size) % n, 99) for n in (1000, 100)], rel=0.011)
        percentiles: list[float] = []
        real = Window.percentile
        monkeypatch.setattr(Window, "percentile", lambda self, q: percentiles.append(q) or real(self, q))
        reads: list[int] = []
        read_did = svc.read_did
        monkeypatch.setattr(svc, "read_did", lambda d: reads.append(d) or read_did(d))
        resp = svc.server.handle(1.0, b"\x22" + did * MAX_DIDS_PER_READ)
        assert resp is not None and resp[0] == 0x62
        records = [resp[1 + n * (2 + spec.size): 1 + (n + 1) * (2 + spec.size)] for n in range(MAX_DIDS_PER_READ)]
        assert len(resp) == 1 + MAX_DIDS_PER_READ * (2 + spec.size) and len(set(records)) == 1
        assert records[0][:2] == did
        values = spec.decode(records[0][2:])
        assert [values["processing_p99_us"], values["jitter_p99_us"]] == expected
        assert percentiles == [] and reads == [spec.id]  # one read, no percentile
        # the next stats line's figures are the next reads' figures
        for _ in range(size):
            stats.jitter_s.add(500e-6)
        assert spec.decode(svc.read_did(spec.id))["jitter_p99_us"] == expected[1]
        stats.as_dict(ctl)
        assert spec.decode(svc.read_did(spec.id))["jitter_p99_us"] == 500
    finally:
        svc.close()


def _answer_frames(svc: service.DiagService, t: float, request: bytes) -> list[bytes]:
    """The frames on the physical response ID for a single-frame ``request``, poll by poll a sample period
    apart, the tester's flow control given after a first frame, until the answer is sent."""
    ids = registry.diag_ids()
    svc.on_frame(t, _can(ids.physical_request, bytes((len(request),)) + request))
    got: list[bytes] = []
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        for f in svc.poll(t):
            if f.arbitration_id == ids.physical_response:
                got.append(bytes(f.data))
                if f.data[0] >> 4 == 1:  # a first frame: continue to send, no block size
                    svc.on_frame(t, _can(ids.physical_request, b"\x30\x00\x00"))
        if got and not svc.port.busy:
            return got
        t += 0.002
        time.sleep(0.001)
    raise AssertionError(f"no answer sent within 5 s (got {got})")


def test_an_answer_longer_than_its_share_of_p2_is_preceded_by_response_pending(tmp_path: Path) -> None:
    """A tester times P2 to the end of the answer (udsoncan does): the calibration gains' 595 bytes take
    about 55 ms at the transport's 100 kbit/s, longer than the announced P2 (50 ms). Such an answer gets a
    0x78 first, so the tester waits P2* for it; short answers come without."""
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                               "diag": {"store": str(tmp_path / "diag.sqlite")}})
    svc = service.from_settings(settings, core_from_settings(settings), 0.0)
    gains = DESC.did("calibration_gains")
    try:
        assert transport.paced_s(3 + gains.size) > DESC.p2_s  # the case this is about
        frames = _answer_frames(svc, 1.0, b"\x22" + gains.id.to_bytes(2, "big"))
        assert frames[0] == bytes.fromhex("03 7f 22 78 cc cc cc cc")
        n = 3 + gains.size
        assert frames[1][:5] == bytes((0x10 | n >> 8, n & 0xFF, 0x62)) + gains.id.to_bytes(2, "big")
        assert len(frames) == 2 + -(-(n - 6) // 7)  # the whole answer follows
        short = _answer_frames(svc, 2.0, b"\x22\xf1\x90")
        assert short[0][:5] == bytes.fromhex("10 14 62 f1 90") and b"\x7f\x22\x78" not in b"".join(short)
        assert transport.paced_s(20) <= DESC.p2_s * service.LONG_ANSWER_P2
    finally:
        svc.close()


def test_the_longest_answer_ends_within_p2_star_after_its_response_pending() -> None:
    """The longest answer ISO-TP carries on classical CAN (4095 bytes) is paced within P2* (after its 0x78)."""
    assert transport.paced_s(MAX_RESPONSE_BYTES) + DESC.p2_s <= DESC.p2_star_s


def test_a_keep_alive_while_a_write_is_pending_is_not_answered(tmp_path: Path) -> None:
    """A tester keeps the session with TesterPresent (suppressed, often functional) while it waits for a
    write's final answer: it restarts S3 and gets no answer, or the tester would take an answer on the
    physical response ID (0x21) for the write's. Functional requests get no 0x21; a physical request does."""
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                               "diag": {"store": str(tmp_path / "diag.sqlite")}})
    svc = service.from_settings(settings, core_from_settings(settings), 0.0)
    server = svc.server
    try:
        assert server.handle(1.0, b"\x14\xff\xff\xff") == b"\x7f\x14\x78"
        assert server.pending is not None  # until a poll finds the commit (a second 0x78 at 3.0)
        assert server.handle(1.2, b"\x3e\x80", functional=True) is None
        assert server.last_request_s == 1.2  # S3 restarts
        assert server.handle(1.4, b"\x3e\x80") is None
        assert server.handle(1.6, b"\x3e\x00", functional=True) is None
        assert server.handle(1.6, b"\x22\xf1\x90", functional=True) is None
        assert server.handle(1.6, b"\x22\xf1\x90") == b"\x7f\x22\x21"  # a physical request: busy
        assert server.handle(1.6, b"\x3e\x00") == b"\x7f\x3e\x21"
        assert _settle(svc, 1.6, b"\x7f\x14\x78") == b"\x54"  # the write's answer, nothing in between
        assert server.pending is None
        assert server.handle(1.8, b"\x3e\x00", functional=True) == b"\x7e\x00"  # answered again
    finally:
        svc.close()


def test_a_functional_keep_alive_while_a_write_is_pending_sends_no_frame(tmp_path: Path) -> None:
    """The same on the bus: 3E 80 on the functional ID while a DTC clear is pending puts nothing on the
    physical response ID; the clear's final answer comes next."""
    settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                               "diag": {"store": str(tmp_path / "diag.sqlite")}})
    svc = service.from_settings(settings, core_from_settings(settings), 0.0)
    ids = registry.diag_ids()
    try:
        svc.on_frame(1.0, _can(ids.physical_request, b"\x04\x14\xff\xff\xff"))
        got: list[bytes] = []
        t = 1.0
        while not got:  # the 0x78 (the frames go out a pass or two later, as the budget allows)
            got += [bytes(f.data) for f in svc.poll(t) if f.arbitration_id == ids.physical_response]
            t += 0.002
        assert got == [bytes.fromhex("03 7f 14 78 cc cc cc cc")] and svc.server.pending is not None
        svc.on_frame(t, _can(ids.functional_request, b"\x02\x3e\x80"))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and len(got) < 2:
            got += [bytes(f.data) for f in svc.poll(t) if f.arbitration_id == ids.physical_response]
            t += 0.002
            time.sleep(0.001)
        assert got[1:] == [bytes.fromhex("01 54 cc cc cc cc cc cc")] and svc.server.requests == 2
    finally:
        svc.close()


def test_a_read_whose_answer_is_longer_than_iso_tp_carries_is_refused_with_response_too_long(
        diag: service.DiagService, monkeypatch: pytest.MonkeyPatch) -> None:
    """ISO-TP on classical CAN carries 4095 bytes: a ReadDataByIdentifier whose answer would be longer
    gets 0x14 (responseTooLong), before anything is read, instead of an answer cut short."""
    gains = DESC.did("calibration_gains")
    did = gains.id.to_bytes(2, "big")
    fits = (MAX_RESPONSE_BYTES - 1) // (2 + gains.size)  # 6 records of 602 bytes
    ok = ask(diag, 1.0, b"\x22" + did * fits)
    assert ok is not None and ok[0] == 0x62 and len(ok) == 1 + fits * (2 + gains.size) <= MAX_RESPONSE_BYTES
    reads: list[int] = []
    read_did = diag.read_did
    monkeypatch.setattr(diag, "read_did", lambda d: reads.append(d) or read_did(d))
    assert ask(diag, 1.0, b"\x22" + did * (fits + 1)) == b"\x7f\x22\x14"
    assert ask(diag, 1.0, b"\x22" + did * MAX_DIDS_PER_READ) == b"\x7f\x22\x14"
    assert ask(diag, 1.0, b"\x22" + did * (fits + 1), functional=True) == b"\x7f\x22\x14"  # not one of the silent
    assert reads == []
    assert DESC.nrcs[0x14] == "responseTooLong"


def test_the_transport_sends_the_longest_answer_whole_and_refuses_a_longer_one() -> None:
    port = transport.IsoTpPort(registry.diag_ids())
    port.send(b"\x62" + bytes(MAX_RESPONSE_BYTES - 1))
    port.process()
    (first,) = port.take_frames()
    assert bytes(first.data[:2]) == bytes((0x10 | MAX_RESPONSE_BYTES >> 8, MAX_RESPONSE_BYTES & 0xFF))
    with pytest.raises(ValueError, match="4096-byte answer"):
        port.send(bytes(MAX_RESPONSE_BYTES + 1))


# --- the ISO-TP receive timers on the bus's time ------------------------------------------------------------
# N_Cr (a tester's next consecutive frame) and N_Bs (its flow control) are 1 s. The loop reads frames late
# when it falls behind (a backlog of sensor frames in the socket); a frame's bus timestamp (time.time() base,
# as SocketCAN stamps it) says when it was on the bus. These tests run the loop's turn by hand: ``now`` is
# the loop's clock when it reads a frame, a frame's age on the wall clock is time.time() - its timestamp.

N_CR_S = transport.PARAMS["rx_consecutive_frame_timeout"] / 1000
N_BS_S = transport.PARAMS["rx_flowcontrol_timeout"] / 1000
READ_8 = b"\x22" + bytes.fromhex("F187 F189 F18C F190 0100 0101 0102 0103")  # 17 bytes: a first frame, 2 CFs


class _LoopDiag:
    """The daemon loop's turn (``_Loop.frame``, then ``_Loop.send_due``, as ``serve`` runs them) with the
    real diagnostic service attached, on a virtual bus with a tester's bus beside it."""

    def __init__(self, tmp_path: Path, time_scale: float = 1.0) -> None:
        channel = f"diag-clock-{uuid.uuid4().hex}"
        settings = parse_settings({"bus": {"interface": "virtual", "channel": channel},
                                   "diag": {"store": str(tmp_path / "diag.sqlite")}})
        self.ctl = core_from_settings(settings)
        self.svc = service.from_settings(settings, self.ctl, 0.0)
        self.port = self.svc.port
        self.ids = registry.diag_ids()
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.tester = can.Bus(interface="virtual", channel=channel)
        self.loop = _Loop(self.bus, self.ctl, RunOptions(attachment=self.svc, time_scale=time_scale,
                                                         stats_interval_s=3600), Stop(), Stats())
        self.answer: list[bytes] = []  # the frames on the physical response ID, but flow control frames
        self._seen = 0  # of them, the ones finish() has looked at (a first frame: the tester's flow control)
        self.flow_controls = 0

    def __enter__(self) -> _LoopDiag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.svc.close()
        self.bus.shutdown()
        self.tester.shutdown()

    def request(self, data: bytes, age_s: float | None = 0.0) -> can.Message:
        """A frame of the tester, ``age_s`` of wall time on the bus before now (None: no timestamp)."""
        stamp = 0.0 if age_s is None else time.time() - age_s
        return can.Message(arbitration_id=self.ids.physical_request, data=data.ljust(8, b"\xcc"),
                           is_extended_id=False, timestamp=stamp)

    def sensor(self, age_s: float, counter: int = 0) -> can.Message:
        """A SensorAccel frame (alone: no sample set, no step), ``age_s`` of wall time old."""
        codec = FrameCodec(registry.SENSOR_ACCEL)
        return can.Message(arbitration_id=codec.frame_id, data=codec.encode(np.zeros(len(codec.signals)), counter),
                           is_extended_id=False, timestamp=time.time() - age_s)

    def read(self, now: float, msg: can.Message, queued: bool = False) -> None:
        """A turn of the loop that read ``msg`` at ``now`` (``queued``: more frames wait behind it)."""
        self.loop.frame(now, msg, newer_queued=queued)
        self.loop.send_due(now, backlog=queued)
        self._collect()

    def idle(self, now: float) -> None:
        """A turn whose receive found nothing (the loop is caught up)."""
        self.loop.send_due(now)
        self._collect()

    def _collect(self) -> None:
        while (m := self.tester.recv(0)) is not None:
            if m.arbitration_id == self.ids.physical_response:
                if m.data[0] >> 4 == 3:
                    self.flow_controls += 1
                else:
                    self.answer.append(bytes(m.data))

    def finish(self, now: float) -> float:
        """Turns a sample period apart until the service is done, the tester's flow control (fresh) after each
        first frame of an answer; the loop's clock then."""
        deadline = time.monotonic() + 5.0
        while self.port.busy or self.port.tl.rx_queue.qsize() or self.svc.server.pending is not None:
            assert time.monotonic() < deadline, "the service never finished"
            now += 0.002
            for frame in self.answer[self._seen:]:
                if frame[0] >> 4 == 1:
                    self.read(now, self.request(b"\x30\x00\x00"))
            self._seen = len(self.answer)
            self.idle(now)
            time.sleep(0.001)  # the transport paces its frames on its own clock
        return now

    def served(self) -> bool:
        """The request was reassembled and answered positively (ReadDataByIdentifier), no ISO-TP error."""
        if not self.answer:
            return False
        first = self.answer[0]
        sid = first[2] if first[0] >> 4 == 1 else first[1]  # a first frame, or a single frame
        return self.svc.requests == 1 and sid == 0x62 and self.port.errors == 0


def _multi_frame(payload: bytes) -> list[bytes]:
    """A request as ISO-TP sends it: a first frame, then the consecutive frames."""
    n = len(payload)
    return [bytes((0x10 | n >> 8, n & 0xFF)) + payload[:6]] + [
        bytes((0x20 | k % 16,)) + payload[pos: pos + 7] for k, pos in enumerate(range(6, n, 7), start=1)]


def test_consecutive_frames_on_the_bus_in_time_are_taken_though_the_loop_reads_them_late(tmp_path: Path) -> None:
    """The tester sends its consecutive frames 0.1 s apart after our flow control; the loop, behind a
    backlog, reads them 1.5 s after the first frame: on the bus they were in time, and the request is served."""
    with _LoopDiag(tmp_path) as rig:
        first, *cfs = _multi_frame(READ_8)
        t0, w0 = rig.loop.clock(), time.time()
        rig.read(t0, rig.request(first))
        assert rig.flow_controls == 1 and rig.port.tl.is_rx_active()
        time.sleep(1.5)  # the loop falls behind: the tester's frames wait in the socket
        now = rig.loop.clock()
        for k, cf in enumerate(cfs, start=1):
            rig.read(now, rig.request(cf, age_s=time.time() - (w0 + 0.1 * k)), queued=k < len(cfs))
        rig.finish(now)
        assert rig.served()


def test_a_flow_control_on_the_bus_in_time_is_taken_though_the_loop_reads_it_late(tmp_path: Path) -> None:
    """N_Bs the same: our answer's first frame goes out, the tester's flow control is on the bus 50 ms later
    and the loop reads it 1.3 s after: the answer goes on."""
    with _LoopDiag(tmp_path) as rig:
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(b"\x07\x22\xf1\x87\xf1\x89\xf1\x90"))  # three DIDs: a long answer
        now = t0
        while not rig.answer:  # the answer's first frame (as the budget allows)
            now += 0.002
            rig.idle(now)
        assert rig.answer[0][0] >> 4 == 1 and rig.port.tl.tx_state == rig.port.tl.TxState.WAIT_FC
        w_ff = time.time()
        time.sleep(1.3)
        now = rig.loop.clock()
        rig.read(now, rig.request(b"\x30\x00\x00", age_s=time.time() - (w_ff + 0.05)))
        rig.finish(now)
        n = rig.answer[0][0] & 0x0F << 8 | rig.answer[0][1]
        assert len(rig.answer) == 1 + -(-(n - 6) // 7) and rig.port.errors == 0  # the whole answer


def test_a_first_frame_read_late_counts_the_consecutive_frames_from_our_flow_control(tmp_path: Path) -> None:
    """The loop reads the first frame 1.5 s after it was on the bus: our flow control goes out then, and the
    tester's consecutive frames count from it (not from the first frame's bus time)."""
    with _LoopDiag(tmp_path) as rig:
        first, *cfs = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first, age_s=1.5), queued=True)
        assert rig.flow_controls == 1
        for k, cf in enumerate(cfs, start=1):
            rig.read(t0 + 0.1 * k, rig.request(cf))
        rig.finish(t0 + 0.1 * len(cfs))
        assert rig.served()


def test_a_consecutive_frame_more_than_n_cr_after_the_last_on_the_bus_times_out(tmp_path: Path) -> None:
    """Two consecutive frames read in one burst, 1.2 s apart on the bus: the second is late (N_Cr 1 s),
    although the loop read them together; the request is dropped and counted."""
    with _LoopDiag(tmp_path) as rig:
        first, cf1, cf2 = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first))
        now = t0 + 1.5
        rig.read(now, rig.request(cf1, age_s=1.4), queued=True)  # on the bus at t0 + 0.1
        rig.read(now, rig.request(cf2, age_s=0.2))  # at t0 + 1.3: 1.2 s after the first
        rig.finish(now)
        assert 1.3 - 0.1 > N_CR_S
        assert rig.svc.requests == 0 and rig.port.errors >= 1 and not rig.port.tl.is_rx_active()


def test_a_frame_without_a_trusted_timestamp_is_judged_at_its_receive_time(tmp_path: Path) -> None:
    """No timestamp: the receive time is the frame's time, 1.5 s after our flow control is too late. A
    timestamp in the future (a clock step, another host's clock) is not trusted either: read 0.5 s after
    our flow control, the frame is in time (its stamp, 5 s ahead, would have made it late)."""
    with _LoopDiag(tmp_path) as rig:
        first, cf1, cf2 = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first))
        rig.read(t0 + 1.5, rig.request(cf1, age_s=None), queued=True)
        rig.read(t0 + 1.5, rig.request(cf2, age_s=None))
        rig.finish(t0 + 1.5)
        assert rig.svc.requests == 0 and rig.port.errors >= 1
    with _LoopDiag(tmp_path) as rig:
        first, *cfs = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first))
        for k, cf in enumerate(cfs, start=1):
            rig.read(t0 + 0.5 * k, rig.request(cf, age_s=-5.0))
        rig.finish(t0 + 0.5 * len(cfs))
        assert rig.served()


def test_a_request_left_unfinished_times_out_after_n_cr_when_the_loop_is_caught_up(tmp_path: Path) -> None:
    """Nothing more comes and the loop reads nothing: its clock is the bus's, and 1 s after our flow control
    the request is dropped; a consecutive frame after that is no part of it."""
    with _LoopDiag(tmp_path) as rig:
        first, cf1, _cf2 = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first))
        for dt in (0.5, 0.9, N_CR_S - 0.01):
            rig.idle(t0 + dt)
            assert rig.port.tl.is_rx_active() and rig.port.errors == 0
        rig.idle(t0 + N_CR_S + 0.01)
        assert not rig.port.tl.is_rx_active() and rig.port.errors == 1
        rig.read(t0 + 1.1, rig.request(cf1))
        rig.finish(t0 + 1.1)
        assert rig.svc.requests == 0


def test_while_the_loop_reads_a_backlog_a_request_waits_on_the_bus_time_it_has_read(tmp_path: Path) -> None:
    """The loop reads a backlog of sensor frames: its clock is 3 s past our flow control, but the newest
    frame it read was on the bus 0.9 s after it, so the tester's consecutive frames are not late yet (and are
    taken when they come). A backlog that reaches 1.2 s after our flow control without a consecutive frame
    in it: the tester was silent on the bus for longer than N_Cr, the request is dropped."""
    with _LoopDiag(tmp_path) as rig:
        first, *cfs = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first))
        now = t0 + 3.0
        for n, on_bus in enumerate(np.arange(0.1, 0.95, 0.1)):
            rig.read(now, rig.sensor(age_s=now - (t0 + on_bus), counter=n % 16), queued=True)
        assert rig.port.tl.is_rx_active() and rig.port.errors == 0
        for k, cf in enumerate(cfs, start=1):
            rig.read(now, rig.request(cf, age_s=now - (t0 + 0.9 + 0.01 * k)), queued=k < len(cfs))
        rig.finish(now)
        assert rig.served()
    with _LoopDiag(tmp_path) as rig:
        first, *_cfs = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first))
        now = t0 + 3.0
        rig.read(now, rig.sensor(age_s=now - (t0 + 0.9)), queued=True)
        assert rig.port.tl.is_rx_active()
        rig.read(now, rig.sensor(age_s=now - (t0 + 1.2), counter=1), queued=True)
        assert not rig.port.tl.is_rx_active() and rig.port.errors == 1


def test_in_slow_motion_the_receive_timers_run_on_the_controllers_clock(tmp_path: Path) -> None:
    """run.time_scale 4: a frame's age on the wall clock is a quarter of it on the controller's, as the
    supervision's (``frame_time``): consecutive frames 3.6 s of wall time apart (0.9 s) are in time, 4.8 s
    (1.2 s) are not, and a request left unfinished times out 1 s of controller time after our flow control."""
    scale = 4.0
    with _LoopDiag(tmp_path, time_scale=scale) as rig:
        first, cf1, cf2 = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first))
        now = t0 + 2.0
        rig.read(now, rig.request(cf1, age_s=(2.0 - 0.1) * scale), queued=True)  # at t0 + 0.1
        rig.read(now, rig.request(cf2, age_s=(2.0 - 1.0) * scale))  # at t0 + 1.0: 0.9 s later
        rig.finish(now)
        assert rig.served()
    with _LoopDiag(tmp_path, time_scale=scale) as rig:
        first, cf1, cf2 = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first))
        now = t0 + 2.0
        rig.read(now, rig.request(cf1, age_s=(2.0 - 0.1) * scale), queued=True)
        rig.read(now, rig.request(cf2, age_s=(2.0 - 1.3) * scale))  # 1.2 s later
        rig.finish(now)
        assert rig.svc.requests == 0 and rig.port.errors >= 1
    with _LoopDiag(tmp_path, time_scale=scale) as rig:
        first, *_cfs = _multi_frame(READ_8)
        t0 = rig.loop.clock()
        rig.read(t0, rig.request(first))
        rig.idle(t0 + N_CR_S - 0.01)
        assert rig.port.tl.is_rx_active()
        rig.idle(t0 + N_CR_S + 0.01)
        assert not rig.port.tl.is_rx_active() and rig.port.errors == 1


def test_the_port_runs_can_isotps_receive_timers_on_the_bus_clock_and_its_pacing_on_its_own() -> None:
    """What the port relies on in can-isotp (checked at construction): N_Cr and N_Bs are the
    TransportLayerLogic's ``timer_rx_cf`` and ``timer_rx_fc`` Timers, replaced at every start (each taken
    over on the bus clock), and ``_process_rx`` handles a received frame. STmin (``timer_tx_stmin``) paces
    our own frames and stays can-isotp's. An upgrade that moves them fails here, and in the daemon the
    diagnostics are off with an error naming it, not running on the wrong clock."""
    port = transport.IsoTpPort(registry.diag_ids())
    tl = port.tl
    for name in transport.RX_TIMERS:
        assert isinstance(getattr(tl, name), transport.BusClockTimer), name
    assert type(tl.timer_tx_stmin) is Timer
    assert tl.timer_rx_cf.timeout == round(N_CR_S * 1e9) and tl.timer_rx_fc.timeout == round(N_BS_S * 1e9)
    ids = port.ids
    first, cf1, _cf2 = _multi_frame(READ_8)
    port.put(_can(ids.physical_request, first), 10.0)
    port.process(10.0)  # our flow control: N_Cr (re)started, on the pass's time
    cf_timer = tl.timer_rx_cf
    assert isinstance(cf_timer, transport.BusClockTimer) and cf_timer.start_time == round(10.0 * 1e9)
    port.put(_can(ids.physical_request, cf1), 10.3)
    port.process(12.0, bus_s=10.4)  # read behind: N_Cr restarted at the frame's bus time
    assert tl.timer_rx_cf is not cf_timer and isinstance(tl.timer_rx_cf, transport.BusClockTimer)
    assert tl.timer_rx_cf.start_time == round(10.3 * 1e9) and tl.timer_rx_cf.elapsed() == pytest.approx(0.1)
    port.send(bytes(20))  # a first frame of ours: N_Bs started when it goes out
    port.process(12.0, bus_s=10.4)
    assert isinstance(tl.timer_rx_fc, transport.BusClockTimer) and tl.timer_rx_fc.start_time == round(12.0 * 1e9)


def test_a_can_isotp_without_what_the_port_relies_on_is_refused(monkeypatch: pytest.MonkeyPatch,
                                                                caplog: pytest.LogCaptureFixture,
                                                                tmp_path: Path) -> None:
    with monkeypatch.context() as m:
        m.setattr(isotp.TransportLayerLogic, "load_params", lambda self: None)  # no receive timers set
        with pytest.raises(transport.IsoTpIncompatibleError, match="TransportLayerLogic sets no timer_rx_cf"):
            transport.IsoTpPort(registry.diag_ids())
    with monkeypatch.context() as m:
        m.delattr(isotp.TransportLayerLogic, "_process_rx")
        with pytest.raises(transport.IsoTpIncompatibleError, match="no _process_rx"):
            transport.IsoTpPort(registry.diag_ids())
        settings = parse_settings({"bus": {"interface": "virtual", "channel": "unused"},
                                   "diag": {"store": str(tmp_path / "diag.sqlite")}})
        with caplog.at_level("ERROR"):
            assert start_diagnostics(settings, core_from_settings(settings), Stats(), None) is None
        assert "diag.enabled but can-isotp" in caplog.text and "running without diagnostics" in caplog.text
