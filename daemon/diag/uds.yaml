# The diagnostic description of the affosmc controller (ODX-like, machine-readable).
# The UDS server (affosmc.daemon.diag), the tester CLI (affosmc diag) and docs/diagnostics.md
# are built from this file; nothing else lists DIDs, DTCs, routines or NRCs.
#
# Field types: u8 u16 u32 i16 i32 f64 (big-endian, ISO 14229 byte order) and ascii (fixed length,
# space padded). physical = raw * scale. Sessions: default (0x01), extended (0x03).
ecu:
  name: AFFOSMC_ECU
  part_number: "AFFOSMC-SAS-0001"
addressing:  # DBC message roles (attribute DiagAddressing); the IDs are the DBC's
  physical_request: PhysicalRequest
  physical_response: PhysicalResponse
  functional_request: FunctionalRequest
timing:
  p2_ms: 50        # server answers (or sends 0x78) within P2; an answer paced longer than P2/2 gets a 0x78 first
  p2_star_ms: 5000 # after a 0x78, the final answer within P2*
  s3_ms: 5000      # a non-default session falls back to default after S3 without a request
sessions:
  default: 0x01
  extended: 0x03
security:
  level: 0x01         # requestSeed 0x01, sendKey 0x02
  seed_bytes: 16
  key: HMAC-SHA256(secret, seed)  # 32 bytes; the secret from diag.secret_file (root-only)
dids:
  - id: 0xF187
    name: part_number
    text: ECU spare part number
    fields: [{name: part_number, type: ascii, length: 16}]
  - id: 0xF189
    name: software_version
    text: ECU software version (the affosmc package version)
    fields: [{name: software_version, type: ascii, length: 16}]
  - id: 0xF18C
    name: serial_number
    text: ECU serial number (diag.serial_number in the config)
    fields: [{name: serial_number, type: ascii, length: 16}]
  - id: 0xF190
    name: vin
    text: Vehicle identification number (diag.vin in the config)
    fields: [{name: vin, type: ascii, length: 17}]
  - id: 0x0100
    name: active_law
    text: Control law running now (CtrlMode value of the DBC) and the mode on the bus
    fields:
      - {name: law, type: u8}
      - {name: mode, type: u8}
  - id: 0x0101
    name: corner_live
    per_corner: true   # 0x0101 FL, 0x0102 FR, 0x0103 RL, 0x0104 RR
    text: Live signals of one corner
    fields:
      - {name: accel_mps2, type: i16, scale: 0.001, unit: m/s^2}
      - {name: stroke_speed_mps, type: i16, scale: 0.0001, unit: m/s}
      - {name: target_step, type: u8, unit: step}
      - {name: actual_step, type: u8, unit: step}   # 255 = unknown
      - {name: fail_safe, type: u8}                  # 1 = corner in fail-safe
  - id: 0x0110
    name: loop_statistics
    text: Loop statistics since start; the p99 figures are those of the latest stats line (every logging.stats_interval_s, over the last 65 536 commands)
    fields:
      - {name: samples, type: u32}
      - {name: samples_missed, type: u32}
      - {name: commands_sent, type: u32}
      - {name: overruns, type: u32}
      - {name: frames_rejected, type: u32}
      - {name: processing_p99_us, type: u32, unit: us}
      - {name: jitter_p99_us, type: u32, unit: us}
      - {name: diag_frames_dropped, type: u32}
  - id: 0x0120
    name: vehicle_motion
    text: The controller's vehicle speed (VehicleMotion; 65535 = unknown - not on the bus, timed out or not valid) and standstill as the actuator test judges it
    fields:
      - {name: speed_kmh, type: u16, scale: 0.01, unit: km/h}
      - {name: standstill, type: u8}
  - id: 0x0200
    name: calibration_gains
    text: Controller gains in the order of controller.gains in the config (SI units as named)
    fields_from: controller.gains   # one f64 per gain of the config schema
    write: {session: extended, security: true}
  - id: 0x0201
    name: calibration_version
    text: Active calibration version (0 = factory default from the YAML config) and the newest stored
    fields:
      - {name: active_version, type: u16}
      - {name: latest_version, type: u16}
# Snapshot record 0x01, taken at a DTC's first failure since the last clear.
snapshot:
  record: 0x01
  dids:
    - id: 0xDD00
      name: snapshot_time
      text: Wall time of the first failure
      fields: [{name: unix_time_s, type: u32, unit: s}]
    - id: 0xDD01
      name: snapshot_law
      text: Control law and mode at the first failure
      fields: [{name: law, type: u8}, {name: mode, type: u8}]
    - id: 0xDD02
      name: snapshot_speed
      text: The controller's vehicle speed at the first failure (65535 = unknown)
      fields: [{name: speed_kmh, type: u16, scale: 0.01, unit: km/h}]
    - id: 0xDD10
      name: snapshot_corner
      per_corner: true    # 0xDD10 FL .. 0xDD13 RR; a corner's DTC stores its corner, a message's all four
      text: The corner's signals at the first failure (same fields as corner_live)
      fields_like: corner_live
# DTCs: 3 bytes, ISO 15031-6 style (2-byte code + failure type byte). monitor = what sets it
# (docs/diagnostics.md). per_corner: code + corner index * 0x100 (FL, FR, RL, RR).
dtcs:
  - {code: 0xD10187, name: sensor_accel_lost, text: SensorAccel lost (timeout), monitor: {kind: message_lost, message: SensorAccel}}
  - {code: 0xD10181, name: sensor_accel_corrupt, text: "SensorAccel corrupted (CRC, counter, DLC)", monitor: {kind: message_corrupt, message: SensorAccel}}
  - {code: 0xD10287, name: sensor_stroke_lost, text: SensorStroke lost (timeout), monitor: {kind: message_lost, message: SensorStroke}}
  - {code: 0xD10281, name: sensor_stroke_corrupt, text: "SensorStroke corrupted (CRC, counter, DLC)", monitor: {kind: message_corrupt, message: SensorStroke}}
  - {code: 0xD10387, name: damper_status_lost, text: DamperStatus lost (timeout), monitor: {kind: message_lost, message: DamperStatus}}
  - {code: 0xD10381, name: damper_status_corrupt, text: "DamperStatus corrupted (CRC, counter, DLC)", monitor: {kind: message_corrupt, message: DamperStatus}}
  - {code: 0xD10487, name: vehicle_motion_lost, text: "VehicleMotion lost (timeout): no vehicle speed", monitor: {kind: message_lost, message: VehicleMotion}}
  - {code: 0xD10481, name: vehicle_motion_corrupt, text: "VehicleMotion corrupted (CRC, counter, DLC)", monitor: {kind: message_corrupt, message: VehicleMotion}}
  - {code: 0xD10486, name: vehicle_speed_not_valid, text: "Vehicle speed not valid (sender's qualifier, out of range or implausible)", monitor: {kind: speed_not_valid}}
  - {code: 0x501164, name: corner_implausible, per_corner: true, text: "Corner sensor values implausible (acceleration or stroke out of range)", monitor: {kind: corner_implausible}}
  - {code: 0x502196, name: actuator_not_responding, per_corner: true, text: Actuator reports a fault or drives its own fail-safe step, monitor: {kind: actuator_not_responding}}
  - {code: 0x502192, name: actuator_not_following, per_corner: true, text: Actuator position does not follow the commanded step, monitor: {kind: actuator_not_following}}
  - {code: 0xF00049, name: loop_overrun, text: Control loop overran a sample period, monitor: {kind: loop_overrun}}
routines:
  - id: 0x0201
    name: actuator_test
    text: "Drive one damper A (0) -> E (8) -> A (0), checking the reported position; only at standstill"
    start: [{name: corner, type: u8}]   # 0 FL, 1 FR, 2 RL, 3 RR
    results: [{name: state, type: u8}, {name: corner, type: u8}, {name: phases_passed, type: u8}]  # state: 0 idle, 1 running, 2 passed, 3 failed, 4 aborted
    session: extended
    security: true
    standstill: true
  - id: 0x0202
    name: calibration_rollback
    text: "Make an earlier calibration version active again (0 = the factory default of the YAML config)"
    start: [{name: version, type: u16}]
    results: [{name: active_version, type: u16}]
    session: extended
    security: true
    standstill: false
nrcs:
  0x10: generalReject
  0x11: serviceNotSupported
  0x12: subFunctionNotSupported
  0x13: incorrectMessageLengthOrInvalidFormat
  0x14: responseTooLong
  0x21: busyRepeatRequest
  0x22: conditionsNotCorrect
  0x24: requestSequenceError
  0x31: requestOutOfRange
  0x33: securityAccessDenied
  0x35: invalidKey
  0x36: exceededNumberOfAttempts
  0x37: requiredTimeDelayNotExpired
  0x72: generalProgrammingFailure
  0x78: requestCorrectlyReceivedResponsePending
  0x7E: subFunctionNotSupportedInActiveSession
  0x7F: serviceNotSupportedInActiveSession
