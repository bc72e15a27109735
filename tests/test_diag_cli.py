"""``affosmc diag`` refuses what the user got wrong before it sends anything."""

from __future__ import annotations

import argparse
import uuid

import can
import pytest

from affosmc.base.exits import EX_USAGE
from affosmc.tools.diag import cli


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
