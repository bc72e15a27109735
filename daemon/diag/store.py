"""The diagnostic store: DTC memory, calibration history and security state in SQLite.

SQLite (stdlib ``sqlite3``) in WAL mode with ``synchronous=FULL``: a SIGKILL or a power cut
loses at most the transaction in flight and never corrupts the file. A store that fails
``PRAGMA integrity_check`` (or is not a database at all) at start is moved aside as
``<path>.corrupt-<unix time>``, reported in :attr:`Store.replaced`, and a new one is created.

Reads happen once, at start (:meth:`Store.load`). Every write is done by one writer thread
(:class:`Writer`) so the control loop never waits for a disk: DTC records are coalesced by
code (at most one pending record per DTC, so the backlog is bounded by the number of DTCs),
other operations go through a bounded queue and answer with a :class:`Ticket` the loop polls.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from affosmc.base.config import ConfigError

LOG = logging.getLogger(__name__)

SCHEMA_VERSION = 1
QUEUE_SIZE = 16  # pending non-DTC operations; a full queue answers "busy" (NRC 0x21)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS dtc (
    code INTEGER PRIMARY KEY, status INTEGER NOT NULL, occurrence INTEGER NOT NULL,
    confirmation INTEGER NOT NULL, snapshot BLOB);
CREATE TABLE IF NOT EXISTS calibration (
    version INTEGER PRIMARY KEY AUTOINCREMENT, time_s REAL NOT NULL, security_level INTEGER NOT NULL,
    kind TEXT NOT NULL, old TEXT NOT NULL, new TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS security (level INTEGER PRIMARY KEY, failed_attempts INTEGER NOT NULL);
"""


@dataclass
class DtcRecord:
    """The stored state of one DTC."""

    code: int
    status: int
    occurrence: int = 0  # passed -> failed transitions since the last clear (saturates at 255)
    confirmation: int = 0  # consecutive failed monitor reports (saturates at the threshold)
    snapshot: bytes | None = None  # encoded snapshot record 0x01 at the first failure since clear


@dataclass(frozen=True)
class CalibrationVersion:
    """One entry of the calibration history (version 0, the YAML default, is not stored)."""

    version: int
    time_s: float  # unix time
    security_level: int
    kind: str  # "write" or "rollback"
    old: dict[str, float]
    new: dict[str, float]


@dataclass
class Loaded:
    """What the store held at start."""

    dtcs: dict[int, DtcRecord] = field(default_factory=dict)
    calibrations: list[CalibrationVersion] = field(default_factory=list)
    active_version: int = 0
    failed_attempts: dict[int, int] = field(default_factory=dict)  # security level -> count

    def gains(self, version: int | None = None) -> dict[str, float]:
        """The gains a version sets (empty for version 0, the YAML default)."""
        v = self.active_version if version is None else version
        return next((dict(c.new) for c in self.calibrations if c.version == v), {})


class Ticket:
    """The outcome of a queued write, filled in by the writer thread."""

    def __init__(self) -> None:
        self.done = False
        self.ok = False
        self.result: Any = None
        self.error = ""

    def finish(self, ok: bool, result: Any = None, error: str = "") -> None:
        self.ok, self.result, self.error = ok, result, error
        self.done = True  # last: the reader sees a complete ticket


OPEN_TIMEOUT_S = 5.0  # s a connection waits for another one's lock before it gives up


def connect(path: str) -> sqlite3.Connection:
    """A connection in WAL mode with synchronous=FULL, schema created."""
    conn = sqlite3.connect(path, timeout=OPEN_TIMEOUT_S, isolation_level=None)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=FULL")
    conn.executescript(_SCHEMA)
    conn.execute("INSERT OR IGNORE INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
    conn.execute("INSERT OR IGNORE INTO meta VALUES ('active_version', '0')")
    return conn


def _healthy(path: str) -> str | None:
    """None when ``path`` is missing or passes the integrity check, else the problem."""
    if not os.path.exists(path):
        return None
    try:
        conn = sqlite3.connect(path, timeout=OPEN_TIMEOUT_S)
        try:
            rows = conn.execute("PRAGMA integrity_check").fetchall()
            if _has_table(conn, "dtc"):
                conn.execute("SELECT count(*) FROM dtc").fetchall()
        finally:
            conn.close()
    except sqlite3.Error as exc:
        if _is_corruption(exc):
            return str(exc)
        raise  # locked by another process, a folder, no permission: not the file's fault, nothing moved
    return None if rows == [("ok",)] else "; ".join(str(r[0]) for r in rows[:3])


_CORRUPTION_CODES = (11, 26)  # SQLITE_CORRUPT, SQLITE_NOTADB (primary result codes)
_BUSY_CODES = (5, 6)  # SQLITE_BUSY, SQLITE_LOCKED


class StoreBusyError(Exception):
    """Another process holds the store's write lock: it may let go (systemd restarts the daemon: exit 69)."""


def _is_kind(exc: sqlite3.Error, codes: tuple[int, ...], words: tuple[str, ...]) -> bool:
    """``exc``'s primary result code is one of ``codes`` (Python 3.11 on), else its text has one of ``words``."""
    code = getattr(exc, "sqlite_errorcode", None)
    if code is not None:
        return (int(code) & 0xFF) in codes
    return any(word in str(exc) for word in words)


def _is_busy(exc: sqlite3.Error) -> bool:
    return _is_kind(exc, _BUSY_CODES, ("locked", "busy"))


def _is_corruption(exc: sqlite3.Error) -> bool:
    """The file itself is damaged or not a database (not: busy, locked, cannot open, read-only)."""
    return _is_kind(exc, _CORRUPTION_CODES, ("malformed", "not a database"))


def _has_table(conn: sqlite3.Connection, name: str) -> bool:
    return conn.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", (name,)).fetchone() is not None


def _unusable(path: str, exc: sqlite3.Error) -> Exception:
    """Why a store that is not damaged cannot be opened: held by another process, or not openable here."""
    if _is_busy(exc):
        return StoreBusyError(f"diag.store {path}: another process held a write lock on it for "
                              f"{OPEN_TIMEOUT_S:g} s ({exc})")
    return ConfigError("diag.store", f"{path}: cannot open it ({exc}): a folder, or no permission")


MEMORY = ":memory:"  # the store kept in memory only (lost at exit)


def store_path(configured: str | None, environ: Mapping[str, str]) -> str:
    """The store's file: ``diag.store``; when null, ``$STATE_DIRECTORY/diag.sqlite`` under systemd
    (StateDirectory=), else :data:`MEMORY`."""
    if configured is not None:
        return configured
    state = environ.get("STATE_DIRECTORY", "").split(":")[0]
    return os.path.join(state, "diag.sqlite") if state else MEMORY


def check_path(path: str) -> None:
    """ConfigError naming ``diag.store`` when ``path`` can never be the store: a folder, a file this process
    may not read and write, or one it may not create (with SQLite's ``-wal`` and ``-shm`` files beside it).
    Nothing is created or changed: ``affosmc check-config`` runs it as the daemon does before it opens the
    store. A file that is not a database is no error (the daemon moves it aside and starts empty)."""
    if path in (MEMORY, ""):  # SQLite's in-memory and temporary databases: no file of ours
        return
    full = os.path.abspath(path)
    if os.path.isdir(full):
        raise ConfigError("diag.store", f"{path}: a folder, not a file")
    if os.path.exists(full) and not os.access(full, os.R_OK | os.W_OK):
        raise ConfigError("diag.store", f"{path}: no permission to read and write it")
    folder = os.path.dirname(full)
    while not os.path.exists(folder):  # the daemon creates the missing folders
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder):
        raise ConfigError("diag.store", f"{path}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError("diag.store", f"{path}: no permission to create files in {folder}")


class Store:
    """The diagnostic database file (see the module doc)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.replaced: str | None = None  # where a corrupt store was moved, when one was
        check_path(path)
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        try:
            problem = _healthy(path)
        except sqlite3.Error as exc:
            raise _unusable(path, exc) from exc
        if problem is not None:
            aside = f"{path}.corrupt-{int(time.time())}"
            for suffix in ("", "-wal", "-shm"):
                if os.path.exists(path + suffix):
                    os.replace(path + suffix, aside + suffix)
            self.replaced = aside
            LOG.error("diagnostic store %s failed its integrity check (%s): moved to %s, starting empty",
                      path, problem, aside)
        try:
            connect(path).close()
        except sqlite3.Error as exc:
            raise _unusable(path, exc) from exc

    def load(self) -> Loaded:
        """Everything committed so far."""
        conn = connect(self.path)
        try:
            out = Loaded()
            for code, status, occ, conf, snap in conn.execute("SELECT code, status, occurrence, confirmation, snapshot "
                                                             "FROM dtc"):
                out.dtcs[int(code)] = DtcRecord(int(code), int(status), int(occ), int(conf),
                                                bytes(snap) if snap is not None else None)
            for row in conn.execute("SELECT version, time_s, security_level, kind, old, new FROM calibration "
                                    "ORDER BY version"):
                out.calibrations.append(CalibrationVersion(int(row[0]), float(row[1]), int(row[2]), str(row[3]),
                                                           json.loads(row[4]), json.loads(row[5])))
            (active,) = conn.execute("SELECT value FROM meta WHERE key='active_version'").fetchone()
            out.active_version = int(active)
            out.failed_attempts = {int(lv): int(n) for lv, n in conn.execute("SELECT level, failed_attempts "
                                                                           "FROM security")}
            return out
        finally:
            conn.close()


# --- the operations (each runs in one transaction on the writer's connection) ---------------------


def put_dtcs(conn: sqlite3.Connection, records: list[DtcRecord]) -> None:
    conn.executemany("INSERT OR REPLACE INTO dtc VALUES (?, ?, ?, ?, ?)",
                     [(r.code, r.status, r.occurrence, r.confirmation, r.snapshot) for r in records])


def add_calibration(conn: sqlite3.Connection, level: int, kind: str, old: dict[str, float],
                    new: dict[str, float], time_s: float) -> int:
    """Insert a version, make it active; its number."""
    cur = conn.execute("INSERT INTO calibration (time_s, security_level, kind, old, new) VALUES (?, ?, ?, ?, ?)",
                       (time_s, level, kind, json.dumps(old, sort_keys=True), json.dumps(new, sort_keys=True)))
    version = int(cur.lastrowid or 0)
    conn.execute("UPDATE meta SET value=? WHERE key='active_version'", (str(version),))
    return version


def set_active(conn: sqlite3.Connection, version: int) -> int:
    conn.execute("UPDATE meta SET value=? WHERE key='active_version'", (str(version),))
    return version


def set_failed_attempts(conn: sqlite3.Connection, level: int, count: int) -> int:
    conn.execute("INSERT OR REPLACE INTO security VALUES (?, ?)", (level, count))
    return count


Operation = Callable[[sqlite3.Connection], Any]


class Writer:
    """The one thread that writes the store (see the module doc)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._ops: queue.Queue[tuple[Operation, Ticket] | None] = queue.Queue(QUEUE_SIZE)
        self._dtcs: dict[int, DtcRecord] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = False
        self.commits = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="diag-store", daemon=True)
        self._thread.start()

    # --- called from the loop (never blocks) ---------------------------------------------

    def put_dtc(self, record: DtcRecord) -> None:
        """Queue a DTC record; an older pending record of the same code is replaced."""
        with self._lock:
            self._dtcs[record.code] = DtcRecord(record.code, record.status, record.occurrence,
                                                record.confirmation, record.snapshot)
        self._wake.set()

    def submit(self, op: Operation) -> Ticket | None:
        """Queue ``op``; None when the queue is full."""
        ticket = Ticket()
        try:
            self._ops.put_nowait((op, ticket))
        except queue.Full:
            return None
        self._wake.set()
        return ticket

    @property
    def idle(self) -> bool:
        with self._lock:
            return not self._dtcs and self._ops.empty()

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until everything queued is committed (tests, shutdown); True when it was."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            done = self.submit(lambda conn: None)
            if done is not None:
                while not done.done and time.monotonic() < deadline:
                    time.sleep(0.001)
                with self._lock:
                    if done.done and not self._dtcs:
                        return True
            time.sleep(0.001)
        return False

    def close(self, timeout_s: float = 5.0) -> None:
        self.flush(timeout_s)
        self._stop = True
        self._wake.set()
        self._thread.join(timeout_s)

    # --- the thread ------------------------------------------------------------------------

    def _run(self) -> None:
        conn = connect(self.path)
        try:
            while not self._stop:
                self._wake.wait(0.1)
                self._wake.clear()
                self._drain(conn)
            self._drain(conn)
        finally:
            conn.close()

    def _drain(self, conn: sqlite3.Connection) -> None:
        with self._lock:
            records, self._dtcs = list(self._dtcs.values()), {}
        if records:
            self._transaction(conn, lambda c: put_dtcs(c, records), None)
        while True:
            try:
                item = self._ops.get_nowait()
            except queue.Empty:
                return
            if item is not None:
                self._transaction(conn, item[0], item[1])

    def _transaction(self, conn: sqlite3.Connection, op: Operation, ticket: Ticket | None) -> None:
        try:
            conn.execute("BEGIN IMMEDIATE")
            result = op(conn)
            conn.execute("COMMIT")
        except Exception as exc:  # a full disk or a broken file must not kill the thread
            self.errors += 1
            with contextlib.suppress(sqlite3.Error):
                conn.execute("ROLLBACK")
            LOG.error("diagnostic store write failed: %s", exc)
            if ticket is not None:
                ticket.finish(False, error=str(exc))
            return
        self.commits += 1
        if ticket is not None:
            ticket.finish(True, result)
