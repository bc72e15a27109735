"""``affosmc replay LOG``: feed a recorded log through the daemon's own core (``DaemonCore``), no bus.

The replay runs on the log's own timestamps, command for command. Walking the log in order,
the frames the daemon receives (SensorAccel, SensorStroke, DamperStatus, EmuTruth, ...) are
queued; at each logged DamperCommand the queued frames go to ``DaemonCore.process`` one by one,
at the command's logged time (when the daemon was demonstrably processing: after a stall it
reads its backlog late, and its timeouts fire then, as they do here), until the core produces a
command. When the queue gives none, the command was the daemon's clock's: a fail-safe command
while the sensors are lost (``DaemonCore.timer_command`` at the logged time), or the final
SHUTDOWN. The produced command is compared byte for byte (mode, steps, counter, CRC) with the
logged one. A mismatch is reported once, with the logged command's index, its time and the
cause (mode, steps, counter, or no command to explain it), and the replay's counter is set to
the logged one so that one difference does not become a cascade.

Exit status 0 when every command matches, 1 otherwise (2 for a bad invocation).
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

from affosmc.base.config import ConfigError, load_yaml
from affosmc.base.exits import EX_CONFIG, EX_USAGE
from affosmc.base.laws import BY_MODE
from affosmc.daemon.loop import core_from_settings
from affosmc.daemon.settings import parse_settings
from affosmc.dbc import registry
from affosmc.dbc.codec import FrameCodec
from affosmc.tools.canlog import READABLE, NotALogError, read_log

DAEMON_NODE = "AFFOSMC_ECU"
SHOW_MISMATCHES = 10
CLOCK_MODES = (int(registry.ControllerMode.FAILSAFE), int(registry.ControllerMode.INIT),
               int(registry.ControllerMode.SHUTDOWN))  # what a clock-driven command's CtrlMode can be
REPLAY_BUS = {"interface": "virtual", "channel": "replay"}  # never opened: the core has no bus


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

    @property
    def ok(self) -> bool:
        return not self.mismatches and self.replayed_commands > 0

    def as_dict(self) -> dict[str, Any]:
        return {"law": self.law, "frames_fed": self.frames_fed, "logged_commands": self.logged_commands,
                "replayed_commands": self.replayed_commands, "matched": self.matched,
                "mismatches": len(self.mismatches), "clock_driven": self.clock_driven,
                "first_mismatches": [m.__dict__ for m in self.mismatches[:SHOW_MISMATCHES]], "ok": self.ok}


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
    return parse_settings(data)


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


class _Replayer:
    """The state of one replay (see the module doc)."""

    def __init__(self, settings: dict[str, Any]) -> None:
        self.ctl = core_from_settings(settings)
        self.codec = FrameCodec(registry.DAMPER_COMMAND)
        self.result = ReplayResult(law=settings["controller"]["law"])
        self.queue: deque[tuple[float, Any]] = deque()  # received frames (time, frame) not yet fed
        self.started = False
        self.last_t = 0.0  # time of the last logged command

    def meet(self, index: int, t: float, logged: bytes) -> None:
        """Reproduce logged DamperCommand ``index`` (at ``t``) and compare."""
        self.result.logged_commands += 1
        try:
            self._meet(index, t, logged)
        finally:
            self.last_t = t

    def _meet(self, index: int, t: float, logged: bytes) -> None:
        ctl, codec = self.ctl, self.codec
        if not self.started and len(logged) == codec.dlc:  # the log may start mid-run: take its counter
            ctl.cmd_counter = logged[1] & 0x0F
            self.started = True
        content = _content(codec, logged)
        clocklike = content is not None and content[0] in CLOCK_MODES and set(content[1:]) == {ctl.failsafe_step}
        snapshot = (copy.deepcopy(ctl), copy.copy(self.queue))
        produced = self._from_frames(t)
        source = "sample set"
        got = _content(codec, produced) if produced is not None else None
        if clocklike and got is not None and got[0] not in CLOCK_MODES:
            # a law command where the log has a fail-safe one: the daemon's clock fired (its sensor
            # timeout) before it read those frames, as after a stall
            self.ctl, self.queue = snapshot
            ctl = self.ctl
            produced = None
        elif content is not None and content[0] not in CLOCK_MODES and got is not None and got[0] in CLOCK_MODES:
            # a fail-safe command where the log has a law one: the gap in the log was not the daemon's
            # (frames the recorder lost, a late hub); it read those frames before its timeout fired
            self.ctl, self.queue = snapshot
            ctl = self.ctl
            produced = self._from_frames(t, in_time=True)
        if produced is None:
            # silent for longer than its sensor timeout, the daemon's timeout fired when it resumed
            stalled = t - self.last_t > ctl.sup.accel.timeout_s
            produced = self._from_clock(t, logged, force=clocklike and stalled, soft=clocklike)
            source = "clock"
        self._compare(index, t, logged, produced, source)

    def _compare(self, index: int, t: float, logged: bytes, produced: bytes | None, source: str) -> None:
        res, ctl, codec = self.result, self.ctl, self.codec
        if produced is None:
            res.mismatches.append(Mismatch(index, t, describe_command(codec, logged), "nothing",
                                           "no frame or timer explains it (sensors not lost in the replay)"))
            if len(logged) >= 2:
                ctl.cmd_counter = (logged[1] + 1) & 0x0F
            return
        res.replayed_commands += 1
        if produced == logged:
            res.matched += 1
            res.clock_driven += source == "clock"
            return
        res.mismatches.append(Mismatch(index, t, describe_command(codec, logged), describe_command(codec, produced),
                                       f"{source} command differs: {_cause(codec, logged, produced)}"))
        if len(logged) >= 2:
            ctl.cmd_counter = (logged[1] + 1) & 0x0F

    def _from_frames(self, t: float, in_time: bool = False) -> bytes | None:
        sup = self.ctl.sup
        while self.queue:
            t_frame, msg = self.queue.popleft()
            self.result.frames_fed += 1
            # at its own time, never before the last command (the daemon's clock only moves on)
            now = min(max(t_frame, self.last_t), t)
            if in_time:  # before any sensor timeout could fire
                due = [s.last_ok_s + s.timeout_s for s in (sup.accel, sup.stroke)
                       if not s.timed_out and s.last_ok_s is not None]
                now = min([now, *due])
            for out in self.ctl.process(now, msg):
                if out.arbitration_id == self.codec.frame_id:
                    return bytes(out.data)
        return None

    def _from_clock(self, t: float, logged: bytes, force: bool, soft: bool = False) -> bytes | None:
        ctl = self.ctl
        ctl.sup.update(t)
        if force and not ctl.sup.sensors_lost():  # the log says the daemon's sensor timeout had fired
            ctl.sup.expire_sensors(t)
        if soft and not ctl.sup.sensors_lost():
            # the daemon's sensors were lost by its own view (a frame not yet read) though not in the
            # replay's: its fail-safe command, without touching the replay's supervision
            ctl.steps[:] = ctl.failsafe_step
            return bytes(ctl.failsafe_frame(t, registry.ControllerMode.FAILSAFE if ctl.ever_valid
                                            else registry.ControllerMode.INIT).data)
        content = _content(self.codec, logged)
        if content is not None and content[0] == int(registry.ControllerMode.SHUTDOWN):
            return bytes(ctl.failsafe_frame(t, registry.ControllerMode.SHUTDOWN).data)
        msg = ctl.timer_command(t)
        return None if msg is None else bytes(msg.data)


def _content(codec: FrameCodec, data: bytes) -> tuple[int, ...] | None:
    """(mode, 4 steps) of a DamperCommand payload with a good CRC, else None."""
    if len(data) != codec.dlc:
        return None
    values, _counter, ok = codec.decode(data)
    if not ok:
        return None
    names = (registry.mode_signal(codec.name), *registry.corner_signals(registry.TARGET_STEP))
    return tuple(int(values[codec.index(n)]) for n in names)


def replay(frames: list[can.Message], settings: dict[str, Any]) -> ReplayResult:
    """Run ``frames`` through a fresh DaemonCore and compare its DamperCommands with the log's (module doc)."""
    rp = _Replayer(settings)
    own = daemon_frame_ids()
    t0 = float(frames[0].timestamp) if frames else 0.0
    time_scale = float(settings.get("run", {}).get("time_scale", 1.0) or 1.0)
    index = 0
    for msg in frames:
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        # log time from its first frame (full float precision), on the daemon's clock: a run in
        # slow motion (run.time_scale) had its timeouts on the slowed clock
        t = (float(msg.timestamp) - t0) / time_scale
        if msg.arbitration_id == rp.codec.frame_id:
            rp.meet(index, t, bytes(msg.data))
            index += 1
        elif msg.arbitration_id not in own:
            rp.queue.append((t, msg))
    return rp.result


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
    parser.add_argument("--law", help="override the controller law")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    try:
        contents = read_log(args.log)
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
    result = replay(contents.frames, settings)
    if args.json:
        print(json.dumps(result.as_dict() | {"bad_lines": len(contents.bad_lines)}, indent=2))
    else:
        print(f"{args.log}: law {result.law}{f' (config {config})' if config else ''}, "
              f"{result.frames_fed} frames fed, {len(contents.bad_lines)} bad lines")
        for m in result.mismatches[:SHOW_MISMATCHES]:
            print(f"  mismatch at command {m.index} (t {m.t_s:.6f} s): {m.cause}: log {m.logged} / replay {m.replayed}")
        print(f"DamperCommand: {result.logged_commands} in the log, {result.replayed_commands} replayed, "
              f"{result.matched} match, {len(result.mismatches)} mismatch, "
              f"{result.clock_driven} clock-driven in the log -> {'OK' if result.ok else 'MISMATCH'}")
    return 0 if result.ok else 1
