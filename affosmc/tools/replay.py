"""``affosmc replay LOG``: feed a recorded log through the daemon's own core (``DaemonCore``), no bus.

The replay runs on the log's own timestamps, command for command, byte for byte (mode, steps,
counter, CRC). The daemon supervises every frame at its bus time (``affosmc.daemon.loop.frame_time``)
and steps every sample set, so the sets, their validity and their steps follow from the frames
and their timestamps alone; the replay feeds them in log order at their log times, as far as
each logged DamperCommand asks. A logged command is explained by

- the next command of the sets fed (a *candidate*): a stalled daemon withholds the commands of
  the sets it read too late (behind a backlog, or older than ``max_data_age_s``), so a candidate
  that was already that old when the logged command was sent is passed over; a burst of logged
  commands with no sensor frame between them is one backlog read, answered by its newest sets;
- else the daemon's clock: a fail-safe command while the sensors are lost (a gap on the bus
  longer than the sensor timeout, ``DaemonCore.timer_command`` at the logged time), or SHUTDOWN.
  When a fail-safe command has no gap on the bus before it, the daemon's clock fired while the
  frames had not reached it yet (late delivery): the replay times the sensors out there as the
  daemon did, and the next frame withdraws the timeout as in the daemon
  (``Supervisor.time_out_sensors``); which of the frames stamped before it the daemon had read
  then is not in the log, and mismatches after it say so.

A mismatch is reported once, with the logged command's index, its time and the cause (mode,
steps, counter, or no command to explain it), and the next logged command is expected with the
counter after the logged one, so that one difference does not become a cascade.

A log that starts mid-run (the logger started after the daemon) is told by the daemon's first
logged DamperCommand (:func:`mid_run_start`): a daemon's first commands are INIT, counters from
0, until its first valid sample set. The replay's core starts fresh at the log's first frame all
the same (the daemon's state before the log is not in it): its own start-up commands (INIT, before
its first valid sample set) are not compared with the logged daemon's (``startup_not_compared``),
and everything after them is, as for any log. A law without state (a passive one) then matches
command for command; a law with state (filters, running means) starts from zero where the logged
daemon's had run, so its commands can differ for as long as the log lasts: no fixed opening is
skipped, a stderr line says what the comparison means.

One bus is replayed: the log's only channel, or ``--channel NAME`` of a log that holds several
(without it such a log is a usage error: another bus's frames with the same IDs are never fed).

Exit status 0 when every command matches, 1 otherwise (2 for a bad invocation, a file that is not a
CAN log, or a log of another bus: no frame the replay feeds or compares, told with the IDs it holds).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from affosmc.base.config import ConfigError, config_folder, load_yaml
from affosmc.base.exits import EX_CONFIG, EX_FAIL, EX_OK, EX_USAGE, printing_verdict
from affosmc.base.laws import BY_MODE, BY_NAME, ONLINE
from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.settings import parse_settings
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.dbc.registry import COUNTER_MODULO
from affosmc.firmware_model.layout import N_CORNERS
from affosmc.tools.canlog import (
    READABLE,
    NotALogError,
    counts_text,
    foreign_log_problem,
    read_channel,
    time_scale_arg,
    time_scale_beside,
)

DAEMON_NODE = "AFFOSMC_ECU"
SHOW_MISMATCHES = 10
SEND_DELAY_S = 0.01  # s, longest daemon send -> hub stamp of a command outside a burst (loaded machine)
LATE_TIMEOUT_SHADOW_S = 0.2  # s after a timeout the log shows only by its fail-safe command: mismatches say so
CLOCK_MODES = (int(registry.ControllerMode.FAILSAFE), int(registry.ControllerMode.INIT),
               int(registry.ControllerMode.SHUTDOWN))  # what a clock-driven command's CtrlMode can be
REPLAY_BUS = {"interface": "virtual", "channel": "replay"}  # never opened: the core has no bus
INIT = int(registry.ControllerMode.INIT)  # a daemon's mode until its first valid sample set


@dataclass
class Mismatch:
    """One logged command the replay did not reproduce."""

    index: int  # position among the logged DamperCommands
    t_s: float  # s from the log's first frame
    logged: str
    replayed: str
    cause: str = ""


@dataclass
class ReplayResult:
    """Outcome of one replay."""

    law: str
    frames_fed: int = 0
    logged_commands: int = 0
    replayed_commands: int = 0
    matched: int = 0
    mismatches: list[Mismatch] = field(default_factory=list)
    clock_driven: int = 0  # commands from the daemon's clock (fail-safe while the sensors were lost, SHUTDOWN)
    withheld: int = 0  # command sets whose command is not in the log: read late (behind a backlog, too old)
    late_timeouts: int = 0  # fail-safe commands after no gap on the bus: the daemon's clock fired, frames late
    realigned: int = 0  # fail-safe sets passed over before a law command (the log's fail-safe was the clock's)
    mid_run: MidRun | None = None  # how the log shows it starts mid-run; None: it starts with the daemon
    startup_not_compared: int = 0  # of a mid-run log: commands the fresh core answered in its start-up (INIT)
    passive: bool = False  # the law has no state (a passive one)

    @property
    def ok(self) -> bool:
        return not self.mismatches and self.replayed_commands > 0

    def as_dict(self) -> dict[str, Any]:
        return {"law": self.law, "frames_fed": self.frames_fed, "logged_commands": self.logged_commands,
                "replayed_commands": self.replayed_commands, "matched": self.matched,
                "mismatches": len(self.mismatches), "clock_driven": self.clock_driven,
                "withheld": self.withheld, "late_timeouts": self.late_timeouts, "realigned": self.realigned,
                "mid_run": {"evidence": self.mid_run.evidence, "startup_not_compared": self.startup_not_compared,
                            "note": self.mid_run_note()} if self.mid_run else None,
                "first_mismatches": [m.__dict__ for m in self.mismatches[:SHOW_MISMATCHES]], "ok": self.ok}

    def mid_run_note(self, log: str = "the log") -> str:
        """What a mid-run start means for this replay's comparison ("" for a log that starts with the daemon)."""
        if self.mid_run is None:
            return ""
        head = f"{log} starts mid-run ({self.mid_run.evidence}): the replay's core starts fresh at its first frame"
        if self.mid_run.mode == INIT:
            return (f"{head}, and the logged daemon had had no valid sample set before the log either (INIT), so "
                    "its state was a fresh one's: every command is compared as from a start")
        k = self.startup_not_compared
        startup = (f"its {k} start-up command{'s' if k != 1 else ''} (INIT, before its first valid sample set) "
                   "are not compared" if k else "none of its start-up commands (INIT) differs from the log's")
        after = (f"{self.law} has no state, so the commands after them are compared as from a start"
                 if self.passive else
                 f"{self.law}'s state (filters, running means) starts from zero, not from the logged daemon's, "
                 "so its commands can differ from the log's without a fault")
        return f"{head}; {startup}, and {after}"


def daemon_frame_ids() -> set[int]:
    """IDs of the frames the daemon sends (never fed back into it)."""
    return {registry.spec(n).frame_id for n in registry.message_names() if DAEMON_NODE in registry.spec(n).senders}


def describe_command(codec: FrameCodec, data: bytes) -> str:
    """``mode STEPS counter`` of a DamperCommand payload, for the mismatch report."""
    try:
        values, counter, crc_ok = codec.decode(bytes(data))
    except ValueError as exc:
        return f"undecodable ({exc})"
    mode = int(values[codec.index(registry.mode_signal(codec.name))])
    try:
        mode_name = registry.ControllerMode(mode).name
    except ValueError:
        mode_name = str(mode)
    steps = "".join(str(int(values[codec.index(s)])) for s in registry.corner_signals(registry.TARGET_STEP))
    return f"{mode_name} steps {steps} counter {counter}{'' if crc_ok else ' BAD CRC'}"


def settings_for(config: str | None, law: str | None) -> dict[str, Any]:
    """Validated daemon settings from ``config`` (its bus is never opened) or for ``law``."""
    data = load_yaml(config) if config else {"bus": dict(REPLAY_BUS)}
    if not isinstance(data, dict):
        raise ConfigError(str(config), "expected a mapping")
    if law is not None:
        data = {**data, "controller": {**(data.get("controller") or {}), "law": law}}
    return parse_settings(data, config_folder(config) if config else None)  # its paths as the daemon takes them


def _cause(codec: FrameCodec, logged: bytes, replayed: bytes) -> str:
    """Which fields of two DamperCommand payloads differ."""
    if len(logged) != codec.dlc:
        return f"logged command of {len(logged)} bytes"
    lv, lc, lok = codec.decode(logged)
    rv, rc, _ = codec.decode(replayed)
    names = [registry.mode_signal(registry.DAMPER_COMMAND), *registry.corner_signals(registry.TARGET_STEP)]
    parts = [f"{n} {int(lv[codec.index(n)])} vs {int(rv[codec.index(n)])}" for n in names
             if lv[codec.index(n)] != rv[codec.index(n)]]
    if lc != rc:
        parts.append(f"counter {lc} vs {rc}")
    if not lok:
        parts.append("logged CRC bad")
    return "; ".join(parts) or "bytes differ"


@dataclass
class _Candidate:
    """The command a sample set fed to the replay's core would send (mode and steps; no counter yet)."""

    t_s: float  # bus time of the frame that completed the set
    content: tuple[int, ...]


class _Replayer:
    """The state of one replay (see the module doc)."""

    def __init__(self, settings: dict[str, Any]) -> None:
        self.ctl = core_from_settings(settings)
        self.codec = FrameCodec(registry.DAMPER_COMMAND)
        self.result = ReplayResult(law=settings["controller"]["law"])
        self.queue: deque[tuple[float, Any]] = deque()  # received frames (bus time, frame) not yet fed
        self.candidates: deque[_Candidate] = deque()  # commands of sets fed, not yet met in the log
        self.counter: int | None = None  # the counter the next logged command has, when the replay is right
        # A set whose command may have been withheld: by the time of the next logged command its
        # data was older than the backlog rule or the age limit allows (the daemon read it late).
        self.late_s = min(self.ctl.backlog_age_s, self.ctl.max_data_age_s)
        self.timeout_s = self.ctl.sup.accel.timeout_s
        self.forced_at: float | None = None  # the last timeout the log showed only by a fail-safe command
        self.in_burst = False  # the last command met was not its burst's last

    # --- frames and commands ----------------------------------------------------------------

    def _encode(self, content: tuple[int, ...]) -> bytes:
        ctl = self.ctl
        v = ctl._cmd_values.copy()
        v[ctl._mode_idx] = content[0]
        for k, col in enumerate(ctl._step_idx):
            v[col] = content[1 + k]
        return bytes(ctl.cmd.encode(v, self.counter or 0))

    def _feed_next(self) -> None:
        """Feed the oldest queued frame at its bus time; a command it leads to becomes a candidate."""
        t_frame, msg = self.queue.popleft()
        self.result.frames_fed += 1
        for out in self.ctl.process(t_frame, msg):
            if out.arbitration_id == self.codec.frame_id:
                content = _content(self.codec, bytes(out.data))
                if content is not None:
                    self.candidates.append(_Candidate(t_frame, content))

    def _timer(self, t: float, mode: registry.ControllerMode | None = None) -> bytes:
        """The daemon's clock-driven fail-safe command at ``t`` (sensors lost), or SHUTDOWN."""
        ctl = self.ctl
        if mode is None:
            mode = ctl.current_mode()
            ctl.failsafe_commands += 1
        return self._encode((int(mode), *([ctl.failsafe_step] * N_CORNERS)))

    def meet(self, index: int, t: float, logged: bytes, burst: tuple[int, float] = (1, 0.0)) -> None:
        """Reproduce logged DamperCommand ``index`` (at bus time ``t``) and compare.

        ``burst``: the commands of its burst from this one on (this one included) and the last one's time.
        """
        res, codec = self.result, self.codec
        res.logged_commands += 1
        logged_counter = logged[1] & 0x0F if len(logged) == codec.dlc else None
        if self.counter is None:  # the log may start mid-run: take its counter
            self.counter = logged_counter
        content = _content(codec, logged)
        if burst[0] > 1 and not self.in_burst:
            self._cut_backlog(*burst)
        self.in_burst = burst[0] > 1
        produced, source = self._explain(t, content)
        if produced != logged and self._in_startup(produced):
            res.startup_not_compared += 1  # the fresh core's start-up, not the logged daemon's (mid-run log)
        elif produced is None:
            res.mismatches.append(Mismatch(index, t, describe_command(codec, logged), "nothing",
                                           self._why("no frame or timer explains it (sensors not lost in the "
                                                     "replay)", t)))
        else:
            res.replayed_commands += 1
            if produced == logged:
                res.matched += 1
                res.clock_driven += source == "clock"
            else:
                res.mismatches.append(Mismatch(index, t, describe_command(codec, logged),
                                               describe_command(codec, produced),
                                               self._why(f"{source} command differs: "
                                                         f"{_cause(codec, logged, produced)}", t)))
        # the next logged command follows this one's counter (one difference does not cascade)
        base = logged_counter if logged_counter is not None else self.counter
        self.counter = None if base is None else (base + 1) % COUNTER_MODULO

    def _in_startup(self, produced: bytes | None) -> bool:
        """Of a log that starts mid-run: the replay's answer is its fresh core's start-up (INIT, no valid
        sample set yet), which the logged daemon, running before the log began, did not have."""
        if self.result.mid_run is None:
            return False
        if produced is None:
            return not self.ctl.ever_valid
        content = _content(self.codec, produced)
        return content is not None and content[0] == INIT

    def _cut_backlog(self, n: int, t_end: float) -> None:
        """A burst of ``n`` commands ending at ``t_end``: the daemon read a backlog and sent the newest sets'.

        Every set stamped before the burst's end is fed (stopping at a sensor timeout: the clock's
        commands come then); of the command sets pending, the oldest beyond the burst's ``n`` that were
        late by its end (older than the backlog or age rule allows) are the withheld ones.
        """
        sup = self.ctl.sup
        while self.queue and self.queue[0][0] <= t_end and not sup.sensors_lost():
            self._feed_next()
        extra = len(self.candidates) - n
        while extra > 0 and t_end - self.candidates[0].t_s > self.late_s:
            self.candidates.popleft()
            self.result.withheld += 1
            extra -= 1

    def _why(self, cause: str, t: float) -> str:
        if self.forced_at is not None and t - self.forced_at < LATE_TIMEOUT_SHADOW_S:
            cause += (f" ({1e3 * (t - self.forced_at):.1f} ms after a timeout the bus did not show: the daemon's "
                      "clock fired while frames stamped before it had not reached it; which of them it had read "
                      "is not in the log)")
        return cause

    def _explain(self, t: float, content: tuple[int, ...] | None) -> tuple[bytes | None, str]:
        """The command the daemon sent at ``t``: from a sample set fed, else from its clock."""
        ctl = self.ctl
        if content is not None and content[0] == int(registry.ControllerMode.SHUTDOWN):
            return self._timer(t, registry.ControllerMode.SHUTDOWN), "clock"
        clocklike = (content is not None and content[0] in CLOCK_MODES
                     and set(content[1:]) == {ctl.failsafe_step})
        if not clocklike:
            got = self._from_sets(t, content, clocklike=False, stop_on_loss=False)
            if got is None and ctl.sup.sensors_lost():  # the replay's answer: the clock's fail-safe command
                return self._timer(t), "clock"
            return got, "sample set"
        snapshot = (copy.deepcopy(ctl), copy.copy(self.queue)) if not self.candidates else None
        got = self._from_sets(t, content, clocklike=True, stop_on_loss=not ctl.sup.sensors_lost())
        if got is not None:
            return got, "sample set"
        if ctl.sup.sensors_lost():  # lost as of the frames read (a gap between them: a stalled daemon's backlog)
            return self._timer(t), "clock"
        if not ctl.sup.valid.any():
            # every corner fail-safe in the replay too: a set command of the recovery window whose set the
            # replay met already (the log's fail-safe command before it was the clock's; same bytes)
            return self._encode((int(ctl.current_mode()), *([ctl.failsafe_step] * N_CORNERS))), "sample set"
        ctl.sup.update(t)
        if ctl.sup.sensors_lost():  # a gap on the bus after the frames read: the timeout at t
            self.candidates.clear()
            return self._timer(t), "clock"
        if snapshot is not None:
            # no gap on the bus, yet the daemon's clock fired: back to the frames read before this
            # command, feed those old enough to have reached it, and time the sensors out at t
            self.ctl, self.queue = snapshot
            ctl = self.ctl
        self.candidates.clear()
        while self.queue and self.queue[0][0] + self.timeout_s < t:
            self._feed_next()
        self.candidates.clear()  # sets read before the timeout: their commands withheld (late) or not sent
        ctl.sup.update(t)
        ctl.sup.time_out_sensors(t)  # withdrawn, as in the daemon, when the next frame shows no gap
        self.result.late_timeouts += 1
        self.forced_at = t
        return self._timer(t), "clock"

    def _from_sets(self, t: float, content: tuple[int, ...] | None, clocklike: bool,
                   stop_on_loss: bool) -> bytes | None:
        """The first command of the sets fed (feeding frames stamped before ``t`` as needed) that fits.

        Candidates the daemon may have withheld (read late: behind a backlog, or too old) are passed
        over when they differ; so are fail-safe ones before a law command (a fail-safe command of the
        log taken for the clock's though it was a set's: same bytes, the replay a set or two behind).
        A fresh law candidate that differs is the replay's answer (a mismatch). For a clock-like
        command, None when no set explains it; ``stop_on_loss``: stop feeding when the sensors time
        out (the daemon's timer then sent it).
        """
        ctl = self.ctl
        passed: bytes | None = None  # the first fail-safe candidate passed over in search of a law command's set
        while True:
            while self.candidates:
                cand = self.candidates[0]
                produced = self._encode(cand.content)
                if t - cand.t_s > self.late_s + SEND_DELAY_S:  # too old when sent: the daemon withheld it
                    self.candidates.popleft()
                    self.result.withheld += 1
                    continue
                if content is not None and cand.content == content:
                    self.candidates.popleft()
                    self.result.realigned += passed is not None
                    return produced
                if t - cand.t_s > self.late_s:  # read late by the daemon: its command withheld
                    self.candidates.popleft()
                    self.result.withheld += 1
                    continue
                if clocklike:
                    return None
                self.candidates.popleft()
                if cand.content[0] in CLOCK_MODES:
                    passed = passed or produced  # try the next set before calling it a mismatch
                    continue
                return produced if passed is None else passed
            if clocklike and stop_on_loss and ctl.sup.sensors_lost():
                return None
            if not self.queue or self.queue[0][0] > t:
                return passed
            self._feed_next()


def _content(codec: FrameCodec, data: bytes) -> tuple[int, ...] | None:
    """(mode, 4 steps) of a DamperCommand payload with a good CRC, else None."""
    if len(data) != codec.dlc:
        return None
    values, _counter, ok = codec.decode(data)
    if not ok:
        return None
    names = (registry.mode_signal(codec.name), *registry.corner_signals(registry.TARGET_STEP))
    return tuple(int(values[codec.index(n)]) for n in names)


@dataclass(frozen=True)
class MidRun:
    """A log that starts mid-run, as the daemon's first logged DamperCommand (with a good CRC) shows it."""

    mode: int  # its CtrlMode
    counter: int
    expected: int  # the counter a daemon's command of its number has (0 for the first)

    @property
    def evidence(self) -> str:
        try:
            name = registry.ControllerMode(self.mode).name
        except ValueError:
            name = str(self.mode)
        return (f"its first DamperCommand is {name} with counter {self.counter}, where a daemon starts with INIT "
                f"and counter {self.expected}")


def mid_run_start(frames: list[can.Message]) -> MidRun | None:
    """How the log shows that it starts mid-run, by the daemon's first logged DamperCommand; None when it
    starts with the daemon.

    A daemon sends INIT (fail-safe steps) until its first valid sample set, on its clock while no
    sensor frame has come (a bench log starts so), and counts its commands from 0: a first good
    command in another mode (a law's, FAILSAFE: it had valid sets before), or with another counter
    (it had sent commands before), was sent by a daemon that ran before the log began. SHUTDOWN is
    no sign either way. The sensors' counters and the vehicle speed are not used: they tell when the
    car or the emulator started (the emulator sends its scenario's speed from its first frame), not
    the daemon.
    """
    codec = FrameCodec(registry.DAMPER_COMMAND)
    col = codec.index(registry.mode_signal(codec.name))
    seen = 0
    for msg in frames:
        if msg.is_error_frame or msg.is_remote_frame or msg.arbitration_id != codec.frame_id:
            continue
        seen += 1
        if len(msg.data) != codec.dlc:
            continue
        values, counter, ok = codec.decode(bytes(msg.data))
        if not ok:
            continue
        mode = int(values[col])
        expected = (seen - 1) % COUNTER_MODULO  # the counter of a fresh daemon's command number ``seen``
        if mode in (INIT, int(registry.ControllerMode.SHUTDOWN)) and counter == expected:
            return None
        return MidRun(mode, counter, expected)
    return None


def replay(frames: list[can.Message], settings: dict[str, Any]) -> ReplayResult:
    """Run ``frames`` through a fresh DaemonCore and compare its DamperCommands with the log's (module doc)."""
    rp = _Replayer(settings)
    rp.result.mid_run = mid_run_start(frames)
    rp.result.passive = rp.result.law in BY_NAME and BY_NAME[rp.result.law].passive
    own = daemon_frame_ids()
    t0 = float(frames[0].timestamp) if frames else 0.0
    time_scale = float(settings.get("run", {}).get("time_scale", 1.0) or 1.0)
    commands: list[tuple[float, bytes]] = []
    sensor_ids = {rp.ctl.sup.accel.codec.frame_id, rp.ctl.sup.stroke.codec.frame_id}
    follows: list[bool] = []  # per command: no sensor frame in the log since the command before it
    sensor_since = True
    for msg in frames:
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        # log time from its first frame (full float precision), on the daemon's clock: a run in
        # slow motion (run.time_scale) had its timeouts on the slowed clock
        t = (float(msg.timestamp) - t0) / time_scale
        if msg.arbitration_id == rp.codec.frame_id:
            commands.append((t, bytes(msg.data)))
            follows.append(not sensor_since)
            sensor_since = False
        elif msg.arbitration_id not in own:
            rp.queue.append((t, msg))  # fed at its bus time, as far as the commands ask
            sensor_since = sensor_since or msg.arbitration_id in sensor_ids
    # Bursts: commands with no sensor frame between them in the log (the daemon caught up on a
    # backlog: one command per set it read); per command, how many of its burst follow and the last time.
    burst_end = list(range(len(commands)))
    for i in range(len(commands) - 2, -1, -1):
        if follows[i + 1]:
            burst_end[i] = burst_end[i + 1]
    for index, (t, data) in enumerate(commands):
        end = burst_end[index]
        rp.meet(index, t, data, burst=(end - index + 1, commands[end][0]))
    return rp.result


def fed_or_compared(settings: dict[str, Any]) -> dict[int, str]:
    """The messages a replay feeds (those the daemon supervises) or compares (DamperCommand): ID -> name."""
    sup = core_from_settings(settings).sup
    ids = {s.codec.frame_id: s.codec.name for s in (sup.accel, sup.stroke, sup.status, sup.speed) if s is not None}
    command = FrameCodec(registry.DAMPER_COMMAND)
    return ids | {command.frame_id: command.name}


def law_of_log(frames: list[can.Message]) -> str | None:
    """The law of the first DamperCommand with a law's mode."""
    codec = FrameCodec(registry.DAMPER_COMMAND)
    col = codec.index(registry.mode_signal(codec.name))
    for msg in frames:
        if msg.arbitration_id != codec.frame_id or len(msg.data) != codec.dlc:
            continue
        values, _c, ok = codec.decode(bytes(msg.data))
        if ok and int(values[col]) in BY_MODE:
            return BY_MODE[int(values[col])].name
    return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help=f"CAN log recorded from a daemon's bus ({READABLE})")
    parser.add_argument("--config", metavar="FILE",
                        help="the daemon configuration of the recorded run (default: daemon.yaml next to LOG "
                             "when present, else the defaults with the law found in the log)")
    parser.add_argument("--law", choices=ONLINE, metavar="LAW",
                        help=f"override the controller law: {', '.join(ONLINE)}")
    parser.add_argument("--time-scale", type=time_scale_arg, default=None, metavar="X",
                        help="wall seconds per scenario second of a slow-motion run (default: the config's "
                        "run.time_scale; without a config, the emulator.yaml beside LOG, else 1)")
    parser.add_argument("--channel", metavar="NAME",
                        help="replay the frames of this channel only (candump's interface name, e.g. can0): "
                        "needed for a log of several buses")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    try:
        contents = read_channel(args.log, args.channel)
    except OSError as exc:
        print(f"affosmc replay: cannot read {args.log}: {exc.strerror or exc}", file=sys.stderr)
        return EX_USAGE
    except NotALogError as exc:
        print(f"affosmc replay: {exc}", file=sys.stderr)
        return EX_USAGE
    config = args.config
    beside = Path(args.log).with_name("daemon.yaml")
    if config is None and beside.is_file():
        config = str(beside)
    law = args.law or (None if config else law_of_log(contents.frames))
    try:
        settings = settings_for(config, law)
    except ConfigError as exc:
        print(f"affosmc replay: config error: {exc}", file=sys.stderr)
        return EX_CONFIG
    time_scale = args.time_scale if args.time_scale is not None else None if config else time_scale_beside(args.log)
    if time_scale is not None:
        settings["run"] = {**(settings.get("run") or {}), "time_scale": time_scale}
    # A log of another bus: one line with what it holds (exit 2, as a file that is not a CAN log),
    # not "0 frames fed ... MISMATCH" (exit 1) as if the daemon had failed.
    foreign = foreign_log_problem(contents, args.log, fed_or_compared(settings), "nothing to replay",
                                  registry.message_ids())
    if foreign:
        print(f"affosmc replay: {foreign}", file=sys.stderr)
        return EX_USAGE
    result = replay(contents.frames, settings)
    if result.mid_run:
        print(f"affosmc replay: {result.mid_run_note(args.log)}", file=sys.stderr)
    status = EX_OK if result.ok else EX_FAIL
    with printing_verdict(status):
        if args.json:
            print(json.dumps(result.as_dict() | {"bad_lines": len(contents.bad_lines), "channel": contents.channel,
                                                 "other_channels": dict(contents.left_out)}, indent=2))
        else:
            bus = (f" from channel {contents.channel} (left out: {counts_text(contents.left_out)})"
                   if contents.left_out else "")
            print(f"{args.log}: law {result.law}{f' (config {config})' if config else ''}, "
                  f"{result.frames_fed} frames fed{bus}, {len(contents.bad_lines)} bad lines")
            for m in result.mismatches[:SHOW_MISMATCHES]:
                print(f"  mismatch at command {m.index} (t {m.t_s:.6f} s): {m.cause}: "
                      f"log {m.logged} / replay {m.replayed}")
            startup = (f"{result.startup_not_compared} of the replay's start-up not compared (mid-run log), "
                       if result.mid_run else "")
            print(f"DamperCommand: {result.logged_commands} in the log, {result.replayed_commands} replayed, "
                  f"{result.matched} match, {len(result.mismatches)} mismatch, {startup}"
                  f"{result.clock_driven} clock-driven in the log -> {'OK' if result.ok else 'MISMATCH'}")
            print(f"  sets whose command the daemon withheld (read late): {result.withheld}; timeouts the bus did "
                  f"not show (frames late to the daemon): {result.late_timeouts}")
    return status
