"""Link faults of the daemon loop: send errors counted, never raised; a lost link reopened or exit 69."""

from __future__ import annotations

import errno
import time

import can
import pytest

from affosmc.daemon import loop as L


class FlakyBus(can.BusABC):
    """A bus whose send fails with ``send_errno`` and whose receive fails while ``down``."""

    def __init__(self, send_errno: int | None = None, down: bool = False) -> None:
        super().__init__(channel="flaky")
        self.send_errno = send_errno
        self.down = down
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.send_errno is not None or self.down:
            raise can.CanOperationError("Failed to transmit", error_code=self.send_errno or errno.ENETDOWN)
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.down:
            raise can.CanOperationError("Network is down", error_code=errno.ENETDOWN)
        time.sleep(timeout or 0.0)
        return None, False


def controller() -> L.DaemonCore:
    from affosmc.daemon.settings import parse_settings

    return L.core_from_settings(parse_settings({"bus": {"interface": "virtual", "channel": "x"}}))


@pytest.mark.parametrize(("code", "kind"), [(errno.ENOBUFS, L.TX_QUEUE_FULL), (errno.ENETDOWN, L.LINK_DOWN),
                                            (errno.EIO, L.OTHER_SEND_ERROR)])
def test_send_error_kinds(code: int, kind: str) -> None:
    assert L.send_error_kind(can.CanOperationError("x", error_code=code)) == kind
    assert L.send_error_kind(OSError(code, "x")) == kind


def test_full_transmit_queue_is_counted_and_never_raises() -> None:
    bus = FlakyBus(send_errno=errno.ENOBUFS)
    stats = L.run(bus, controller(), L.RunOptions(duration_s=0.05))
    d = stats.as_dict(controller())
    assert d["send_errors"][L.TX_QUEUE_FULL] > 5  # fail-safe commands every 4 ms, all refused
    assert d["link_down_events"] == 0


def test_link_back_within_reconnect_s_is_reopened() -> None:
    dead = FlakyBus(down=True)
    fresh = FlakyBus()
    opened: list[FlakyBus] = []

    def reopen() -> can.BusABC:
        opened.append(fresh)
        return fresh

    stats = L.run(dead, controller(), L.RunOptions(duration_s=0.3, reopen=reopen, reconnect_s=1.0))
    assert opened and stats.link.reopens == 1 and stats.link.down_events == 1
    assert stats.link.bus is fresh and fresh.sent  # commands go out on the reopened bus
    assert fresh.sent[-1].arbitration_id == controller().cmd.frame_id  # the final command too


def test_link_gone_longer_than_reconnect_s_is_unavailable() -> None:
    opened: list[FlakyBus] = []

    def reopen() -> can.BusABC:
        opened.append(FlakyBus(down=True))
        return opened[-1]

    with pytest.raises(L.BusUnavailableError):
        L.run(FlakyBus(down=True), controller(), L.RunOptions(duration_s=5.0, reopen=reopen, reconnect_s=0.2))
    assert 1 <= len(opened) <= 4  # every 0.1 s while down
    for bus in opened:
        bus.shutdown()


def test_without_reconnect_a_receive_error_is_unavailable_at_once() -> None:
    with pytest.raises(L.BusUnavailableError):
        L.run(FlakyBus(down=True), controller(), L.RunOptions(duration_s=5.0))


def test_a_reopened_bus_lets_the_diagnostic_requests_through(monkeypatch: pytest.MonkeyPatch) -> None:
    """The reopened bus gets the same receive filters as the first: supervised and diagnostic IDs."""
    from affosmc.daemon import main as M
    from affosmc.daemon.notify import Notifier
    from affosmc.daemon.settings import parse_settings

    settings = parse_settings({"bus": {"interface": "virtual", "channel": "x"}})
    ctl = L.core_from_settings(settings)
    diag = type("Diag", (), {"frame_ids": (0x7E0, 0x7DF)})()
    opened: list[tuple[int, ...]] = []
    monkeypatch.setattr(M, "open_bus", lambda _section, ids: opened.append(ids))
    options = M._run_options(settings, "unused.yaml", ctl, Notifier(), diag)
    assert options.reopen is not None
    options.reopen()
    assert opened == [M.frame_ids(ctl, diag)] and {0x7E0, 0x7DF} <= set(opened[0])
    assert set(ctl.sup.frame_ids) <= set(opened[0])
