"""``affosmc diag`` refuses what the user got wrong before it sends anything."""

from __future__ import annotations

import argparse
import contextlib
import json
import types
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import can
import pytest
import udsoncan

from affosmc.base.exits import EX_FAIL, EX_USAGE
from affosmc.daemon.diag import service
from affosmc.tools.diag import cli, tester


@pytest.mark.parametrize("argv, words", [
    (["read", "1234"], "unknown DID '1234'"),
    (["read", "corner_lve"], "unknown DID 'corner_lve'"),
    (["unlock"], "unlock needs the SecurityAccess secret"),
    (["rollback", "1"], "rollback needs the SecurityAccess secret"),
])
def test_a_mistake_is_refused_before_any_frame(argv: list[str], words: str, capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("AFFOSMC_DIAG_SECRET_FILE", raising=False)
    channel = f"diag-cli-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as ecu_side:
        code = cli.main(["--interface", "virtual", "--channel", channel, "--timeout", "0.2", *argv])
        assert ecu_side.recv(0.05) is None  # nothing reached the bus: no failed attempt counted at the ECU
    err = capsys.readouterr().err.strip()
    assert code == EX_USAGE and words in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_dtc_lists_what_happened_by_default_and_every_dtc_on_request() -> None:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert parser.parse_args(["dtc"]).mask == 0xAF  # not the two "not completed" bits every DTC has after a clear
    assert parser.parse_args(["dtc", "--mask", "FF"]).mask == 0xFF
    for bad in ("0", "100", "zz"):
        with pytest.raises(SystemExit):
            parser.parse_args(["dtc", "--mask", bad])


class _RoutineClient:
    """A udsoncan client stand-in whose actuator test ends in ``state``."""

    def __init__(self, state: int) -> None:
        self.state = state
        self.calls: list[str] = []

    def change_session(self, _session: int) -> None:
        self.calls.append("session")

    def unlock_security_access(self, _level: int) -> None:
        self.calls.append("unlock")

    def start_routine(self, _rid: int, _record: bytes) -> None:
        self.calls.append("start")

    def tester_present(self) -> None:
        pass

    def get_routine_result(self, _rid: int) -> Any:
        record = bytes((self.state, 1, 3 if self.state == 2 else 1))
        return types.SimpleNamespace(service_data=types.SimpleNamespace(routine_status_record=record))


@pytest.mark.parametrize("state, word, code", [(2, "passed", 0), (3, "failed", EX_FAIL), (4, "aborted", EX_FAIL),
                                               (1, "running", EX_FAIL)])
@pytest.mark.parametrize("as_json", [False, True])
def test_actuator_test_says_how_it_ended_and_fails_unless_it_passed(
        state: int, word: str, code: int, as_json: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    client = _RoutineClient(state)

    @contextlib.contextmanager
    def open_client(*_args: Any, **_kwargs: Any) -> Iterator[_RoutineClient]:
        yield client

    monkeypatch.setattr(tester, "open_client", open_client)
    monkeypatch.setattr(tester.time, "sleep", lambda _s: None)
    secret = tmp_path / "secret"
    secret.write_bytes(b"s")
    real = tester.actuator_test
    monkeypatch.setattr(tester, "actuator_test", lambda c, corner: real(c, corner, timeout_s=0.0))
    argv = ["--interface", "virtual", "--channel", f"diag-cli-{uuid.uuid4().hex}", "--secret-file", str(secret),
            *(["--json"] if as_json else []), "actuator-test", "FR"]
    assert cli.main(argv) == code
    out = capsys.readouterr().out
    if as_json:
        assert json.loads(out) == {"state": state, "result": word, "corner": 1, "phases_passed": 3 if state == 2 else 1}
    else:
        assert out.startswith(f"actuator test FR: {word} (") and len(out.splitlines()) == 1
    assert client.calls == ["session", "unlock", "start"]


def test_the_tester_counts_the_phases_the_daemon_runs() -> None:
    assert tester.ACTUATOR_PHASES == len(service.ACTUATOR_PHASES)


@pytest.mark.parametrize("version", ["70000", "-1", "65536", "v2"])
def test_a_rollback_version_out_of_range_is_a_usage_error_before_any_frame(
        version: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Routine 0x0202 takes a u16: anything else is refused by the command line, not after the ECU was
    unlocked (a struct.error traceback)."""
    secret = tmp_path / "secret"
    secret.write_bytes(b"s")
    channel = f"diag-cli-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as ecu_side:
        with pytest.raises(SystemExit) as exit_:
            cli.main(["--interface", "virtual", "--channel", channel, "--secret-file", str(secret),
                      "--timeout", "0.2", "rollback", version])
        assert ecu_side.recv(0.05) is None
    err = capsys.readouterr().err
    assert exit_.value.code == EX_USAGE and "Traceback" not in err
    assert f"argument version: {'must be 0..65535' if version != 'v2' else 'expected a version number'}" in err


def test_a_rollback_version_in_range_is_taken() -> None:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert [parser.parse_args(["rollback", v]).version for v in ("0", "65535", "7")] == [0, 65535, 7]


class _DtcClient:
    """A udsoncan client stand-in: an ECU whose DTC 0xD10187 failed since the clear and 0xD10287 passed
    (status 0x00, which no status mask matches)."""

    STATUS: ClassVar[dict[int, int]] = {0xD10187: 0x28, 0xD10287: 0x00}

    def __init__(self) -> None:
        self.calls: list[Any] = []

    def _dtcs(self, codes: list[int]) -> Any:
        out = []
        for code in codes:
            dtc = udsoncan.Dtc(code)
            dtc.status.set_byte(self.STATUS[code])
            out.append(dtc)
        return types.SimpleNamespace(service_data=types.SimpleNamespace(dtcs=out))

    def get_supported_dtc(self) -> Any:
        self.calls.append("supported")
        return self._dtcs(sorted(self.STATUS))

    def get_dtc_by_status_mask(self, mask: int) -> Any:
        self.calls.append(("mask", mask))
        return self._dtcs([c for c in sorted(self.STATUS) if self.STATUS[c] & mask])

    def get_dtc_snapshot_by_dtc_number(self, code: int, record_number: int) -> Any:
        self.calls.append(("snapshot", code))
        dtc = udsoncan.Dtc(code)
        dtc.snapshots = [types.SimpleNamespace(did=0xDD02, data={"speed_kmh": 12.5})]
        return types.SimpleNamespace(service_data=types.SimpleNamespace(dtcs=[dtc]))


def _dtc_cli(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> tuple[int, _DtcClient]:
    client = _DtcClient()

    @contextlib.contextmanager
    def open_client(*_args: Any, **_kwargs: Any) -> Iterator[_DtcClient]:
        yield client

    monkeypatch.setattr(tester, "open_client", open_client)
    code = cli.main(["--interface", "virtual", "--channel", f"diag-cli-{uuid.uuid4().hex}", *argv])
    return code, client


def test_dtc_supported_lists_every_dtc_even_one_that_passed(capsys: pytest.CaptureFixture[str],
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """After a clear and a passed test a DTC's status is 0x00: --mask FF leaves it out, --supported
    (ReadDTCInformation 0x0A) lists it; the snapshot is asked for only where one was taken."""
    code, client = _dtc_cli(["dtc", "--mask", "FF"], monkeypatch)
    out = capsys.readouterr().out
    assert code == 0 and "D10187" in out and "D10287" not in out and client.calls[0] == ("mask", 0xFF)
    code, client = _dtc_cli(["dtc", "--supported"], monkeypatch)
    lines = capsys.readouterr().out.splitlines()
    assert code == 0 and client.calls == ["supported", ("snapshot", 0xD10187)]
    assert lines[0].startswith("U1101-87 D10187 status 0x28 sensor_accel_lost")
    assert lines[2] == "U1102-87 D10287 status 0x00 sensor_stroke_lost" and len(lines) == 3
    code, _client = _dtc_cli(["--json", "dtc", "--supported"], monkeypatch)
    rows = json.loads(capsys.readouterr().out)
    assert [(r["code"], r["status"], r["snapshot"]) for r in rows] == [
        ("D10187", 0x28, {"DD02": {"speed_kmh": 12.5}}), ("D10287", 0x00, {})]


def test_dtc_supported_and_a_mask_do_not_go_together() -> None:
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert parser.parse_args(["dtc", "--supported"]).supported
    with pytest.raises(SystemExit):
        parser.parse_args(["dtc", "--supported", "--mask", "FF"])
