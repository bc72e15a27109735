"""The one owner of the DBC names: loads ``suspension.dbc`` and describes every frame.

Nothing else in the project spells frame IDs, bit offsets or data IDs; it asks this module
(``spec("SensorAccel").frame_id``) or builds a :class:`affosmc.dbc.codec.FrameCodec` by name.
The loaded cantools messages get their AUTOSAR E2E properties (profile 2, data ID list,
protected length) attached from the DBC attributes ``E2EProfile``/``E2EDataID``, so
``cantools.autosar.check_profile2_crc(payload, message)`` works on them directly.
"""

from __future__ import annotations

import enum
import functools
import importlib.resources
from dataclasses import dataclass

import cantools
from cantools.database.can import Database, Message
from cantools.database.can.formats.arxml.end_to_end_properties import AutosarEnd2EndProperties
from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics

DBC_FILE = "suspension.dbc"
BITRATE_BPS = 500_000  # bit/s, used when the DBC has no Baudrate attribute

CORNERS = ("FL", "FR", "RL", "RR")  # corner order everywhere (docs/CONVENTIONS.md)

# E2E profile 2 layout (fixed by the profile; checked on every message at load). Every message
# carries its own CRC and alive counter, named after the message ("SensorAccel_CRC") so that
# signal names are unique across the database, as AUTOSAR ARXML's SHORT-NAMEs must be.
CRC_SUFFIX = "_CRC"
COUNTER_SUFFIX = "_Counter"
E2E_PROFILE = "P02"
COUNTER_MODULO = 16

# Message names.
SENSOR_ACCEL = "SensorAccel"
SENSOR_STROKE = "SensorStroke"
DAMPER_COMMAND = "DamperCommand"
DAMPER_STATUS = "DamperStatus"
VEHICLE_MOTION = "VehicleMotion"  # the car's vehicle speed (ESC/ABS)
CONTROLLER_STATUS = "ControllerStatus"
CONTROLLER_DIAG_REF = "ControllerDiagRef"
CONTROLLER_DIAG_ERR = "ControllerDiagErr"
EMU_TRUTH = "EmuTruth"

# Diagnostics (UDS on ISO-TP): event-driven, no E2E; told apart by the DBC attribute
# ``DiagAddressing`` (docs/diagnostics.md).
DIAG_ADDRESSING = "DiagAddressing"
DIAG_ROLES = ("None", "PhysicalRequest", "PhysicalResponse", "FunctionalRequest")

# Per-corner signal name prefixes: signal = prefix + corner, e.g. "BodyAccelFL".
BODY_ACCEL = "BodyAccel"  # SensorAccel, m/s^2
STROKE = "Stroke"  # SensorStroke, mm in the DBC, m through the codec
TARGET_STEP = "TargetStep"  # DamperCommand, 0..8
ACTUAL_STEP = "ActualStep"  # DamperStatus, 0..8
ACT_FAULT = "ActFault"  # DamperStatus, 0/1
ACT_FAIL_SAFE = "ActFailSafe"  # DamperStatus, 0/1
CORNER_FAULT = "CornerFault"  # ControllerStatus, 0/1
CORNER_FAIL_SAFE = "CornerFailSafe"  # ControllerStatus, 0/1
REF_ACCEL = "RefAccel"  # ControllerDiagRef, m/s^2
TRACK_ERR = "TrackErr"  # ControllerDiagErr, m/s^2
MODE_SUFFIX = "_CtrlMode"  # DamperCommand_CtrlMode, ControllerStatus_CtrlMode
CMD_REJECT_COUNT = "CmdRejectCount"  # DamperStatus, commands rejected so far (mod 256)
LOOP_OVERRUN_COUNT = "LoopOverrunCount"  # ControllerStatus
FRAME_REJECT_COUNT = "FrameRejectCount"  # ControllerStatus
LOOP_TIME_MAX = "LoopTimeMax"  # ControllerStatus, ms in the DBC, s through the codec
HEAVE_ACCEL = "HeaveAccel"  # EmuTruth, m/s^2
ROLL_ACCEL = "RollAccel"  # EmuTruth, rad/s^2
PITCH_ACCEL = "PitchAccel"  # EmuTruth, rad/s^2
VEHICLE_SPEED = "VehicleSpeed"  # VehicleMotion, km/h in the DBC (0.01), m/s through the codec
VEHICLE_SPEED_VALID = "VehicleSpeedValid"  # VehicleMotion, 1 = the speed is valid


# Logs recorded before VehicleMotion existed (DBC up to 5369536) carry the vehicle speed in EmuTruth:
# 12 bits unsigned from bit 48 (Intel), 0.05 km/h a bit. EmuTruth now leaves bytes 6..7 at 0 (reserved),
# and the old emulator never sent less than 1 km/h, so a nonzero field can only be that old layout.
LEGACY_TRUTH_SPEED_START = 48
LEGACY_TRUTH_SPEED_BITS = 12
LEGACY_TRUTH_SPEED_KMH = 0.05  # km/h per bit


def legacy_truth_speed_mps(data: bytes) -> float | None:
    """The vehicle speed (m/s) of an EmuTruth payload of a log recorded before VehicleMotion; None when the
    payload has none (the field is 0, as every EmuTruth frame of the present layout has it)."""
    if len(data) * 8 < LEGACY_TRUTH_SPEED_START + LEGACY_TRUTH_SPEED_BITS:
        return None
    raw = (int.from_bytes(data, "little") >> LEGACY_TRUTH_SPEED_START) & ((1 << LEGACY_TRUTH_SPEED_BITS) - 1)
    return raw * LEGACY_TRUTH_SPEED_KMH / 3.6 if raw else None


def crc_signal(message_name: str) -> str:
    """The E2E CRC signal of message ``message_name`` (``SensorAccel_CRC``)."""
    return message_name + CRC_SUFFIX


def counter_signal(message_name: str) -> str:
    """The E2E alive counter signal of message ``message_name`` (``SensorAccel_Counter``)."""
    return message_name + COUNTER_SUFFIX


def mode_signal(message_name: str) -> str:
    """The controller mode signal (:class:`ControllerMode`) of DamperCommand or ControllerStatus."""
    return message_name + MODE_SUFFIX


class ControllerMode(enum.IntEnum):
    """Values of the ``*_CtrlMode`` signals (VAL_ tables in the DBC; a test keeps them equal)."""

    INIT = 0
    PASSIVE_SOFT = 1
    PASSIVE_MEDIUM = 2
    PASSIVE_HARD = 3
    SKYHOOK = 4
    SH_ADD = 5
    OSMC = 6
    AFFOSMC = 7
    FAILSAFE = 8
    SHUTDOWN = 9
    SKYHOOK_ADAPTIVE = 10
    OSMC_ADAPTIVE = 11
    AFFOSMC_ADAPTIVE = 12
    CLIPPED_OPTIMAL = 13


@dataclass(frozen=True)
class MessageSpec:
    """What a process needs to know about one frame, read from the DBC."""

    name: str
    frame_id: int
    dlc: int  # bytes
    cycle_time_s: float
    data_id: int  # E2E profile-2 data ID, 0..255
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    signals: tuple[str, ...]  # payload signals in DBC order, without the E2E CRC and counter
    units: tuple[str, ...]  # DBC units of ``signals``


def corner_signals(prefix: str) -> tuple[str, ...]:
    """The four per-corner signal names of ``prefix`` in corner order."""
    return tuple(prefix + corner for corner in CORNERS)


@functools.lru_cache(maxsize=1)
def database() -> Database:
    """The suspension database (loaded once, E2E properties attached)."""
    text = importlib.resources.files(__package__).joinpath(DBC_FILE).read_text(encoding="utf-8")
    db = _as_can(cantools.database.load_string(text, database_format="dbc", strict=True))
    for msg in db.messages:
        if diag_role(msg) == "None":
            check_e2e_layout(msg)
            _attach_e2e(msg)
    return db


def load_file(path: str) -> Database:
    """Another DBC file (e.g. for ``affosmc busload --dbc``), without E2E checks."""
    return _as_can(cantools.database.load_file(path))


def _as_can(db: object) -> Database:
    if not isinstance(db, Database):
        raise TypeError(f"not a CAN database: {type(db).__name__}")
    return db


def message(name: str) -> Message:
    """The cantools message ``name``."""
    return database().get_message_by_name(name)


def message_names() -> tuple[str, ...]:
    """The cyclic, E2E-protected application messages in frame-ID order (no diagnostics)."""
    return tuple(m.name for m in sorted(database().messages, key=lambda m: m.frame_id) if diag_role(m) == "None")


def message_ids() -> dict[int, str]:
    """Every message of the DBC, diagnostics included: frame ID -> name."""
    return {int(m.frame_id): str(m.name) for m in database().messages}


def diag_role(msg: Message) -> str:
    """``DiagAddressing`` of ``msg``: one of DIAG_ROLES ("None" for application messages)."""
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    if DIAG_ADDRESSING not in attrs:
        return "None"
    value = attrs[DIAG_ADDRESSING].value
    return DIAG_ROLES[value] if isinstance(value, int) else str(value)


@dataclass(frozen=True)
class DiagIds:
    """The diagnostic CAN IDs (11-bit, normal addressing)."""

    physical_request: int  # tester -> controller
    physical_response: int  # controller -> tester
    functional_request: int  # tester -> all ECUs, single frames only


def diag_ids(db: Database | None = None) -> DiagIds:
    """The diagnostic IDs of ``db`` (default: the suspension DBC); KeyError when one is missing."""
    db = database() if db is None else db
    roles = {diag_role(m): m.frame_id for m in db.messages}
    return DiagIds(roles["PhysicalRequest"], roles["PhysicalResponse"], roles["FunctionalRequest"])


def signal_owner(signal: str, db: Database | None = None) -> str | None:
    """The name of the message carrying ``signal``, or None."""
    db = database() if db is None else db
    for msg in db.messages:
        if any(s.name == signal for s in msg.signals):
            return str(msg.name)
    return None


@functools.cache
def spec(name: str) -> MessageSpec:
    """The :class:`MessageSpec` of message ``name``."""
    msg = message(name)
    payload = [s for s in msg.signals if s.name not in e2e_signals(msg.name)]
    return MessageSpec(
        name=msg.name,
        frame_id=msg.frame_id,
        dlc=msg.length,
        cycle_time_s=cycle_time_s(msg),
        data_id=data_id(msg),
        senders=tuple(msg.senders),
        receivers=tuple(sorted({r for s in msg.signals for r in s.receivers})),
        signals=tuple(s.name for s in payload),
        units=tuple(s.unit or "" for s in payload),
    )


def bitrate_bps(db: Database | None = None) -> int:
    """The bus bit rate from the DBC ``Baudrate`` attribute (bit/s)."""
    db = database() if db is None else db
    for bus in db.buses:
        if bus.baudrate:
            return int(bus.baudrate)
    return BITRATE_BPS


def cycle_time_s(msg: Message) -> float:
    """``GenMsgCycleTime`` of ``msg`` in s; ValueError when missing."""
    if not msg.cycle_time:
        raise ValueError(f"{msg.name}: no GenMsgCycleTime")
    return msg.cycle_time * 1e-3


def data_id(msg: Message) -> int:
    """The E2E data ID (DBC attribute ``E2EDataID``) of ``msg``; ValueError when missing."""
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    if "E2EDataID" not in attrs:
        raise ValueError(f"{msg.name}: no E2EDataID attribute")
    value = int(attrs["E2EDataID"].value)
    if not 0 <= value <= 0xFF:
        raise ValueError(f"{msg.name}: E2EDataID {value} outside 0..255")
    return value


def e2e_signals(message_name: str) -> tuple[str, str]:
    """(CRC, counter) signal names of message ``message_name``."""
    return crc_signal(message_name), counter_signal(message_name)


def check_e2e_layout(msg: Message) -> None:
    """Profile 2 fixes the layout: CRC = byte 0, counter = low nibble of byte 1 (Intel).

    ValueError naming the message when either signal is missing or misplaced.
    """
    names = {s.name for s in msg.signals}
    missing = [n for n in e2e_signals(msg.name) if n not in names]
    if missing:
        raise ValueError(f"{msg.name}: no E2E signal {' or '.join(missing)}")
    crc = msg.get_signal_by_name(crc_signal(msg.name))
    ctr = msg.get_signal_by_name(counter_signal(msg.name))
    ok = (
        crc.start == 0 and crc.length == 8 and crc.byte_order == "little_endian" and not crc.is_signed
        and ctr.start == 8 and ctr.length == 4 and ctr.byte_order == "little_endian" and not ctr.is_signed
        and msg.length >= 2
    )
    if not ok:
        raise ValueError(f"{msg.name}: {crc.name}/{ctr.name} not at the E2E profile-2 positions")


def _attach_e2e(msg: Message) -> None:
    e2e = AutosarEnd2EndProperties()
    e2e.category = "Profile2"
    e2e.data_ids = [data_id(msg)] * COUNTER_MODULO  # one data ID per message, for every counter
    e2e.payload_length = msg.length
    specifics = AutosarMessageSpecifics()
    specifics.e2e = e2e
    msg.autosar = specifics
