"""UDS over ISO-TP with udsoncan's Client as the peer: the daemon loop with its diagnostic
service on a virtual bus (one process), every service, the NRCs, calibration and DTCs."""

from __future__ import annotations

import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import isotp
import numpy as np
import pytest
import udsoncan
from diag_rig import SECRET, SENSOR_TIMEOUT_S, Rig
from live_helpers import slow_motion
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import NegativeResponseException

from affosmc.base.laws import DEFAULT_LAW, law_mode
from affosmc.daemon.diag.description import SESSION_DEFAULT, SESSION_EXTENDED, load
from affosmc.daemon.diag.dtc import CDTC, TF
from affosmc.dbc import registry
from affosmc.firmware_model.params import GAIN_COLUMNS
from affosmc.tools.diag import tester

DESC = load()
GAINS_DID = DESC.did("calibration_gains").id
VERSION_DID = DESC.did("calibration_version").id
MU = GAIN_COLUMNS["mu"]


def _nrc(call: object, *args: object) -> int:
    with pytest.raises(NegativeResponseException) as err:
        call(*args)  # type: ignore[operator]
    return int(err.value.response.code)


def _raw(client: object, payload: bytes) -> bytes:
    """Send raw request bytes on the client's connection; the final response (after any 0x78)."""
    conn = client.conn  # type: ignore[attr-defined]
    conn.empty_rxqueue()
    conn.send(payload)
    while True:
        data = bytes(conn.wait_frame(timeout=3, exception=True))
        if not (data[0] == 0x7F and data[2] == 0x78):
            return data


def _read(client: object, did: int) -> dict:
    return client.read_data_by_identifier([did]).service_data.values[did]  # type: ignore[attr-defined,no-any-return]


def _wait(cond: object, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():  # type: ignore[operator]
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


@pytest.mark.live  # the daemon loop in slow motion from the machine's margins, the tester's timeouts in real time
def test_services_nrcs_calibration_and_dtcs(tmp_path: Path) -> None:
    # The rig's bounds are in controller time: the sensor timeout (a stall of the feeder longer
    # than it aborts the actuator test), the test's 0.4 s phases, 1 s to standstill, the monitors'
    # 20 ms. Slow motion keeps the machine's stalls well below the tightest, the sensor timeout;
    # udsoncan's P2 (2 s) and the ISO-TP timeouts stay on the wall clock. Twice the headroom of a
    # two-process test and at least 2x: feeder, daemon and tester are threads of one process, so
    # the feeder also waits for the GIL (gaps of its frames over 0.1 s seen while the daemon's
    # thread ran every 62 ms), and the probe's 0.5 s miss a load that comes in bursts.
    scale = slow_motion(SENSOR_TIMEOUT_S, headroom=10.0, minimum=2.0)
    with Rig(tmp_path, time_scale=scale) as rig:
        rig.wait_valid()
        with tester.open_client(rig.tester_bus(), SECRET) as c:
            info = tester.info(c)
            assert info["vin"] == "WAUZZZ8V0JA000001" and info["serial_number"] == "SN-0042"
            assert info["part_number"] == DESC.part_number and info["software_version"]
            assert info["active_law"]["law"] == int(law_mode(DEFAULT_LAW))
            assert info["loop_statistics"]["commands_sent"] > 0
            assert info["corner_FL"]["fail_safe"] in (0, 1) and info["corner_FL"]["actual_step"] == 6
            # TesterPresent, with and without a positive response
            c.tester_present()
            with c.suppress_positive_response:
                c.tester_present()
            assert _raw(c, b"\x22\x12\x34") == b"\x7f\x22\x31"  # unknown DID
            assert _raw(c, b"\x22\xf1") == b"\x7f\x22\x13"  # odd length
            assert _raw(c, b"\x99") == b"\x7f\x99\x11"  # no such service
            assert _raw(c, b"\x19\x42") == b"\x7f\x19\x12"  # no such sub-function
            assert _raw(c, b"\x2e\x02\x00\x01") == b"\x7f\x2e\x7f"  # write in the default session
            assert _nrc(c.ecu_reset, 0x01) == 0x12  # only the soft reset
            assert _nrc(c.change_session, 0x02) == 0x12  # no programming session
            # a write in the default session, locked, out of range: each refused, nothing changes
            params0 = rig.ctl.params.copy()
            gains = _read(c, GAINS_DID)
            assert gains["mu"] == pytest.approx(params0[0, MU])
            assert _nrc(c.write_data_by_identifier, GAINS_DID, {**gains, "mu": 100.0}) == 0x7F
            c.change_session(SESSION_EXTENDED)
            assert _nrc(c.write_data_by_identifier, GAINS_DID, {**gains, "mu": 100.0}) == 0x33
            assert _nrc(c.start_routine, 0x0201, b"\x00") == 0x33
            c.unlock_security_access(DESC.security_level)
            for bad in ({"mu": -1.0}, {"fc_accel_hz": 0.0}, {"h_per_s": float("nan")}):
                assert _nrc(c.write_data_by_identifier, GAINS_DID, {**gains, **bad}) == 0x31
            assert _nrc(c.write_data_by_identifier, 0xF190, {"vin": "X" * 17}) == 0x31  # read-only
            np.testing.assert_array_equal(rig.ctl.params, params0)
            # a good write: committed (0x78 first), applied without restart, versioned
            c.write_data_by_identifier(GAINS_DID, {**gains, "mu": 150.0})
            assert rig.ctl.params[0, MU] == 150.0
            assert _read(c, VERSION_DID) == {"active_version": 1, "latest_version": 1}
            c.write_data_by_identifier(GAINS_DID, {**gains, "mu": 160.0})
            assert _read(c, VERSION_DID)["active_version"] == 2
            # roll back to version 1, then to the factory default (0)
            resp = c.start_routine(0x0202, struct.pack(">H", 1))
            assert rig.ctl.params[0, MU] == 150.0 and resp.service_data.routine_status_record[:2] == b"\x00\x03"
            assert _nrc(c.start_routine, 0x0202, struct.pack(">H", 99)) == 0x31
            c.start_routine(0x0202, struct.pack(">H", 0))
            assert rig.ctl.params[0, MU] == params0[0, MU]
            # actuator test: refused while the body moves, runs A -> E -> A at standstill
            motion_did = DESC.did("vehicle_motion").id
            rig.feeder.motion = 1.0
            _wait(lambda: _read(c, motion_did)["standstill"] == 0, 10.0 * scale)
            assert _nrc(c.start_routine, 0x0201, b"\x01") == 0x22
            rig.feeder.motion = 0.0
            _wait(lambda: _read(c, motion_did)["standstill"] == 1, 10.0 * scale)
            assert _nrc(c.start_routine, 0x0201, b"\x07") == 0x31  # no corner 7
            result = tester.actuator_test(c, 1, timeout_s=5.0 * scale)
            assert result == {"state": 2, "result": "passed", "corner": 1, "phases_passed": 3}
            # soft reset: default session again, calibration re-read
            c.ecu_reset(0x03)
            assert rig.diag.server.session == SESSION_DEFAULT and not rig.diag.server.unlocked
            # DTCs: SensorAccel dropped -> confirmed with a snapshot; clear
            rig.feeder.drop = registry.SENSOR_ACCEL
            _wait(lambda: rig.diag.dtcs.records[0xD10187].status & CDTC, 10.0 * scale)
            rig.feeder.drop = None
            rig.wait_valid()
            # the monitors' next pass (every 20 ms of controller time) reports it passed
            _wait(lambda: not rig.diag.dtcs.records[0xD10187].status & TF, 10.0 * scale)
            n = c.get_number_of_dtc_by_status_mask(CDTC).service_data.dtc_count
            found = {row["name"]: row for row in tester.dtcs(c, CDTC)}
            assert n == len(found) and "sensor_accel_lost" in found
            row = found["sensor_accel_lost"]
            assert not row["status"] & TF  # passed again since
            assert set(row["snapshot"]) == {"DD00", "DD01", "DD02", "DD10", "DD11", "DD12", "DD13"}
            assert abs(row["snapshot"]["DD00"]["unix_time_s"] - time.time()) < 60
            assert _nrc(c.get_dtc_snapshot_by_dtc_number, 0x123456, 1) == 0x31
            c.clear_dtc(0xFFFFFF)
            assert c.get_number_of_dtc_by_status_mask(CDTC).service_data.dtc_count == 0
        # the store holds it all: a new service on the same file reads it back
        rig.diag.writer.flush()
    with Rig(tmp_path) as rig2:
        assert rig2.diag.versions.active == 4 and rig2.diag.latest_version == 4
        assert not rig2.diag.dtcs.records[0xD10187].status & CDTC


@pytest.mark.live  # the daemon loop in real time against udsoncan's P2 timeout (2 s)
def test_wrong_keys_lock_out_and_the_lockout_survives_a_restart(tmp_path: Path) -> None:
    diag = {"security_attempts": 2, "security_delay_s": 30.0}
    with Rig(tmp_path, diag=diag) as rig, tester.open_client(rig.tester_bus(), b"wrong secret") as c:
        c.change_session(SESSION_EXTENDED)
        assert _nrc(c.unlock_security_access, 1) == 0x35
        assert _nrc(c.unlock_security_access, 1) == 0x36
        assert _nrc(c.request_seed, 1) == 0x37
        assert _nrc(c.send_key, 1, b"\x00" * 32) == 0x37
    with Rig(tmp_path, diag=diag) as rig, tester.open_client(rig.tester_bus(), SECRET) as c:
        c.change_session(SESSION_EXTENDED)
        assert _nrc(c.unlock_security_access, 1) == 0x37  # even with the right secret
        assert _nrc(c.send_key, 1, b"\x00" * 32) == 0x37


@pytest.mark.live  # the daemon loop in real time against udsoncan's P2 timeout (2 s)
def test_attempts_count_across_restarts_and_a_good_key_resets_them(tmp_path: Path) -> None:
    diag = {"security_attempts": 2, "security_delay_s": 0.5}
    with Rig(tmp_path, diag=diag) as rig, tester.open_client(rig.tester_bus(), b"wrong") as c:
        c.change_session(SESSION_EXTENDED)
        assert _nrc(c.unlock_security_access, 1) == 0x35
    with Rig(tmp_path, diag=diag) as rig, tester.open_client(rig.tester_bus(), b"wrong") as c:
        c.change_session(SESSION_EXTENDED)
        assert _nrc(c.unlock_security_access, 1) == 0x36  # the first attempt was remembered
    with Rig(tmp_path, diag=diag) as rig, tester.open_client(rig.tester_bus(), SECRET) as c:
        c.change_session(SESSION_EXTENDED)
        time.sleep(0.6)
        c.unlock_security_access(1)
        rig.diag.writer.flush()
        assert rig.diag.store is not None and rig.diag.store.load().failed_attempts[1] == 0


@pytest.mark.live  # the daemon loop in real time against udsoncan's P2 timeout (2 s)
def test_no_secret_no_unlock(tmp_path: Path) -> None:
    with Rig(tmp_path, secret=False) as rig, tester.open_client(rig.tester_bus(), SECRET) as c:
        c.change_session(SESSION_EXTENDED)
        assert _nrc(c.request_seed, 1) == 0x22


@pytest.mark.live  # the daemon loop in real time against udsoncan's P2 timeout (2 s)
def test_functional_requests_are_answered_and_unsupported_ones_are_silent(tmp_path: Path) -> None:
    ids = registry.diag_ids()
    with Rig(tmp_path) as rig:
        bus = rig.tester_bus()

        def ask(payload: bytes) -> list[bytes]:
            bus.send(can.Message(arbitration_id=ids.functional_request, is_extended_id=False,
                                 data=bytes((len(payload),)) + payload + b"\xcc" * (7 - len(payload))))
            out = []
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline:
                msg = bus.recv(0.05)
                if msg is not None and msg.arbitration_id == ids.physical_response:
                    out.append(bytes(msg.data))
            return out

        assert ask(b"\x3e\x00") == [bytes.fromhex("02 7e 00 cc cc cc cc cc")]
        assert ask(b"\x3e\x80") == []  # suppressed positive response
        assert ask(b"\x85\x01") == []  # serviceNotSupported is not sent to a functional request
        assert ask(b"\x22\xf1") == [bytes.fromhex("03 7f 22 13 cc cc cc cc")]  # wrong length is


@pytest.mark.live  # the daemon loop in real time against the P2 it announces (50 ms)
def test_a_stock_udsoncan_client_on_the_announced_timing_reads_the_long_answers(tmp_path: Path) -> None:
    """udsoncan's default config takes P2 and P2* from the session change (use_server_timing) and times P2
    to the end of an answer: the calibration gains (595 bytes, about 55 ms of pacing) come after a 0x78."""
    config = dict(udsoncan.configs.default_client_config)
    assert config["use_server_timing"]
    config["data_identifiers"] = {d: tester.SpecCodec(s) for d, s in DESC.dids.items()}
    ids = registry.diag_ids()
    address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=ids.physical_request,
                            rxid=ids.physical_response)
    with Rig(tmp_path) as rig:
        rig.wait_valid()
        stack = isotp.CanStack(rig.tester_bus(), address=address, params=tester.ISOTP_PARAMS)
        with Client(PythonIsoTpConnection(stack), config=config) as c:
            c.change_session(SESSION_EXTENDED)
            assert c.session_timing.p2_server_max == DESC.p2_s
            assert c.session_timing.p2_star_server_max == DESC.p2_star_s
            for _ in range(3):
                gains = c.read_data_by_identifier([GAINS_DID]).service_data.values[GAINS_DID]
                assert gains["mu"] == pytest.approx(rig.ctl.params[0, MU])
            every = c.read_data_by_identifier(sorted(DESC.dids)).service_data.values  # about 800 bytes
            assert set(every) == set(DESC.dids) and every[GAINS_DID] == gains
            assert c.read_data_by_identifier([VERSION_DID]).service_data.values[VERSION_DID]["active_version"] == 0


@pytest.mark.live  # the daemon loop in real time against udsoncan's P2 timeout (2 s)
def test_every_supported_dtc_is_listed_even_one_tested_and_passed(tmp_path: Path) -> None:
    """After a clear, a DTC whose monitor reports passed has status 0x00: no status mask matches it, and
    ReadDTCInformation reportSupportedDTC (``dtc --supported``) lists it with the others."""
    with Rig(tmp_path) as rig:
        rig.wait_valid()
        with tester.open_client(rig.tester_bus(), SECRET) as c:
            c.clear_dtc(0xFFFFFF)
            passed = 0xD10187  # SensorAccel comes in time
            _wait(lambda: rig.diag.dtcs.records[passed].status == 0)
            assert passed not in {int(row["code"], 16) for row in tester.dtcs(c, 0xFF)}
            rows = tester.dtcs(c, supported=True)
            assert [int(row["code"], 16) for row in rows] == sorted(d.code for d in DESC.dtcs)
            assert {int(row["code"], 16): row["status"] for row in rows}[passed] == 0


def test_udsoncan_is_the_tester_only() -> None:
    code = ("import sys, affosmc.daemon.main, affosmc.daemon.diag.service; "
            "assert 'udsoncan' not in sys.modules, 'the daemon imports udsoncan'")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert udsoncan  # the tester's side has it


def test_the_tester_waits_its_timeout_for_a_consecutive_frame_not_isotps_1_s() -> None:
    """An ECU that pauses 1.5 s between the first frame of an answer and the rest (a loaded bench
    PC): a tester with a 5 s timeout still reads the answer."""
    ids = registry.diag_ids()
    vin_did = DESC.did("vin").id
    vin = b"WAUZZZ8V0JA000001"
    answer = bytes([0x62]) + vin_did.to_bytes(2, "big") + vin  # 20 bytes: a first frame and 3 more
    channel = f"slow-ecu-{time.monotonic_ns()}"
    done = threading.Event()

    def ecu() -> None:
        with can.Bus(interface="virtual", channel=channel) as bus:
            while not done.is_set():
                msg = bus.recv(0.1)
                if msg is None or msg.arbitration_id != ids.physical_request:
                    continue
                if msg.data[0] == 0x03 and msg.data[1] == 0x22:  # ReadDataByIdentifier in a single frame
                    first = bytes([0x10 | (len(answer) >> 8), len(answer) & 0xFF]) + answer[:6]
                    bus.send(can.Message(arbitration_id=ids.physical_response, data=first, is_extended_id=False))
                elif msg.data[0] >> 4 == 3:  # the tester's flow control: pause, then the rest at once
                    time.sleep(1.5)
                    rest = answer[6:]
                    for n, i in enumerate(range(0, len(rest), 7), start=1):
                        data = (bytes([0x20 | (n & 0xF)]) + rest[i:i + 7]).ljust(8, b"\xcc")
                        bus.send(can.Message(arbitration_id=ids.physical_response, data=data,
                                             is_extended_id=False))

    thread = threading.Thread(target=ecu, daemon=True)
    thread.start()
    try:
        with can.Bus(interface="virtual", channel=channel) as bus, tester.open_client(bus, timeout_s=5.0) as c:
            assert c.read_data_by_identifier([vin_did]).service_data.values[vin_did]["vin"] == vin.decode()
    finally:
        done.set()
        thread.join(5)


def test_the_testers_wait_after_a_response_pending_is_the_servers_p2_star_or_its_own_timeout() -> None:
    assert tester.client_config(DESC, None, 2.0)["p2_star_timeout"] == DESC.p2_star_s + 1.0
    assert tester.client_config(DESC, None, 30.0)["p2_star_timeout"] == 30.0  # a slow bench PC: the longer wait
