"""CAN logs: a tolerant ``candump -L`` reader, python-can's other formats, a writer and a bus recorder.

:func:`read_log` picks the format by extension as ``can.LogReader`` does: ``.log`` (candump
``-L``) and files without a known extension go through the tolerant line reader below; ``.asc``,
``.blf``, ``.trc``, ``.csv``, ``.db``, ``.mf4`` (with asammdf installed) and their ``.gz`` through
python-can's readers. A file that holds no frame is a :class:`NotALogError`, not an empty log.

Lines look like ``(1.500000) vcan0 101#29C71E603000007D`` with an optional `` R``/`` T`` flag, as
written by ``candump -L``, ``python -m can.logger -f x.log`` and :class:`Recorder`. The reader
parses every line with python-can's :class:`can.CanutilsLogReader`, one line at a time, so a bad
line is counted and reported (:class:`BadLine`) instead of ending the read.

A log may hold the frames of several buses (``candump -L any``: ``can0`` beside ``can1``, a
logger's second channel): :func:`read_channel` reads one of them, and refuses a log of several
channels when none is named (:class:`ChannelError`), since frames of another bus with the same
IDs would be mixed into one stream.
"""

from __future__ import annotations

import argparse
import gzip
import io
import logging
import math
import threading
import zlib
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, TextIO

import can
import yaml
from can.io.player import MESSAGE_READERS

LOG = logging.getLogger(__name__)

DEFAULT_CHANNEL = "vcan0"  # channel name written when a frame carries none


@dataclass(frozen=True)
class BadLine:
    """A log line that is not a candump -L frame."""

    line_no: int  # 1-based
    text: str
    reason: str


@dataclass
class LogContents:
    """Frames of a log in file order, and the lines that could not be read."""

    frames: list[can.Message] = field(default_factory=list)
    bad_lines: list[BadLine] = field(default_factory=list)
    lines: int = 0
    channel: str | None = None  # the channel the frames were taken from (read_channel), None: every frame
    left_out: dict[str, int] = field(default_factory=dict)  # frames of the other channels, by channel


def parse_line(line: str) -> can.Message | None:
    """The frame on one candump -L line, None for a blank line; ValueError when it is not a frame."""
    text = line.split("::", 1)[0].strip()  # tolerate cantools decode's "  :: Message(...)" suffix
    if not text:
        return None
    if not text.startswith("("):
        raise ValueError("not a candump -L line (expected '(timestamp) channel id#data')")
    try:
        msg: can.Message = next(iter(can.CanutilsLogReader(io.StringIO(text + "\n"))))
    except StopIteration:
        return None
    except (ValueError, IndexError) as exc:
        raise ValueError(f"malformed frame: {exc}") from None
    if not msg.is_error_frame and _error_flag(text):
        # candump marks an error frame by CAN_ERR_FLAG in the ID; python-can's reader sees it only with
        # the bus-error class bit, and else reads the class bits as an extended data frame's ID
        msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id & CAN_ERR_MASK,
                          is_extended_id=False, is_error_frame=True, data=msg.data, channel=msg.channel)
    if not msg.is_error_frame and not msg.is_fd and len(msg.data) > 8:
        raise ValueError(f"classical CAN frame with {len(msg.data)} data bytes")
    return msg


CAN_ERR_FLAG = 0x20000000  # linux/can.h: the ID of an error frame
CAN_ERR_MASK = 0x1FFFFFFF


def _error_flag(text: str) -> bool:
    """The candump line's ID has CAN_ERR_FLAG set (8 hex digits)."""
    fields = text.split()
    if len(fields) < 3 or "#" not in fields[2]:
        return False
    ident = fields[2].split("#", 1)[0]
    try:
        return len(ident) == 8 and bool(int(ident, 16) & CAN_ERR_FLAG)
    except ValueError:
        return False


def iter_lines(lines: Iterable[str], bad: list[BadLine]) -> Iterator[can.Message]:
    """Frames of ``lines``; every unreadable line is appended to ``bad``."""
    for no, line in enumerate(lines, start=1):
        try:
            msg = parse_line(line)
        except ValueError as exc:
            bad.append(BadLine(no, line.rstrip("\n")[:200], str(exc)))
            continue
        if msg is not None:
            yield msg


class NotALogError(ValueError):
    """The file is not a CAN log that python-can can read."""


READABLE = ".log (candump -L), .asc, .blf, .trc, .csv, .db, .mf4 (with asammdf), each also .gz"


def log_format(path: str | Path) -> str:
    """The format suffix of ``path`` as ``can.LogReader`` picks it (``.asc`` for ``x.asc.gz``)."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if len(suffixes) >= 2 and suffixes[-1] == ".gz":
        return suffixes[-2]
    return suffixes[-1] if suffixes else ""


def read_log(path: str | Path) -> LogContents:
    """All frames of a CAN log (format by extension); OSError when it cannot be opened, NotALogError
    when it holds no frame or python-can cannot read it."""
    fmt = log_format(path)
    gz = Path(path).suffix.lower() == ".gz"
    if fmt not in MESSAGE_READERS or fmt == ".log":
        if fmt in NOT_LOGS:
            raise NotALogError(f"{path}: not a CAN log but {NOT_LOGS[fmt]} (readable: {READABLE})")
        return _read_candump(path, gz)
    try:
        with can.LogReader(str(path)) as reader:
            frames = list(reader)
    except OSError:
        raise
    except Exception as exc:  # each reader raises its own kind on a foreign file; asammdf missing for .mf4
        raise NotALogError(f"{path}: not a readable {fmt} log: {exc}") from None
    if not frames:
        raise NotALogError(f"{path}: no CAN frame in this {fmt} file")
    return LogContents(frames=frames, bad_lines=[], lines=len(frames))


class ForeignLogError(NotALogError):
    """The log holds no frame of the messages the command reads: a log of another bus (a usage error,
    as a file that is not a CAN log); see :func:`foreign_log_problem`."""


class ChannelError(NotALogError):
    """The log cannot be read as one bus: frames of several channels and no channel named, or
    none on the channel named (a usage error, as a file that is not a CAN log)."""


NO_CHANNEL = "(none)"  # the name of frames that carry no channel (python-can's CSV, an ASC without one)


def channel_of(msg: can.Message) -> str:
    """The channel of a frame as python-can's reader gives it: candump's interface name (``can0``), the
    channel number of an ASC/BLF/TRC log (python-can counts ASC and BLF channels from 0); NO_CHANNEL."""
    channel = msg.channel
    return NO_CHANNEL if channel is None or channel == "" else str(channel)


def channel_counts(frames: Iterable[can.Message]) -> dict[str, int]:
    """Frames per channel (error frames included), in the order the channels first appear."""
    counts: dict[str, int] = {}
    for msg in frames:
        name = channel_of(msg)
        counts[name] = counts.get(name, 0) + 1
    return counts


def counts_text(counts: dict[str, int]) -> str:
    """``can0 9256 frames, can1 120 frames``."""
    return ", ".join(f"{name} {n} frame{'s' if n != 1 else ''}" for name, n in counts.items())


def select_channel(contents: LogContents, channel: str | None, path: str | Path = "") -> LogContents:
    """The frames of ``contents`` on ``channel``; with ``channel`` None, all of them when the log holds
    one channel. ChannelError when it holds several and none is named, or none on the one named."""
    counts = channel_counts(contents.frames)
    if channel is None:
        if len(counts) > 1:
            raise ChannelError(f"{path}: frames of {len(counts)} channels ({counts_text(counts)}); "
                               "--channel NAME reads one of them")
        only = next(iter(counts), None)
        return LogContents(frames=contents.frames, bad_lines=contents.bad_lines, lines=contents.lines,
                           channel=None if only == NO_CHANNEL else only)
    if channel not in counts:
        raise ChannelError(f"{path}: no frame on channel {channel!r} (the log's channels: {counts_text(counts)})")
    frames = [msg for msg in contents.frames if channel_of(msg) == channel]
    return LogContents(frames=frames, bad_lines=contents.bad_lines, lines=contents.lines, channel=channel,
                       left_out={name: n for name, n in counts.items() if name != channel})


def read_channel(path: str | Path, channel: str | None = None) -> LogContents:
    """:func:`read_log`, then :func:`select_channel`: the frames of one bus (``channel``, or the log's only one)."""
    return select_channel(read_log(path), channel, path)


SEEN_IDS_SHOWN = 5  # the most frequent IDs a log of another bus is told by


def foreign_log_problem(contents: LogContents, path: str | Path, wanted: Mapping[int, str], nothing_to: str,
                        names: Mapping[int, str] | None = None) -> str | None:
    """None when a data frame of ``contents`` has a standard ID of ``wanted`` (ID -> message name); else
    one line: a log of another bus, with the IDs it holds instead, the most frequent first, and their
    counts (``names``: message names to give beside them, e.g. the DBC's diagnostic messages).
    ``nothing_to``: what cannot be done (``"nothing to replay"``)."""
    seen: Counter[tuple[int, bool]] = Counter()
    errors = remote = 0
    for msg in contents.frames:
        if msg.is_error_frame:
            errors += 1
        elif msg.is_remote_frame:
            remote += 1
        elif not msg.is_extended_id and msg.arbitration_id in wanted:
            return None
        else:
            seen[(msg.arbitration_id, bool(msg.is_extended_id))] += 1
    names = names or {}
    shown = []
    for (ident, extended), n in seen.most_common(SEEN_IDS_SHOWN):
        text = f"0x{ident:08X} (extended)" if extended else f"0x{ident:X}"
        name = names.get(ident) if not extended else None
        shown.append(f"{text}{f' {name}' if name else ''} ({n} frame{'s' if n != 1 else ''})")
    if len(seen) > SEEN_IDS_SHOWN:
        shown.append(f"{len(seen) - SEEN_IDS_SHOWN} more IDs")
    other = [f"{k} {what} frame{'s' if k != 1 else ''}" for k, what in ((errors, "error"), (remote, "remote")) if k]
    holds = "; ".join(filter(None, [f"IDs seen: {', '.join(shown)}" if shown else "", ", ".join(other)]))
    n = len(contents.frames)
    return (f"{path}: {nothing_to}: none of its {n} frame{'s' if n != 1 else ''} has the ID of "
            f"{', '.join(dict.fromkeys(wanted.values()))}{' (a log of another bus?)' if seen else ''}; {holds}")


# Files users give by mistake, by extension: said by name instead of "0 frames".
NOT_LOGS = {".dbc": "a CAN database (DBC)", ".arxml": "an AUTOSAR database (ARXML)", ".yaml": "a YAML file",
            ".yml": "a YAML file", ".npz": "a NumPy archive (an emulator trace? use --truth)", ".json": "a JSON file"}


def _read_candump(path: str | Path, gz: bool = False) -> LogContents:
    """A candump -L file, plain or gzip'd, line by line: a file cut short (a recorder killed, a copy
    interrupted) gives the frames up to the cut and one bad line for the rest."""
    out = LogContents()
    opener = gzip.open if gz else open
    with opener(path, "rt", encoding="ascii", errors="replace") as fh:
        counted = _Counting(fh)
        try:
            for msg in iter_lines(counted, out.bad_lines):
                out.frames.append(msg)
        except (EOFError, gzip.BadGzipFile, zlib.error) as exc:
            out.bad_lines.append(BadLine(counted.n + 1, "", f"the compressed file ends early ({exc}): "
                                                            "the rest of the log is lost"))
        out.lines = counted.n
    if not out.frames and out.bad_lines:
        first = out.bad_lines[0]
        raise NotALogError(f"{path}: not a CAN log: none of its {out.lines} lines is a candump -L frame "
                           f"(line {first.line_no}: {first.reason}; readable: {READABLE})")
    if not out.frames:  # an empty file, or blank lines only: nothing to inspect or replay
        what = "it is empty" if out.lines == 0 else f"its {out.lines} lines are blank"
        raise NotALogError(f"{path}: not a CAN log: no frame in it ({what})")
    return out


class _Counting:
    """Iterates lines of a file and counts them."""

    def __init__(self, fh: TextIO) -> None:
        self.fh = fh
        self.n = 0

    def __iter__(self) -> Iterator[str]:
        for line in self.fh:
            self.n += 1
            yield line


def write_log(path: str | Path, frames: Iterable[can.Message], channel: str = DEFAULT_CHANNEL) -> int:
    """Write ``frames`` as a candump -L file; returns the number written."""
    n = 0
    with can.CanutilsLogWriter(str(path), channel=channel) as writer:
        for msg in frames:
            writer.on_message_received(msg)
            n += 1
    return n


class _ChannelWriter(can.Listener):
    """Writes every received frame under one channel name (a remote bus reports its URL)."""

    def __init__(self, writer: can.CanutilsLogWriter, channel: str) -> None:
        self.writer = writer
        self.channel = channel
        self.count = 0
        self.ids: set[int] = set()
        self.lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        msg.channel = self.channel
        with self.lock:
            self.writer.on_message_received(msg)
            self.count += 1
            self.ids.add(msg.arbitration_id)


class Recorder:
    """Records every frame seen on ``bus_config``'s bus into a candump -L file, until closed.

    The recorder opens its own bus (it must see the traffic of both bench processes), so on
    SocketCAN it needs no filters and on the loopback hub it is one more client.
    """

    def __init__(self, bus_config: dict[str, Any], path: str | Path, channel: str = DEFAULT_CHANNEL) -> None:
        self.path = Path(path)
        self.bus = can.Bus(**bus_config)
        try:
            self.writer = can.CanutilsLogWriter(str(self.path), channel=channel)
        except BaseException:
            self.bus.shutdown()  # a log that cannot be written must not leave the bus open
            raise
        self.listener = _ChannelWriter(self.writer, channel)
        self.notifier = can.Notifier(self.bus, [self.listener], timeout=0.1)

    @property
    def frames(self) -> int:
        return self.listener.count

    def seen(self, frame_id: int) -> bool:
        """True once a frame with ``frame_id`` was recorded."""
        return frame_id in self.listener.ids

    def close(self) -> None:
        """Stop recording, flush the file and shut the bus down; idempotent."""
        if self.notifier is None:
            return
        self.notifier.stop()
        self.notifier = None  # type: ignore[assignment]
        with self.listener.lock:
            self.writer.stop()
        self.bus.shutdown()
        LOG.info("recorded %d frames to %s", self.frames, self.path)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def time_scale_beside(log: str | Path) -> float | None:
    """The run's time scale (wall s per scenario s) of the emulator.yaml or daemon.yaml next to ``log``
    (a bench run's folder: ``time_scale``, ``run.time_scale``); None when neither says."""
    for name, keys in (("emulator.yaml", ("time_scale",)), ("daemon.yaml", ("run", "time_scale"))):
        try:
            data: Any = yaml.safe_load(Path(log).with_name(name).read_text())
            for key in keys:
                data = data[key]
            value = float(data)
        except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
            continue
        if math.isfinite(value) and value >= 1.0:
            return value
    return None


def time_scale_arg(text: str) -> float:
    """``--time-scale``: wall s per scenario s, 1..1000 (as ``bench --time-scale``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 1.0 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f"must be 1..1000, got {value:g}")
    return value
