"""The tester: udsoncan's :class:`~udsoncan.client.Client` set up from the diagnostic description.

DID codecs, the security algorithm (HMAC-SHA256 of the seed with the shared secret) and the
ISO-TP addresses all come from ``daemon/diag/uds.yaml`` and the DBC, so the tester and the
server cannot disagree. :func:`open_client` takes any python-can bus.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import struct
import time
from collections.abc import Iterator, Mapping
from typing import Any

import can
import isotp
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection

from affosmc.daemon.diag.description import SESSION_EXTENDED, Description, DidSpec, load
from affosmc.daemon.diag.dtc import TFSLC
from affosmc.dbc import registry

ISOTP_PARAMS: dict[str, Any] = {"stmin": 0, "blocksize": 0, "tx_padding": 0xCC, "tx_data_min_length": 8,
                                "max_frame_size": 4095}


class SpecCodec(udsoncan.DidCodec):
    """A udsoncan codec for one DID of the description."""

    def __init__(self, spec: DidSpec) -> None:
        self.spec = spec

    def encode(self, *args: Any, **kwargs: Any) -> bytes:
        values = args[0] if args else kwargs
        return self.spec.encode(values)

    def decode(self, data: bytes) -> dict[str, Any]:
        return self.spec.decode(bytes(data))

    def __len__(self) -> int:
        return self.spec.size


def security_algo(level: int, seed: bytes, params: Any) -> bytes:  # udsoncan passes all three by name
    """udsoncan's ``security_algo``: ``params`` is the secret."""
    return hmac.new(bytes(params), bytes(seed), hashlib.sha256).digest()


def client_config(desc: Description, secret: bytes | None = None, timeout_s: float = 2.0) -> dict[str, Any]:
    config = dict(udsoncan.configs.default_client_config)
    config["data_identifiers"] = {d: SpecCodec(s) for d, s in {**desc.dids, **desc.snapshot_dids}.items()}
    config["security_algo"] = security_algo
    config["security_algo_params"] = secret or b""
    config["request_timeout"] = timeout_s + desc.p2_star_s
    config["p2_timeout"] = timeout_s
    config["p2_star_timeout"] = max(desc.p2_star_s + 1.0, timeout_s)  # after a 0x78: the server's P2*, or ours
    config["dtc_snapshot_did_size"] = 2
    # The server announces P2 = 50 ms; a tester on a busy bench PC waits ``timeout_s`` instead.
    config["use_server_timing"] = False
    return config


@contextlib.contextmanager
def open_client(bus: can.BusABC, secret: bytes | None = None, desc: Description | None = None,
                timeout_s: float = 2.0) -> Iterator[Any]:
    """A connected udsoncan client on ``bus`` (the bus stays the caller's)."""
    desc = desc or load()
    ids = registry.diag_ids()
    address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=ids.physical_request,
                            rxid=ids.physical_response)
    while bus.recv(0) is not None:  # answers to an earlier tester are not ours
        pass
    # Like P2, the transport's waits for the ECU's flow control (N_Bs) and for its next consecutive
    # frame (N_Cr) are ``timeout_s``, never below ISO 15765-2's 1 s: an ECU on a loaded bench PC may
    # pause a long answer between two frames for longer than the standard's bound.
    wait_ms = max(1000, round(timeout_s * 1000))
    params = {**ISOTP_PARAMS, "rx_flowcontrol_timeout": wait_ms, "rx_consecutive_frame_timeout": wait_ms}
    stack = isotp.CanStack(bus, address=address, params=params)
    conn = PythonIsoTpConnection(stack)
    config: Any = client_config(desc, secret, timeout_s)
    with Client(conn, config=config) as client:
        yield client


# --- what the CLI does -----------------------------------------------------------------------------

IDENT = ("part_number", "software_version", "serial_number", "vin")


def info(client: Any, desc: Description | None = None) -> dict[str, Any]:
    """Identification, law, calibration version, loop statistics and the corners' live values."""
    desc = desc or load()
    out: dict[str, Any] = {}
    names = [*IDENT, "active_law", "calibration_version", "loop_statistics", "vehicle_motion"]
    for name in names:
        did = desc.did(name).id
        value = client.read_data_by_identifier([did]).service_data.values[did]
        out[name] = value[name] if name in IDENT else value
    for k, corner in enumerate(registry.CORNERS):
        did = desc.did("corner_live", k).id
        out[f"corner_{corner}"] = client.read_data_by_identifier([did]).service_data.values[did]
    return out


def dtcs(client: Any, mask: int = 0xFF, supported: bool = False) -> list[dict[str, Any]]:
    """DTCs whose status matches ``mask``, each with its snapshot when it has one; ``supported``: every DTC
    the ECU supports whatever its status (ReadDTCInformation reportSupportedDTC, 0x0A), a passed one with
    status 0x00, which no mask matches."""
    desc = load()
    resp = client.get_supported_dtc() if supported else client.get_dtc_by_status_mask(mask)
    out = []
    for dtc in resp.service_data.dtcs:
        spec = desc.dtc(dtc.id)
        status = dtc.status.get_byte_as_int()
        entry: dict[str, Any] = {"code": f"{dtc.id:06X}", "label": spec.label if spec else "?",
                                 "name": spec.name if spec else "?", "status": status}
        records: list[Any] = []
        if not supported or status & TFSLC:  # the snapshot is taken at the first failure since the last clear
            snap = client.get_dtc_snapshot_by_dtc_number(dtc.id, record_number=desc.snapshot_record)
            records = snap.service_data.dtcs[0].snapshots if snap.service_data.dtcs else []
        entry["snapshot"] = {f"{s.did:04X}": s.data for s in records}
        out.append(entry)
    return out


def unlock(client: Any) -> None:
    """Extended session, then security access (the secret is in the client's config)."""
    client.change_session(SESSION_EXTENDED)
    client.unlock_security_access(load().security_level)


def write_gains(client: Any, gains: Mapping[str, float]) -> int:
    """Write the gains (others keep their present value) and return the new calibration version."""
    desc = load()
    spec = desc.did("calibration_gains")
    present = client.read_data_by_identifier([spec.id]).service_data.values[spec.id]
    unknown = set(gains) - set(present)
    if unknown:
        raise KeyError(f"unknown gains: {', '.join(sorted(unknown))}")
    unlock(client)
    client.write_data_by_identifier(spec.id, {**present, **{k: float(v) for k, v in gains.items()}})
    version = desc.did("calibration_version").id
    return int(client.read_data_by_identifier([version]).service_data.values[version]["active_version"])


def rollback(client: Any, version: int) -> int:
    """Make calibration ``version`` active again; the number of the new history entry."""
    routine = load().routine("calibration_rollback")
    unlock(client)
    resp = client.start_routine(routine.id, struct.pack(">H", version))
    return int.from_bytes(resp.service_data.routine_status_record[:2], "big")


# The actuator test's result state (routine 0x0201's first result byte), in words.
ACTUATOR_STATES = {0: "idle", 1: "running", 2: "passed", 3: "failed", 4: "aborted"}
ACTUATOR_PASSED = 2
ACTUATOR_PHASES = 3  # A -> E -> A (the daemon's diag.service.ACTUATOR_PHASES)


def actuator_test(client: Any, corner: int, timeout_s: float = 5.0) -> dict[str, Any]:
    """Run the actuator test on ``corner`` and wait for its result (``state`` as the ECU reports it,
    ``result`` in words: passed, failed, aborted; running when it had not ended after ``timeout_s``)."""
    routine = load().routine("actuator_test")
    unlock(client)
    client.start_routine(routine.id, bytes((corner,)))
    deadline = time.monotonic() + timeout_s
    while True:
        time.sleep(0.1)
        client.tester_present()
        record = client.get_routine_result(routine.id).service_data.routine_status_record
        result = {"state": record[0], "result": ACTUATOR_STATES.get(record[0], f"state {record[0]}"),
                  "corner": record[1], "phases_passed": record[2]}
        if result["state"] != 1 or time.monotonic() > deadline:
            return result
