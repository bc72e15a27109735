"""``affosmc inspect LOG``: decode a candump -L log with the DBC and report on it.

One bus is read: the log's only channel, or ``--channel NAME`` of a log that holds several (a log
of several channels without it is a usage error: frames of two buses with the same IDs are never
mixed into one stream). A log whose data frames have none of the DBC's application messages is
one of another bus: a usage error naming the IDs it holds (``canlog.foreign_log_problem``).

Per message: frame count, rate against the DBC cycle time, counter gaps (frames lost), repeats,
frames out of sequence, CRC and DLC errors, timeouts (gaps longer than ``TIMEOUT_CYCLES`` cycle
times); frames with unknown IDs and unreadable lines are counted. Only the frames a receiver
accepts are used (:class:`_Receivers`): each message's frames go through the E2E check of the
daemon's supervision (the :class:`affosmc.daemon.supervision.Supervisor` itself for the messages
the daemon reads, its counter checker with its ``counter_max_gap`` for the others), so a stray
frame whose CRC happens to pass but whose counter is out of sequence is counted, not used.
From the decoded signals it rebuilds a :class:`affosmc.emulator.trace.RunTrace` on the sample-set
grid (SensorAccel/SensorStroke, 500 Hz) and computes the comfort metrics of ``affosmc sim``:

- heave/roll/pitch: the emulator's truth trace (``--truth``) when given, else EmuTruth frames
  (25 Hz, held; 50 Hz in logs recorded before VehicleMotion), else a least-squares fit of the
  four G-sensors to the body geometry;
- travel from SensorStroke (mean removed), steps from DamperStatus, tracking from
  ControllerDiagErr, tyre load only from ``--truth``;
- the vehicle speed from VehicleMotion: the median, over the scenario, of the speeds the daemon's
  supervision would use (its frames fed through a :class:`affosmc.daemon.supervision.Supervisor`
  with the default settings: E2E checks, timeout, the sender's valid flag, the DBC range and
  0xFFFF, ``speed_max_mps``, the rate limit); a log recorded before VehicleMotion existed has it
  in EmuTruth's bytes 6..7 (read from there only when the log has no VehicleMotion frame:
  ``registry.legacy_truth_speed_mps``); else it is unknown (None in the metrics; ``--speed``
  gives it).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from affosmc.base.exits import EX_USAGE
from affosmc.base.laws import BY_MODE, HAS_REFERENCE
from affosmc.daemon.supervision import Supervisor
from affosmc.dbc import registry
from affosmc.dbc.busload import frame_bits_worst
from affosmc.dbc.codec import FrameCodec, codecs
from affosmc.dbc.e2e import REPEATED, WRONG_SEQUENCE, CounterChecker, E2EStatus
from affosmc.emulator import plant as P
from affosmc.emulator.hil import SENSOR_PERIOD_S, START_STEP
from affosmc.emulator.road import KINDS as ROAD_KINDS
from affosmc.emulator.trace import N_T, T_HEAVE, T_PITCH, T_TYRE, RunTrace
from affosmc.tools.canlog import (
    READABLE,
    BadLine,
    ForeignLogError,
    LogContents,
    NotALogError,
    counts_text,
    foreign_log_problem,
    read_channel,
    time_scale_arg,
    time_scale_beside,
)
from affosmc.tools.figures import FORMATS, output_dir, write_plots
from affosmc.tools.metrics import format_table, trace_metrics
from affosmc.tools.sim import road_arg, speed_arg

BODY_SIGNALS = (registry.HEAVE_ACCEL, registry.ROLL_ACCEL, registry.PITCH_ACCEL)  # EmuTruth
TIMEOUT_CYCLES = 3  # a gap longer than this many cycle times is a timeout
COUNTER_MODULO = registry.COUNTER_MODULO
SETTLE_S = 2.0  # s left out of the metrics, as in ``affosmc sim``
SAME_TICK_S = 1e-4  # s, frames logged this close are of one emulator tick (sent together, stamped apart)


@dataclass
class MessageStats:
    """What the log holds of one DBC message."""

    name: str
    frame_id: int
    cycle_s: float  # DBC GenMsgCycleTime
    count: int = 0
    rate_hz: float | None = None  # measured: (count - 1) / (last - first), per scenario s (time_scale applied)
    dbc_rate_hz: float = 0.0
    counter_gaps: int = 0  # steps between accepted frames that skip sender frames (frames lost)
    frames_lost: int = 0  # sender frames missing by the counter (a gap of 16+ frames resolved by the time)
    repeats: int = 0  # good CRC, the counter of the frame accepted last: refused (repeated)
    wrong_sequence: int = 0  # good CRC, a counter jump beyond counter_max_gap: refused, as the daemon's
    reordered: int = 0  # of those, frames that came after a later frame of their message (not lost)
    crc_errors: int = 0
    dlc_errors: int = 0
    timeouts: int = 0  # gaps > TIMEOUT_CYCLES cycle times
    max_gap_s: float | None = None  # scenario s (a slow-motion log's wall gaps / time_scale)


@dataclass
class Series:
    """Decoded frames of one message that the receiver accepts (DLC, CRC, counter), in log order."""

    t_s: np.ndarray  # (n,) log timestamps
    counter: np.ndarray  # (n,) int
    values: np.ndarray  # (n, signals) SI


@dataclass
class LogAnalysis:
    """Everything ``inspect`` reports about one log.

    ``duration_s``/``bits_on_wire`` cover the span of the sensor frames when the log has any
    (the bus load while the loop runs), else the whole log.
    """

    path: str
    lines: int
    frames: int
    duration_s: float
    stats: dict[str, MessageStats]
    unknown_ids: dict[int, int]
    bad_lines: list[BadLine]
    series: dict[str, Series] = field(repr=False)
    diag_frames: dict[str, int] = field(default_factory=dict)  # frames of the DBC's diagnostic (ISO-TP) messages
    error_frames: int = 0  # CAN error frames in the log
    bits_on_wire: int = 0  # worst-case stuffed bits of the frames inside the measured span
    bitrate_bps: int = registry.BITRATE_BPS
    time_scale: float = 1.0  # wall s per scenario s of the run (a slow-motion bench run: > 1)
    # (time, m/s) of the EmuTruth frames that carry a speed in the layout before VehicleMotion (old logs)
    legacy_speed: tuple[np.ndarray, np.ndarray] = field(default_factory=lambda: (np.zeros(0), np.zeros(0)),
                                                         repr=False)
    speed_frames: list[Any] = field(default_factory=list, repr=False)  # every VehicleMotion frame, as logged
    channel: str | None = None  # the bus read (--channel, or the log's only channel); None: frames carry none
    left_out: dict[str, int] = field(default_factory=dict)  # frames of the log's other channels, by channel

    @property
    def busload_percent(self) -> float | None:
        """Measured worst-case-stuffed bits per second of log, in % of the bit rate."""
        if self.duration_s <= 0.0:
            return None
        return 100.0 * self.bits_on_wire / self.duration_s / self.bitrate_bps


def _counter_stats(st: MessageStats, t: np.ndarray, ctr: np.ndarray, refused: Sequence[tuple[int, int, bool]],
                   time_scale: float = 1.0) -> None:
    """Counter gaps, frames lost, reordered frames and timeouts of one message's accepted frames.

    ``refused``: the frames with a good CRC that the counter check refused, each as (accepted
    frames before it, its counter, whether the frame before it was accepted). A refused frame whose
    counter is one that the accepted frames around it skip was on the bus: that sender frame is
    not lost (a reordered one when it came after the later frame, else a frame of the sender
    refused after a stray one).
    """
    if t.size < 2:
        return
    dt = np.diff(t)
    idx = sample_index(ctr, t, st.cycle_s * time_scale)
    holes = {int(i): set(range(int(idx[i]) + 1, int(idx[i + 1]))) for i in np.flatnonzero(np.diff(idx) > 1)}
    first = int(ctr[0])
    for before, counter, after_accepted in refused:
        for step in (before - 2, before - 1):  # the step into the last accepted frame, the one out of it
            hole = holes.get(step, set())
            match = [h for h in sorted(hole) if (first + h) % COUNTER_MODULO == counter]
            if match:
                hole.discard(match[0])
                st.reordered += int(step == before - 2 and after_accepted)
                break
    st.counter_gaps = sum(1 for h in holes.values() if h)
    st.frames_lost = sum(len(h) for h in holes.values())
    st.timeouts = int(np.sum(dt > TIMEOUT_CYCLES * st.cycle_s * time_scale))
    st.max_gap_s = float(np.max(dt)) / time_scale


class _Receivers:
    """Which frames of a log a receiver accepts, by the daemon's own E2E check.

    The messages the daemon reads (the sensors, DamperStatus, VehicleMotion) go through one
    :class:`Supervisor` with the default settings, on the controller's time (log time /
    ``time_scale``): its counter checks, and its timeouts after which a stream starts a new
    sequence. Every other message gets the supervision's :class:`CounterChecker` with its
    ``counter_max_gap`` (the emulator checks DamperCommand with the same default), which starts a
    new sequence after a gap of more than ``TIMEOUT_CYCLES`` cycles.
    """

    def __init__(self, all_codecs: Mapping[str, FrameCodec], time_scale: float = 1.0) -> None:
        self.time_scale = time_scale
        self.sup = Supervisor()
        sup = self.sup
        self.streams = {s.codec.frame_id: s for s in (sup.accel, sup.stroke, sup.status, sup.speed) if s is not None}
        max_gap = sup.config.counter_max_gap
        self.checkers: dict[str, CounterChecker] = {
            c.name: c.checker(max_gap) for c in all_codecs.values() if c.frame_id not in self.streams}
        self.last_ok_s: dict[str, float] = {}

    def judge(self, msg: Any, codec: FrameCodec, counter: int, crc_ok: bool) -> E2EStatus:
        """The receiver's verdict on one frame of ``codec``'s message (any frame: good or bad)."""
        t = float(msg.timestamp)
        stream = self.streams.get(codec.frame_id)
        if stream is not None:
            accepted, repeated = stream.accepted, self.sup.rejected[REPEATED]
            wrong = self.sup.rejected[WRONG_SEQUENCE]
            self.sup.feed(t / self.time_scale, msg)
            if stream.accepted != accepted:
                return E2EStatus.OK
            if self.sup.rejected[REPEATED] != repeated:
                return E2EStatus.REPEATED
            if self.sup.rejected[WRONG_SEQUENCE] != wrong:
                return E2EStatus.WRONG_SEQUENCE
            return E2EStatus.BAD_CRC if len(msg.data) == codec.dlc else E2EStatus.BAD_DLC
        checker = self.checkers[codec.name]
        last = self.last_ok_s.get(codec.name)
        if last is not None and t - last > TIMEOUT_CYCLES * codec.cycle_time_s * self.time_scale:
            checker.reset()  # the sender stopped: its next frame starts a new sequence
        status = checker.check_fields(len(msg.data), counter, crc_ok)
        if status.accepted:
            self.last_ok_s[codec.name] = t
        return status


@dataclass
class _Tally:
    """One pass over a log's frames: each DBC message's frames, and every data frame's time and bits."""

    stats: dict[str, MessageStats]  # by message, in frame ID order
    times: dict[str, list[float]]  # every frame of the message, good or bad
    rows: dict[str, tuple[list[float], list[int], list[np.ndarray]]]  # time, counter, values of the accepted ones
    receivers: _Receivers
    # good-CRC frames the counter check refused: (accepted frames before it, counter, the one before accepted)
    refused: dict[str, list[tuple[int, int, bool]]] = field(default_factory=dict)
    last_accepted: dict[str, bool] = field(default_factory=dict)  # the message's last good-CRC frame was accepted
    unknown: Counter[int] = field(default_factory=Counter)  # frames of IDs the DBC does not have
    diag: Counter[str] = field(default_factory=Counter)  # frames of the DBC's diagnostic messages, by name
    error_frames: int = 0
    t_all: list[float] = field(default_factory=list)
    bits_each: list[int] = field(default_factory=list)  # worst-case stuffed bits
    legacy_speed: list[tuple[float, float]] = field(default_factory=list)  # EmuTruth of old logs: time, m/s
    speed_frames: list[Any] = field(default_factory=list)  # VehicleMotion's, good or bad (for the supervision)

    def add(self, msg: Any, codec: FrameCodec | None) -> None:
        """One data frame; ``codec`` of its message, None for an ID the DBC does not have."""
        t = float(msg.timestamp)
        self.t_all.append(t)
        self.bits_each.append(frame_bits_worst(len(msg.data)))
        if codec is None:
            self.unknown[msg.arbitration_id] += 1
            return
        st = self.stats[codec.name]
        st.count += 1
        self.times[codec.name].append(t)
        if codec.name == registry.VEHICLE_MOTION:
            self.speed_frames.append(msg)
        if len(msg.data) != codec.dlc:
            self.receivers.judge(msg, codec, -1, False)
            st.dlc_errors += 1
            return
        values, counter, crc_ok = codec.decode(bytes(msg.data))
        status = self.receivers.judge(msg, codec, counter, crc_ok)
        if not crc_ok:
            st.crc_errors += 1
            return
        ts, cs, vs = self.rows[codec.name]
        if not status.accepted:
            if status == E2EStatus.REPEATED:
                st.repeats += 1
            else:
                st.wrong_sequence += 1
                self.refused.setdefault(codec.name, []).append(
                    (len(ts), counter, self.last_accepted.get(codec.name, False)))
            self.last_accepted[codec.name] = False
            return
        self.last_accepted[codec.name] = True
        if codec.name == registry.EMU_TRUTH:
            legacy = registry.legacy_truth_speed_mps(bytes(msg.data))
            if legacy is not None:
                self.legacy_speed.append((t, legacy))
        ts.append(t)
        cs.append(counter)
        vs.append(values)


def analyse(contents: LogContents, path: str = "", time_scale: float = 1.0) -> LogAnalysis:
    """Per-message statistics and decoded series of a read log (``time_scale``: wall s per scenario s)."""
    all_codecs = codecs()
    tally = _tally(contents.frames, all_codecs, time_scale)
    series = {name: _series(tally, name, len(all_codecs[name].signals), time_scale) for name in tally.stats}
    bits, duration = _measured_span(tally, series)
    legacy = np.asarray(tally.legacy_speed, dtype=np.float64).reshape(-1, 2)
    return LogAnalysis(path=path, lines=contents.lines, frames=len(contents.frames), duration_s=duration,
                       stats=tally.stats, unknown_ids=dict(sorted(tally.unknown.items())),
                       diag_frames=dict(sorted(tally.diag.items())), error_frames=tally.error_frames,
                       bad_lines=contents.bad_lines, series=series, bits_on_wire=bits,
                       bitrate_bps=registry.bitrate_bps(), legacy_speed=(legacy[:, 0], legacy[:, 1]),
                       speed_frames=tally.speed_frames, time_scale=time_scale, channel=contents.channel,
                       left_out=dict(contents.left_out))


def _tally(frames: Sequence[Any], all_codecs: Mapping[str, FrameCodec], time_scale: float = 1.0) -> _Tally:
    """Every data frame of the log counted, checked and decoded (error and remote frames skipped)."""
    by_id: dict[int, FrameCodec] = {c.frame_id: c for c in all_codecs.values()}
    stats = {c.name: MessageStats(c.name, c.frame_id, c.cycle_time_s, dbc_rate_hz=1.0 / c.cycle_time_s)
             for c in sorted(all_codecs.values(), key=lambda c: c.frame_id)}
    tally = _Tally(stats, {n: [] for n in stats}, {n: ([], [], []) for n in stats},
                   _Receivers(all_codecs, time_scale))
    diag = {m.frame_id: str(m.name) for m in registry.database().messages if registry.diag_role(m) != "None"}
    for msg in frames:
        if msg.is_error_frame:
            tally.error_frames += 1
            continue
        if msg.is_remote_frame:
            continue
        if not msg.is_extended_id and msg.arbitration_id in diag:  # ISO-TP frames: no E2E to check
            tally.diag[diag[msg.arbitration_id]] += 1
            tally.t_all.append(float(msg.timestamp))
            tally.bits_each.append(frame_bits_worst(len(msg.data)))
            continue
        tally.add(msg, by_id.get(msg.arbitration_id) if not msg.is_extended_id else None)
    return tally


def _series(tally: _Tally, name: str, n_signals: int, time_scale: float = 1.0) -> Series:
    """The accepted frames of message ``name`` as a Series; its measured rate and counter figures set."""
    st = tally.stats[name]
    tt = np.asarray(tally.times[name])
    if tt.size >= 2 and tt[-1] > tt[0]:
        st.rate_hz = (tt.size - 1) / float(tt[-1] - tt[0]) * time_scale
    ts, cs, vs = tally.rows[name]
    s = Series(np.asarray(ts, dtype=np.float64), np.asarray(cs, dtype=np.int64),
               np.asarray(vs, dtype=np.float64).reshape(len(vs), n_signals))
    _counter_stats(st, s.t_s, s.counter, tally.refused.get(name, []), time_scale)
    return s


def _measured_span(tally: _Tally, series: Mapping[str, Series]) -> tuple[int, float]:
    """Bits on the wire and duration (s) of the bus-load span: the sensor frames', else the whole log's."""
    t_all = tally.t_all
    duration = (max(t_all) - min(t_all)) if len(t_all) >= 2 else 0.0
    window = _sensor_window(series)
    if window is None:
        return sum(tally.bits_each), duration
    t_arr = np.asarray(t_all)
    inside = (t_arr >= window[0]) & (t_arr <= window[1])
    return int(np.sum(np.asarray(tally.bits_each)[inside])), window[1] - window[0]


def _sensor_window(series: Mapping[str, Series]) -> tuple[float, float] | None:
    """First and last SensorAccel time: the span the bus load is measured over."""
    t = series[registry.SENSOR_ACCEL].t_s
    return (float(t[0]), float(t[-1])) if t.size >= 2 and t[-1] > t[0] else None


def analyse_file(path: str | Path, time_scale: float = 1.0, channel: str | None = None) -> LogAnalysis:
    """:func:`analyse` of the log at ``path``: the frames of ``channel``, or of its only channel
    (``canlog.ChannelError`` for a log of several channels and none named; ``canlog.ForeignLogError``
    for data frames none of which is of the DBC's application messages: a log of another bus. A log
    of error frames only is analysed: its error frames are the report)."""
    contents = read_channel(path, channel)
    if any(not m.is_error_frame and not m.is_remote_frame for m in contents.frames):
        application = {c.frame_id: c.name for c in sorted(codecs().values(), key=lambda c: c.frame_id)}
        problem = foreign_log_problem(contents, path, application, "nothing to inspect", registry.message_ids())
        if problem:
            raise ForeignLogError(problem)
    return analyse(contents, str(path), time_scale)


# --------------------------------------------------------------------------------------------------
# Trace on the sample-set grid
# --------------------------------------------------------------------------------------------------


def sample_index(counter: np.ndarray, t_s: np.ndarray | None = None, period_s: float = 0.0) -> np.ndarray:
    """Sample-set number of each frame from its unwrapped counter (first = 0, a repeat keeps its number).

    The counter alone wraps every 16 sets, so a gap of 16 or more frames would vanish; with the
    frames' times ``t_s`` and the (wall) sample period, each step is the counter step mod 16
    nearest the time step.
    """
    delta = np.mod(np.diff(np.asarray(counter, dtype=np.int64)), COUNTER_MODULO)
    if t_s is not None and period_s > 0.0 and delta.size:
        coarse = np.diff(np.asarray(t_s, dtype=float)) / period_s
        delta = delta + COUNTER_MODULO * np.maximum(np.round((coarse - delta) / COUNTER_MODULO), 0).astype(np.int64)
    return np.concatenate([[0], np.cumsum(delta)]).astype(np.int64)


def _columns(message: str, signals: tuple[str, ...]) -> np.ndarray:
    """Positions of ``signals`` in the decoded values of ``message`` (a Series' columns)."""
    return FrameCodec(message).indices(signals)


def _corners(message: str, prefix: str) -> np.ndarray:
    """Positions of the four corner signals ``prefix``FL..RR in the decoded values of ``message``."""
    return _columns(message, registry.corner_signals(prefix))


def _held(t_grid: np.ndarray, s: Series, cols: np.ndarray, default: float = 0.0) -> np.ndarray:
    """Values of ``s`` held from each frame's time onto ``t_grid`` (zero-order hold)."""
    out = np.full((t_grid.size, cols.size), default)
    if s.t_s.size == 0:
        return out
    j = np.searchsorted(s.t_s, t_grid, side="right") - 1
    have = j >= 0
    out[have] = s.values[np.ix_(j[have], cols)]
    if s.values.shape[0]:
        out[~have] = s.values[0, cols]
    return out


def _grid_fill(idx: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Values placed at sample indices ``idx`` on an n-grid; missing samples hold the previous one."""
    out = np.full((n, values.shape[1]), np.nan)
    ok = (idx >= 0) & (idx < n)
    out[idx[ok]] = values[ok]
    for i in range(n):
        if np.isnan(out[i, 0]):
            out[i] = out[i - 1] if i > 0 else np.nan_to_num(values[0] if values.size else 0.0)
    return out


def body_from_corners(accel_mps2: np.ndarray, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
    """Heave, roll and pitch accelerations fitted to corner accelerations ``a_i = h + y_i r - x_i p``."""
    geometry = np.column_stack([np.ones(4), y_m, -x_m])
    solution, *_ = np.linalg.lstsq(geometry, accel_mps2.T, rcond=None)
    return np.asarray(solution.T)


def _corner_geometry() -> tuple[np.ndarray, np.ndarray]:
    p = P.build_plant_params(P.load_vehicle())
    return p[P.P_X:P.P_X + 4].copy(), p[P.P_Y:P.P_Y + 4].copy()


def controller_of(analysis: LogAnalysis) -> str:
    """The controller law the log ran (most frequent mode of ControllerStatus/DamperCommand)."""
    for name in (registry.CONTROLLER_STATUS, registry.DAMPER_COMMAND):
        s = analysis.series.get(name)
        if s is None or s.values.shape[0] == 0:
            continue
        col = FrameCodec(name).index(registry.mode_signal(name))
        modes = Counter(int(v) for v in s.values[:, col])
        for mode, _ in modes.most_common():
            if mode in BY_MODE:
                return BY_MODE[mode].name
    return ""


@dataclass
class Truth:
    """The emulator's truth trace: the simulator's trace columns at the sample-set rate."""

    t_s: np.ndarray
    trace: np.ndarray  # (n, affosmc.emulator.trace.N_T)
    static_load_n: np.ndarray | None
    summary: dict[str, Any]


def load_truth(path: str | Path) -> Truth:
    """Read an emulator trace file (.npz); ValueError when it lacks the trace columns."""
    with np.load(path, allow_pickle=False) as z:
        keys = set(z.files)
        if "trace" not in keys:
            raise ValueError(f"{path}: no 'trace' array (keys: {', '.join(sorted(keys))})")
        trace = np.asarray(z["trace"], dtype=np.float64)
        t = np.asarray(z["time"] if "time" in keys else z["t_s"], dtype=np.float64) if keys & {"time", "t_s"} \
            else np.arange(trace.shape[0]) * SENSOR_PERIOD_S
        static = np.asarray(z["static_load_n"], dtype=np.float64) if "static_load_n" in keys else None
        summary: dict[str, Any] = {}
        key = "summary_json" if "summary_json" in keys else "summary"
        if key in keys:
            try:
                summary = json.loads(str(z[key]))
            except ValueError:
                summary = {}
    if trace.ndim != 2 or trace.shape[1] < N_T:
        raise ValueError(f"{path}: trace has shape {trace.shape}, expected (n, {N_T})")
    return Truth(t, trace, static, summary)


def truth_mismatch(truth: Truth, run: RunTrace) -> str:
    """Why ``truth`` is not the trace of the log's run ``run`` (another length or duration); "" when it fits."""
    rows, n = truth.trace.shape[0], run.t_s.size
    truth_s = rows * float(truth.t_s[1] - truth.t_s[0]) if rows >= 2 and truth.t_s.size >= 2 else 0.0
    log_s = scenario_duration_s(run)
    if rows == n and abs(truth_s - log_s) <= 0.5 * SENSOR_PERIOD_S:
        return ""
    return (f"it holds {rows} sample sets over {truth_s:.3f} s, the log's scenario {n} over {log_s:.3f} s "
            "(a trace of another run, or the log cut short)")


def _from(s: Series, t0_s: float) -> Series:
    keep = s.t_s >= t0_s
    return Series(s.t_s[keep], s.counter[keep], s.values[keep])


def scenario_part(acc: Series, truth: Series) -> Series:
    """The sensor frames from the scenario's first sample set on.

    An emulator pre-roll (car at rest, no EmuTruth) precedes the scenario; the scenario starts
    with the last counter-0 sample set sent before the first EmuTruth frame (tick 0 sends both).
    Without EmuTruth the log is taken from its first sample set.
    """
    if truth.t_s.size == 0 or acc.t_s.size == 0:
        return acc
    before = np.nonzero((acc.t_s <= truth.t_s[0] + SAME_TICK_S) & (acc.counter == 0))[0]
    return _from(acc, float(acc.t_s[before[-1]])) if before.size else acc


@dataclass
class _SensorGrid:
    """The sensor streams of a log on the sample-set grid (one row per sample set n)."""

    n: int
    period_s: float  # scenario time per sample set
    t_log: np.ndarray  # (n,) log (wall) time of each sample set
    corner_accel: np.ndarray  # (n, 4) m/s^2
    travel: np.ndarray  # (n, 4) m, mean removed


def log_trace(analysis: LogAnalysis, truth: Truth | None = None, controller: str | None = None,
              speed_kmh: float | None = None, road: str = "", time_scale: float = 1.0
              ) -> tuple[RunTrace, dict[str, str]]:
    """The log as a RunTrace on the sample-set grid and the source of each quantity.

    ``time_scale``: wall seconds per scenario second of a slow-motion run (bench --time-scale);
    the log's timestamps are wall time, the trace's are scenario time.
    """
    grid = _sensor_grid(analysis, time_scale)
    sources = {"corner_accel": registry.SENSOR_ACCEL, "travel": f"{registry.SENSOR_STROKE} (mean removed)"}
    controller = controller_of(analysis) if controller is None else controller
    steps, error, ref_accel = _actuation(analysis, grid, controller, sources)
    body, tyre, static = _body_and_tyres(analysis, grid, truth, sources)
    if speed_kmh is None:
        speed_kmh, sources["speed"] = logged_speed_kmh(analysis, float(grid.t_log[0]), time_scale)
    else:
        sources["speed"] = "given"
    run = RunTrace(
        t_s=np.asarray(np.arange(grid.n) * grid.period_s, dtype=np.float64),
        heave_mps2=body[:, 0], roll_radps2=body[:, 1],
        pitch_radps2=body[:, 2], corner_accel_mps2=grid.corner_accel, ref_accel_mps2=ref_accel,
        travel_m=grid.travel, tyre_force_n=tyre, static_load_n=static, step=steps, error_mps2=error,
        controller=controller, speed_kmh=round(speed_kmh, 1), road=road)
    return run, sources


def _sensor_grid(analysis: LogAnalysis, time_scale: float) -> _SensorGrid:
    """SensorAccel and SensorStroke of the scenario placed by their counters on one sample-set grid."""
    acc = scenario_part(analysis.series[registry.SENSOR_ACCEL], analysis.series[registry.EMU_TRUTH])
    stroke = analysis.series[registry.SENSOR_STROKE]
    stroke = _from(stroke, acc.t_s[0] - SAME_TICK_S) if acc.t_s.size else stroke
    if acc.t_s.size < 10 or stroke.t_s.size < 10:
        raise ValueError("the log holds fewer than 10 valid SensorAccel/SensorStroke frames")
    period = registry.spec(registry.SENSOR_ACCEL).cycle_time_s
    ia = sample_index(acc.counter, acc.t_s, period * time_scale)
    istr = sample_index(stroke.counter, stroke.t_s, period * time_scale)
    # align the stroke stream to the accel stream: the first stroke frame pairs with the accel frame
    # of the same counter nearest in time
    j = int(np.argmin(np.abs(acc.t_s - stroke.t_s[0]) + 1e3 * (acc.counter != stroke.counter[0])))
    istr = istr + ia[j]
    n = int(ia[-1]) + 1
    t_log = acc.t_s[0] + np.arange(n) * period * time_scale
    corner = _grid_fill(ia, acc.values[:, _corners(registry.SENSOR_ACCEL, registry.BODY_ACCEL)], n)
    travel = _grid_fill(istr, stroke.values[:, _corners(registry.SENSOR_STROKE, registry.STROKE)], n)
    return _SensorGrid(n, period, t_log, corner, travel - travel.mean(axis=0))


def _actuation(analysis: LogAnalysis, grid: _SensorGrid, controller: str, sources: dict[str, str]
               ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Actual steps (DamperStatus), and for a law with a reference model its tracking error and
    reference acceleration (ControllerDiagErr/Ref), held onto the grid."""
    status = analysis.series[registry.DAMPER_STATUS]
    steps = _held(grid.t_log, status, _corners(registry.DAMPER_STATUS, registry.ACTUAL_STEP),
                  default=float(START_STEP))
    sources["step"] = registry.DAMPER_STATUS
    err = analysis.series[registry.CONTROLLER_DIAG_ERR]
    ref = analysis.series[registry.CONTROLLER_DIAG_REF]
    with_ref = controller in HAS_REFERENCE
    error = _held(grid.t_log, err, _corners(registry.CONTROLLER_DIAG_ERR, registry.TRACK_ERR)) \
        if with_ref and err.t_s.size else None
    ref_accel = _held(grid.t_log, ref, _corners(registry.CONTROLLER_DIAG_REF, registry.REF_ACCEL)) \
        if with_ref and ref.t_s.size else None
    if error is not None:
        sources["tracking"] = registry.CONTROLLER_DIAG_ERR
    return steps, error, ref_accel


def _body_and_tyres(analysis: LogAnalysis, grid: _SensorGrid, truth: Truth | None, sources: dict[str, str]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heave, roll, pitch (n, 3), dynamic tyre forces (n, 4) and static loads (4,): from the truth
    trace when given, else body motion from EmuTruth, else from the G-sensors by geometry (no tyres)."""
    n = grid.n
    tyre = np.zeros((n, 4))
    static = np.ones(4)
    truth_s = analysis.series[registry.EMU_TRUTH]
    if truth is not None:
        m = min(n, truth.trace.shape[0])
        body = np.zeros((n, 3))
        body[:m] = truth.trace[:m, T_HEAVE:T_PITCH + 1]
        tyre[:m] = truth.trace[:m, T_TYRE:T_TYRE + 4]
        if truth.static_load_n is not None:
            static = truth.static_load_n
        sources["body"] = sources["tyre"] = "truth trace"
    elif truth_s.t_s.size:
        body = _held(grid.t_log, truth_s, _columns(registry.EMU_TRUTH, BODY_SIGNALS))
        rate = analysis.stats[registry.EMU_TRUTH].rate_hz
        sources["body"] = f"EmuTruth ({rate:.0f} Hz, held)" if rate else "EmuTruth (held)"
    else:
        x, y = _corner_geometry()
        body = body_from_corners(grid.corner_accel, x, y)
        sources["body"] = "G-sensors by geometry"
    return body, tyre, static


def supervised_speed(frames: Sequence[Any], time_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The speed the daemon's supervision takes from each VehicleMotion frame it accepts: (log times, m/s).

    The frames (in log order, good or bad) go through a :class:`Supervisor` with the default
    settings, on the controller's time (log time / ``time_scale``); one entry per accepted frame,
    the speed it makes ``Supervisor.speed_mps``: −1 when the supervision would not use it (not
    valid, out of the DBC range or 0xFFFF, above ``speed_max_mps``, a jump beyond the rate limit,
    the message INVALID).
    """
    sup = Supervisor()
    stream = sup.speed
    t_s: list[float] = []
    v_mps: list[float] = []
    if stream is not None:
        for msg in frames:
            accepted = stream.accepted
            t = float(msg.timestamp)
            sup.feed(t / time_scale, msg)
            if stream.accepted != accepted:
                t_s.append(t)
                v_mps.append(sup.speed_mps)
    return np.asarray(t_s, dtype=np.float64), np.asarray(v_mps, dtype=np.float64)


def logged_speed_kmh(analysis: LogAnalysis, t0_s: float = -math.inf, time_scale: float = 1.0
                     ) -> tuple[float, str]:
    """The vehicle speed of the log from ``t0_s`` (the scenario's start) on, km/h, and where it came from.

    The median of the speeds the daemon's supervision would use from the VehicleMotion frames
    (:func:`supervised_speed`); a log without any good VehicleMotion frame (recorded before it
    existed): the median of EmuTruth's old speed field; else NaN (unknown), never a number the log
    does not hold.
    """
    motion = analysis.series[registry.VEHICLE_MOTION]
    if motion.t_s.size:
        t, v = supervised_speed(analysis.speed_frames, time_scale)
        ok = (t >= t0_s - SAME_TICK_S) & (v >= 0.0)
        if ok.any():
            return float(np.median(v[ok]) * 3.6), registry.VEHICLE_MOTION
        return math.nan, f"unknown ({registry.VEHICLE_MOTION} not valid in the scenario)"
    t_old, v_old = analysis.legacy_speed
    in_scenario = t_old >= t0_s - SAME_TICK_S
    if in_scenario.any():
        old = f"{registry.EMU_TRUTH} (log recorded before {registry.VEHICLE_MOTION})"
        return float(np.median(v_old[in_scenario]) * 3.6), old
    return math.nan, f"unknown (no {registry.VEHICLE_MOTION} in the log)"


def failsafe_spans(analysis: LogAnalysis, time_scale: float = 1.0) -> list[tuple[float, float]]:
    """Runs of FAILSAFE DamperCommands as (start, end) in the log trace's time (s from its first sample set)."""
    cmd = analysis.series.get(registry.DAMPER_COMMAND)
    acc = scenario_part(analysis.series[registry.SENSOR_ACCEL], analysis.series[registry.EMU_TRUTH])
    if cmd is None or not cmd.t_s.size or not acc.t_s.size:
        return []
    col = registry.spec(registry.DAMPER_COMMAND).signals.index(registry.mode_signal(registry.DAMPER_COMMAND))
    fs = cmd.values[:, col] == int(registry.ControllerMode.FAILSAFE)
    t = (cmd.t_s - acc.t_s[0]) / time_scale
    period = registry.spec(registry.DAMPER_COMMAND).cycle_time_s
    spans: list[tuple[float, float]] = []
    for i in np.flatnonzero(fs):
        if spans and t[i] - spans[-1][1] <= 2 * period:
            spans[-1] = (spans[-1][0], float(t[i]) + period)
        else:
            spans.append((float(t[i]), float(t[i]) + period))
    return spans


def road_beside(log: str | Path) -> str:
    """The scenario road of the emulator.yaml next to ``log`` (a bench run's folder), spelt as the
    bench gives it (``d`` is ``D``, as the emulator reads it); "" when none."""
    try:
        data = yaml.safe_load(Path(log).with_name("emulator.yaml").read_text())
        road = str(data["scenario"]["road"])
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return ""
    return next((kind for kind in ROAD_KINDS if kind.lower() == road.strip().lower()), road)


class ShortLogError(ValueError):
    """The log's scenario is too short for the comfort metrics (not more than twice the settle time)."""


def scenario_duration_s(run: RunTrace) -> float:
    """The scenario time a log trace covers: its sample sets times the sample period (as ``sim --duration``)."""
    return run.t_s.size * float(run.t_s[1] - run.t_s[0]) if run.t_s.size >= 2 else 0.0


def log_metrics(run: RunTrace, sources: Mapping[str, str], settle_s: float = SETTLE_S) -> dict[str, Any]:
    """The comfort row of a log trace (tyre load only when the truth trace supplied it).

    ShortLogError when the trace is not longer than twice ``settle_s``: the metrics leave the
    settle time out, as ``affosmc sim`` refuses such durations.
    """
    duration = scenario_duration_s(run)
    if duration <= 2 * settle_s:
        raise ShortLogError(f"the log's scenario is {duration:.3f} s ({run.t_s.size} sample sets); the comfort "
                            f"metrics need more than {2 * settle_s:g} s (twice the {settle_s:g} s settle time "
                            "they leave out)")
    row = trace_metrics(run, settle_s=settle_s)
    if "tyre" not in sources:
        row["tyre_load_rms_ratio"] = None
    if not math.isfinite(row["speed_kmh"]):
        row["speed_kmh"] = None  # not in the log
    return row


# --------------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------------


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def format_stats(analysis: LogAnalysis) -> str:
    """The per-message table, unknown IDs and bad lines as text."""
    head = (f"{'message':<18}{'id':>6}{'frames':>8}{'rate Hz':>9}{'DBC Hz':>8}{'gaps':>6}{'lost':>6}"
            f"{'repeat':>7}{'seq':>5}{'reord':>6}{'crc':>5}{'dlc':>5}{'timeout':>8}{'max gap ms':>11}")
    slow = (f" (slow motion x{analysis.time_scale:g}: rates and gaps per scenario s, the duration and "
            "bus load in wall time)") if analysis.time_scale != 1.0 else ""
    bus = f" on channel {analysis.channel} (left out: {counts_text(analysis.left_out)})" if analysis.left_out else ""
    out = [f"{analysis.path}: {analysis.lines} lines, {analysis.frames} frames{bus}, {analysis.duration_s:.3f} s{slow}",
           head, "-" * len(head)]
    for st in analysis.stats.values():
        gap = None if st.max_gap_s is None else 1e3 * st.max_gap_s
        out.append(f"{st.name:<18}{st.frame_id:>#6x}{st.count:>8}{_fmt(st.rate_hz, '.1f'):>9}"
                   f"{st.dbc_rate_hz:>8.1f}{st.counter_gaps:>6}{st.frames_lost:>6}{st.repeats:>7}"
                   f"{st.wrong_sequence:>5}{st.reordered:>6}"
                   f"{st.crc_errors:>5}{st.dlc_errors:>5}{st.timeouts:>8}{_fmt(gap, '.2f'):>11}")
    if analysis.unknown_ids:
        out.append("unknown IDs: " + ", ".join(f"0x{i:X} ({n})" for i, n in analysis.unknown_ids.items()))
    else:
        out.append("unknown IDs: none")
    if analysis.diag_frames:
        out.append("diagnostic frames: " + ", ".join(f"{n} {c}" for n, c in analysis.diag_frames.items()))
    if analysis.error_frames:
        out.append(f"error frames: {analysis.error_frames}")
    out.append(f"bad lines: {len(analysis.bad_lines)}")
    for bad in analysis.bad_lines[:5]:
        out.append(f"  line {bad.line_no}: {bad.reason}: {bad.text[:60]!r}")
    load = analysis.busload_percent
    out.append(f"bus load measured: {_fmt(load, '.2f')} % of {analysis.bitrate_bps // 1000} kbit/s "
               "(worst-case bit stuffing)")
    return "\n".join(out)


def analysis_json(analysis: LogAnalysis) -> dict[str, Any]:
    """The JSON-able part of an analysis."""
    return {
        "log": analysis.path, "lines": analysis.lines, "frames": analysis.frames,
        "duration_s": analysis.duration_s, "busload_percent": analysis.busload_percent,
        "time_scale": analysis.time_scale, "channel": analysis.channel,
        "other_channels": dict(analysis.left_out),
        "messages": {n: asdict(s) for n, s in analysis.stats.items()},
        "unknown_ids": {f"0x{i:X}": n for i, n in analysis.unknown_ids.items()},
        "diag_frames": dict(analysis.diag_frames), "error_frames": analysis.error_frames,
        "bad_lines": [asdict(b) for b in analysis.bad_lines],
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help=f"CAN log, format by extension: {READABLE}")
    parser.add_argument("--truth", metavar="TRACE.npz", help="the emulator's truth trace (tyre load, body motion)")
    parser.add_argument("--plot", metavar="DIR", type=output_dir,
                        help="write Fig. 9-12 style figures into DIR (fail-safe commands shaded)")
    parser.add_argument("--plot-format", choices=FORMATS, default="png", help="figure file format (default: png)")
    parser.add_argument("--road", type=road_arg, default=None, metavar="A..E|bump|pothole",
                        help="the road, for the comfort row and the figures' titles (default: from the "
                        "emulator.yaml beside the log, as bench writes it)")
    parser.add_argument("--speed", type=speed_arg, default=None, metavar="KMH",
                        help="the vehicle speed (km/h), in place of the log's (default: from VehicleMotion; "
                        "needed for figures of a log without one)")
    parser.add_argument("--time-scale", type=time_scale_arg, default=None, metavar="X",
                        help="wall seconds per scenario second of a slow-motion run (bench --time-scale; "
                        "default: from the emulator.yaml or daemon.yaml beside the log, else 1)")
    parser.add_argument("--channel", metavar="NAME",
                        help="read the frames of this channel only (candump's interface name, e.g. can0): "
                        "needed for a log of several buses")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    parser.add_argument("--wide", action="store_true", help="every metrics column (default: fits 100 columns)")


def run(args: argparse.Namespace) -> int:
    time_scale = args.time_scale if args.time_scale is not None else (time_scale_beside(args.log) or 1.0)
    try:
        analysis = analyse_file(args.log, time_scale, args.channel)
    except OSError as exc:
        print(f"affosmc inspect: cannot read {args.log}: {exc.strerror or exc}", file=sys.stderr)
        return EX_USAGE
    except NotALogError as exc:
        print(f"affosmc inspect: {exc}", file=sys.stderr)
        return EX_USAGE
    truth = None
    if args.truth:
        try:
            truth = load_truth(args.truth)
        except (OSError, ValueError) as exc:
            print(f"affosmc inspect: cannot use --truth {args.truth}: {exc}", file=sys.stderr)
            return EX_USAGE
    row: dict[str, Any] | None = None
    sources: dict[str, str] = {}
    problem = ""
    trace: RunTrace | None = None
    try:
        trace, sources = log_trace(analysis, truth, speed_kmh=args.speed, road=args.road or road_beside(args.log),
                                   time_scale=time_scale)
    except ValueError as exc:
        problem = str(exc)
    if truth is not None and trace is not None:
        mismatch = truth_mismatch(truth, trace)
        if mismatch:
            print(f"affosmc inspect: cannot use --truth {args.truth}: {mismatch}", file=sys.stderr)
            return EX_USAGE
    if trace is not None:
        try:
            row = log_metrics(trace, sources)
        except ValueError as exc:
            problem = str(exc)
            trace = None
    if args.json:
        out = analysis_json(analysis) | {"metrics": row, "sources": sources}
        if problem:
            out["metrics_problem"] = problem
        print(json.dumps(out, indent=2))
    else:
        print(format_stats(analysis))
        print()
        if row is not None:
            print("sources: " + ", ".join(f"{k} from {v}" for k, v in sources.items()))
            print(format_table([row], wide=args.wide))
    if problem:
        refused = "no comfort metrics and no figures" if args.plot else "no comfort metrics"
        print(f"affosmc inspect: {refused}: {problem}", file=sys.stderr)
    if args.plot:
        # figures the user asked for and cannot have: a usage error (the statistics are printed)
        return EX_USAGE if trace is None else _write_figures(args, analysis, trace, sources)
    return 0


def _write_figures(args: argparse.Namespace, analysis: LogAnalysis, trace: RunTrace, sources: Mapping[str, str]
                   ) -> int:
    """The log's figures into ``args.plot``, fail-safe commands shaded; EX_USAGE without a vehicle speed
    (the log has none and no ``--speed`` gave it)."""
    if not math.isfinite(trace.speed_kmh):
        print(f"affosmc inspect: no figures: the vehicle speed is {sources.get('speed', 'unknown')}; "
              "--speed KMH gives it", file=sys.stderr)
        return EX_USAGE
    end_s = float(trace.t_s[-1])
    spans = [(max(a, 0.0), min(b, end_s)) for a, b in failsafe_spans(analysis, analysis.time_scale)
             if b > 0.0 and a < end_s]
    for path in write_plots([trace], args.plot, None, args.plot_format, SETTLE_S, spans):
        print(f"wrote {path}", file=sys.stderr)
    return 0
