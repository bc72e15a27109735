"""The UDS server (ISO 14229-1) of the controller: request bytes in, response bytes out.

Pure and bus-free: ``handle(now_s, request, functional)`` answers one request (or None when
the answer is suppressed), ``poll(now_s)`` returns what is due without a request (the final
answer of a write after its 0x78, the S3 fall-back to the default session). The ECU side —
live values, the DTC memory, the store — is reached through :class:`Ecu`; writes come back
as a :class:`Job` whose ticket the writer thread completes, so the server answers 0x78 at once
and the final response when the data is committed.

Services: DiagnosticSessionControl 0x10, ECUReset 0x11 (soft), ClearDiagnosticInformation 0x14,
ReadDTCInformation 0x19 (0x01, 0x02, 0x04, 0x0A), ReadDataByIdentifier 0x22 (0x14 when the answer would
exceed the 4095 bytes of ISO-TP), SecurityAccess 0x27,
WriteDataByIdentifier 0x2E, RoutineControl 0x31, TesterPresent 0x3E. NRC order follows
ISO 14229-1 §7.5 (service → session → length → sub-function → security → range → conditions).
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from affosmc.daemon.diag import dtc as D
from affosmc.daemon.diag.description import SESSION_DEFAULT, SESSION_EXTENDED, Description, RoutineSpec
from affosmc.daemon.diag.store import Ticket

LOG = logging.getLogger(__name__)

# Negative response codes.
GENERAL_REJECT = 0x10
SERVICE_NOT_SUPPORTED = 0x11
SUBFUNCTION_NOT_SUPPORTED = 0x12
INCORRECT_LENGTH = 0x13
RESPONSE_TOO_LONG = 0x14
BUSY_REPEAT = 0x21
CONDITIONS_NOT_CORRECT = 0x22
REQUEST_SEQUENCE_ERROR = 0x24
REQUEST_OUT_OF_RANGE = 0x31
SECURITY_ACCESS_DENIED = 0x33
INVALID_KEY = 0x35
EXCEEDED_ATTEMPTS = 0x36
DELAY_NOT_EXPIRED = 0x37
PROGRAMMING_FAILURE = 0x72
RESPONSE_PENDING = 0x78
SUBFUNCTION_NOT_IN_SESSION = 0x7E
SERVICE_NOT_IN_SESSION = 0x7F
# Not sent to a functional request (ISO 14229-1 §7.5.3).
FUNCTIONAL_SILENT = {SERVICE_NOT_SUPPORTED, SUBFUNCTION_NOT_SUPPORTED, REQUEST_OUT_OF_RANGE,
                     SUBFUNCTION_NOT_IN_SESSION, SERVICE_NOT_IN_SESSION}

DSC, ECU_RESET, CLEAR_DTC, READ_DTC, RDBI, SECURITY, WDBI, ROUTINE, TESTER_PRESENT = (
    0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x2E, 0x31, 0x3E)
SUBFUNCTION_SIDS = {DSC, ECU_RESET, SECURITY, ROUTINE, TESTER_PRESENT}  # bit 7 = suppress positive response
EXTENDED_ONLY = {SECURITY, WDBI, ROUTINE}
SOFT_RESET = 0x03
MAX_DIDS_PER_READ = 16
MAX_RESPONSE_BYTES = 4095  # the longest ISO-TP message on classical CAN (ISO 15765-2: 12-bit length)
PENDING_REPEAT_S = 2.0  # s, a further 0x78 while a write is still not committed (< P2*)
PENDING_LIMIT_S = 30.0  # s, give up on a write the store never finished


class NrcError(Exception):
    """A negative response with code ``code``."""

    def __init__(self, code: int) -> None:
        super().__init__(f"NRC 0x{code:02X}")
        self.code = code


@dataclass
class Job:
    """A write handed to the store: ``apply(result)`` runs in the loop once it is committed."""

    ticket: Ticket
    apply: Callable[[Any], bytes]  # returns the positive response's data after the SID echo


class Ecu(Protocol):
    """What the server needs of the ECU (implemented by :class:`affosmc.daemon.diag.service.DiagService`)."""

    dtcs: D.DtcMemory

    def read_did(self, did: int) -> bytes: ...
    def write_gains(self, data: bytes, level: int) -> Job | None: ...  # raises NrcError
    def clear_dtcs(self, codes: list[int] | None) -> Job | None: ...
    def save_attempts(self, count: int) -> Ticket | None: ...
    def soft_reset(self) -> None: ...
    def key_ok(self, seed: bytes, key: bytes) -> bool | None: ...  # None: no secret configured
    def start_routine(self, routine: RoutineSpec, record: bytes, now_s: float) -> Job | bytes: ...  # raises NrcError
    def stop_routine(self, routine: RoutineSpec, now_s: float) -> bytes: ...  # raises NrcError
    def routine_results(self, routine: RoutineSpec) -> bytes: ...
    def session_ended(self) -> None: ...  # back to default: stop what needs the extended session


@dataclass
class _Pending:
    sid: int
    job: Job
    since_s: float
    last_78_s: float
    fail_nrc: int = PROGRAMMING_FAILURE
    on_fail: Callable[[], None] | None = None


def negative(sid: int, code: int) -> bytes:
    return bytes((0x7F, sid & 0xFF, code))


class UdsServer:
    """Session, security and request dispatch (see the module doc)."""

    def __init__(self, desc: Description, ecu: Ecu, now_s: float, max_attempts: int = 3,
                 delay_s: float = 10.0, failed_attempts: int = 0,
                 urandom: Callable[[int], bytes] = os.urandom) -> None:
        self.desc = desc
        self.ecu = ecu
        self.max_attempts = max(1, max_attempts)
        self.delay_s = delay_s
        self.urandom = urandom
        self.session = SESSION_DEFAULT
        self.last_request_s = now_s
        self.unlocked = False
        self.seed: bytes | None = None
        self.failed_attempts = failed_attempts
        # Locked out when the stored count reached the limit: the delay runs again from power-on.
        self.delay_until_s = now_s + delay_s if failed_attempts >= self.max_attempts else now_s
        self.pending: _Pending | None = None
        self.requests = 0
        self.negatives = 0

    # --- entry points ----------------------------------------------------------------------

    def handle(self, now_s: float, request: bytes, functional: bool = False) -> bytes | None:
        """The response to ``request`` (None: no response). Never raises."""
        if not request:
            return None
        self.requests += 1
        self.last_request_s = now_s
        sid = request[0]
        try:
            if self.pending is not None:
                # The tester waits for the pending answer on the physical response ID: nothing else goes there
                # for a keep-alive (TesterPresent, suppressed: it restarts S3) or a functional request.
                if functional or _suppressed_tester_present(request):
                    return None
                raise NrcError(BUSY_REPEAT)
            response = self._dispatch(now_s, sid, bytes(request), functional)
            if response is not None and len(response) > MAX_RESPONSE_BYTES:
                raise NrcError(RESPONSE_TOO_LONG)  # never a cut answer
            return response
        except NrcError as nrc:
            if functional and nrc.code in FUNCTIONAL_SILENT:
                return None
            self.negatives += 1
            return negative(sid, nrc.code)
        except Exception:  # a request must never stop the daemon
            LOG.exception("diagnostic request %s failed", bytes(request[:8]).hex())
            self.negatives += 1
            return negative(sid, GENERAL_REJECT)

    def poll(self, now_s: float) -> list[bytes]:
        """Responses due without a request: pending writes, and the S3 timeout."""
        out: list[bytes] = []
        p = self.pending
        if p is not None:
            if p.job.ticket.done:
                self.pending = None
                self.last_request_s = now_s
                if p.job.ticket.ok:
                    try:
                        out.append(bytes((p.sid + 0x40,)) + p.job.apply(p.job.ticket.result))
                    except NrcError as nrc:
                        out.append(negative(p.sid, nrc.code))
                else:
                    if p.on_fail is not None:
                        p.on_fail()
                    out.append(negative(p.sid, p.fail_nrc))
            elif now_s - p.since_s > PENDING_LIMIT_S:
                self.pending = None
                out.append(negative(p.sid, p.fail_nrc))
            elif now_s - p.last_78_s >= PENDING_REPEAT_S:
                p.last_78_s = now_s
                out.append(negative(p.sid, RESPONSE_PENDING))
        if (self.session != SESSION_DEFAULT and self.pending is None
                and now_s - self.last_request_s > self.desc.s3_s):
            LOG.info("diagnostics: S3 timeout, back to the default session")
            self._to_default()
        return out

    # --- dispatch ----------------------------------------------------------------------------

    def _dispatch(self, now_s: float, sid: int, req: bytes, functional: bool) -> bytes | None:
        handler = self._handlers().get(sid)
        if handler is None:
            raise NrcError(SERVICE_NOT_SUPPORTED)
        if sid in EXTENDED_ONLY and self.session != SESSION_EXTENDED:
            raise NrcError(SERVICE_NOT_IN_SESSION)
        suppress = False
        if sid in SUBFUNCTION_SIDS:
            if len(req) < 2:
                raise NrcError(INCORRECT_LENGTH)
            suppress = bool(req[1] & 0x80)
            req = req[:1] + bytes((req[1] & 0x7F,)) + req[2:]
        data = handler(now_s, req)
        if data is None:  # pending: the 0x78 now, the answer from poll()
            return negative(sid, RESPONSE_PENDING)
        return None if suppress else bytes((sid + 0x40,)) + data

    def _handlers(self) -> dict[int, Callable[[float, bytes], bytes | None]]:
        return {DSC: self._session_control, ECU_RESET: self._ecu_reset, CLEAR_DTC: self._clear_dtc,
                READ_DTC: self._read_dtc, RDBI: self._read_did, SECURITY: self._security,
                WDBI: self._write_did, ROUTINE: self._routine, TESTER_PRESENT: self._tester_present}

    def _start(self, now_s: float, sid: int, job: Job | None, fail_nrc: int = PROGRAMMING_FAILURE,
               on_fail: Callable[[], None] | None = None) -> None:
        if job is None:
            raise NrcError(BUSY_REPEAT)
        self.pending = _Pending(sid, job, now_s, now_s, fail_nrc, on_fail)

    def _to_default(self) -> None:
        self.session = SESSION_DEFAULT
        self._lock()
        self.ecu.session_ended()

    def _lock(self) -> None:
        self.unlocked = False
        self.seed = None

    # --- 0x10, 0x11, 0x3E --------------------------------------------------------------------

    def _session_control(self, _now_s: float, req: bytes) -> bytes:
        if len(req) != 2:
            raise NrcError(INCORRECT_LENGTH)
        sub = req[1]
        if sub not in (SESSION_DEFAULT, SESSION_EXTENDED):
            raise NrcError(SUBFUNCTION_NOT_SUPPORTED)
        if sub == SESSION_DEFAULT:
            self._to_default()
        else:
            self.session = sub
            self._lock()
        p2_ms = round(self.desc.p2_s * 1e3)
        p2_star_10ms = round(self.desc.p2_star_s * 100)
        return bytes((sub,)) + struct.pack(">HH", p2_ms, p2_star_10ms)

    def _ecu_reset(self, _now_s: float, req: bytes) -> bytes:
        if len(req) != 2:
            raise NrcError(INCORRECT_LENGTH)
        if req[1] != SOFT_RESET:
            raise NrcError(SUBFUNCTION_NOT_SUPPORTED)
        self._to_default()
        self.ecu.soft_reset()
        return bytes((SOFT_RESET,))

    def _tester_present(self, _now_s: float, req: bytes) -> bytes:
        if len(req) != 2:
            raise NrcError(INCORRECT_LENGTH)
        if req[1] != 0x00:
            raise NrcError(SUBFUNCTION_NOT_SUPPORTED)
        return b"\x00"

    # --- 0x14, 0x19 -----------------------------------------------------------------------------

    def _clear_dtc(self, now_s: float, req: bytes) -> bytes | None:
        if len(req) != 4:
            raise NrcError(INCORRECT_LENGTH)
        group = int.from_bytes(req[1:4], "big")
        if group == 0xFFFFFF:
            codes = None
        elif group in self.ecu.dtcs.records:
            codes = [group]
        else:
            raise NrcError(REQUEST_OUT_OF_RANGE)
        self._start(now_s, CLEAR_DTC, self.ecu.clear_dtcs(codes))
        return None

    def _read_dtc(self, _now_s: float, req: bytes) -> bytes:
        if len(req) < 2:
            raise NrcError(INCORRECT_LENGTH)
        sub = req[1]
        mem = self.ecu.dtcs
        if sub in (0x01, 0x02):
            if len(req) != 3:
                raise NrcError(INCORRECT_LENGTH)
            found = mem.matching(req[2])
            if sub == 0x01:
                return bytes((0x01, D.AVAILABILITY_MASK, 0x01)) + struct.pack(">H", len(found))
            return bytes((0x02, D.AVAILABILITY_MASK)) + b"".join(_dtc_bytes(r.code, r.status) for r in found)
        if sub == 0x0A:
            if len(req) != 2:
                raise NrcError(INCORRECT_LENGTH)
            rows = sorted(mem.records.values(), key=lambda r: r.code)
            return bytes((0x0A, D.AVAILABILITY_MASK)) + b"".join(_dtc_bytes(r.code, r.status) for r in rows)
        if sub == 0x04:
            if len(req) != 6:
                raise NrcError(INCORRECT_LENGTH)
            code = int.from_bytes(req[2:5], "big")
            record = mem.records.get(code)
            if record is None or req[5] not in (self.desc.snapshot_record, 0xFF):
                raise NrcError(REQUEST_OUT_OF_RANGE)
            return bytes((0x04,)) + _dtc_bytes(code, record.status) + (record.snapshot or b"")
        raise NrcError(SUBFUNCTION_NOT_SUPPORTED)

    # --- 0x22, 0x2E -----------------------------------------------------------------------------

    def _read_did(self, _now_s: float, req: bytes) -> bytes:
        if len(req) < 3 or len(req) % 2 != 1 or (len(req) - 1) // 2 > MAX_DIDS_PER_READ:
            raise NrcError(INCORRECT_LENGTH)
        asked = [int.from_bytes(req[i: i + 2], "big") for i in range(1, len(req), 2)]
        known = [did for did in asked if did in self.desc.dids]  # unknown ones are left out of the answer
        if not known:
            raise NrcError(REQUEST_OUT_OF_RANGE)
        if 1 + sum(2 + self.desc.dids[did].size for did in known) > MAX_RESPONSE_BYTES:
            raise NrcError(RESPONSE_TOO_LONG)  # known from the sizes: nothing is read
        # Each DID is read once however often the request repeats it: the work is bounded by the distinct DIDs.
        data = {did: self.ecu.read_did(did) for did in dict.fromkeys(known)}
        return b"".join(did.to_bytes(2, "big") + data[did] for did in known)

    def _write_did(self, now_s: float, req: bytes) -> bytes | None:
        if len(req) < 4:
            raise NrcError(INCORRECT_LENGTH)
        did = int.from_bytes(req[1:3], "big")
        spec = self.desc.dids.get(did)
        if spec is None or spec.write_session is None or spec.write_session != self.session:
            raise NrcError(REQUEST_OUT_OF_RANGE)
        if spec.write_security and not self.unlocked:
            raise NrcError(SECURITY_ACCESS_DENIED)
        if len(req) - 3 != spec.size:
            raise NrcError(INCORRECT_LENGTH)
        self._start(now_s, WDBI, self.ecu.write_gains(req[3:], self.desc.security_level))
        return None

    # --- 0x27 ------------------------------------------------------------------------------------

    def _security(self, now_s: float, req: bytes) -> bytes | None:
        sub = req[1]
        level = self.desc.security_level
        if sub not in (level, level + 1):
            raise NrcError(SUBFUNCTION_NOT_SUPPORTED)
        if sub == level:
            if len(req) != 2:
                raise NrcError(INCORRECT_LENGTH)
            if now_s < self.delay_until_s:
                raise NrcError(DELAY_NOT_EXPIRED)
            if self.unlocked:
                return bytes((sub,)) + bytes(self.desc.seed_bytes)
            if self.ecu.key_ok(b"", b"") is None:
                raise NrcError(CONDITIONS_NOT_CORRECT)  # no secret on this ECU: nobody can unlock
            self.seed = self.urandom(self.desc.seed_bytes)
            return bytes((sub,)) + self.seed
        if len(req) < 3:
            raise NrcError(INCORRECT_LENGTH)
        if now_s < self.delay_until_s:
            raise NrcError(DELAY_NOT_EXPIRED)
        seed, self.seed = self.seed, None  # a seed answers one key only
        if seed is None:
            raise NrcError(REQUEST_SEQUENCE_ERROR)
        if self.ecu.key_ok(seed, req[2:]):
            self.unlocked = True
            if self.failed_attempts == 0:
                return bytes((sub,))
            self.failed_attempts = 0
            ticket = self.ecu.save_attempts(0)
            job = None if ticket is None else Job(ticket, lambda _r: bytes((sub,)))
            self._start(now_s, SECURITY, job, CONDITIONS_NOT_CORRECT, self._lock)
            return None
        self.failed_attempts += 1
        code = INVALID_KEY
        if self.failed_attempts >= self.max_attempts:
            self.delay_until_s = now_s + self.delay_s
            code = EXCEEDED_ATTEMPTS

        def answer(_result: Any) -> bytes:
            raise NrcError(code)

        ticket = self.ecu.save_attempts(self.failed_attempts)
        # The count is kept in memory even when the store is busy: the lockout holds regardless.
        self._start(now_s, SECURITY, None if ticket is None else Job(ticket, answer), code)
        return None

    # --- 0x31 ------------------------------------------------------------------------------------

    def _routine(self, now_s: float, req: bytes) -> bytes | None:
        if len(req) < 4:
            raise NrcError(INCORRECT_LENGTH)
        sub = req[1]
        if sub not in (0x01, 0x02, 0x03):
            raise NrcError(SUBFUNCTION_NOT_SUPPORTED)
        rid = int.from_bytes(req[2:4], "big")
        routine = self.desc.routines.get(rid)
        if routine is None:
            raise NrcError(REQUEST_OUT_OF_RANGE)
        if routine.session != self.session:
            raise NrcError(REQUEST_OUT_OF_RANGE)
        if routine.security and not self.unlocked:
            raise NrcError(SECURITY_ACCESS_DENIED)
        head = bytes((sub,)) + req[2:4]
        if sub == 0x01:
            if len(req) - 4 != routine.record_size(routine.start):
                raise NrcError(INCORRECT_LENGTH)
            started = self.ecu.start_routine(routine, req[4:], now_s)
            if isinstance(started, bytes):
                return head + started
            apply = started.apply
            started.apply = lambda result: head + apply(result)
            self._start(now_s, ROUTINE, started, CONDITIONS_NOT_CORRECT)
            return None
        if len(req) != 4:
            raise NrcError(INCORRECT_LENGTH)
        if sub == 0x02:
            return head + self.ecu.stop_routine(routine, now_s)
        return head + self.ecu.routine_results(routine)


def _suppressed_tester_present(request: bytes) -> bool:
    return len(request) == 2 and request[0] == TESTER_PRESENT and request[1] == 0x80


def _dtc_bytes(code: int, status: int) -> bytes:
    return code.to_bytes(3, "big") + bytes((status & D.AVAILABILITY_MASK,))
