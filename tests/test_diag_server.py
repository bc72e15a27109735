"""The UDS server without a bus: time passed in, bytes in, bytes out (S3, NRC order, fuzz)."""

from __future__ import annotations

import time
from pathlib import Path

import can
import numpy as np
import pytest
from diag_rig import SECRET, write_secret
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from affosmc.base.laws import law_mode
from affosmc.daemon.diag import service, transport
from affosmc.daemon.diag.description import load
from affosmc.daemon.diag.server import MAX_DIDS_PER_READ, MAX_RESPONSE_BYTES
from affosmc.daemon.loop import Stats, Window, core_from_settings
from affosmc.daemon.main import _reload_hook
from affosmc.daemon.reload import Reloader
from affosmc.daemon.settings import load_settings, parse_settings
from affosmc.dbc import registry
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
