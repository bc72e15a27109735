"""``affosmc diag info | dtc [--clear | --mask HEX | --supported] | read DID | write-gains FILE | rollback VERSION |
actuator-test CORNER | unlock``: a UDS tester over any python-can bus.

The bus: ``--config FILE`` takes the ``bus`` section of a daemon or emulator YAML, or
``--interface``/``--channel`` (plus ``--bus-arg key=value``) name it directly. The secret for
SecurityAccess is read from ``--secret-file`` (default ``$AFFOSMC_DIAG_SECRET_FILE``).
Exit codes: 0 ok, 1 negative response or timeout, or an actuator test that did not pass, 2 usage, 69 no bus.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from typing import Any

import can
import udsoncan.exceptions
import yaml

from affosmc.base.config import ConfigError, load_yaml
from affosmc.daemon.diag.description import load
from affosmc.dbc import registry
from affosmc.tools.diag import tester

EX_FAIL, EX_USAGE, EX_UNAVAILABLE = 1, 2, 69


def add_arguments(parser: argparse.ArgumentParser) -> None:
    bus = parser.add_argument_group("bus")
    bus.add_argument("--config", metavar="FILE", help="take the bus section of this daemon/emulator YAML")
    bus.add_argument("--interface", help="python-can interface (socketcan, remote, virtual, ...)")
    bus.add_argument("--channel", help="python-can channel (can0, vcan0, ws://127.0.0.1:PORT/)")
    bus.add_argument("--bus-arg", action="append", default=[], metavar="KEY=VALUE", help="more python-can kwargs")
    parser.add_argument("--secret-file", default=os.environ.get("AFFOSMC_DIAG_SECRET_FILE"),
                        help="SecurityAccess secret (default $AFFOSMC_DIAG_SECRET_FILE)")
    parser.add_argument("--timeout", type=float, default=2.0,
                        help="seconds to wait for an answer (P2) and for each frame of a long one "
                             "(ISO-TP N_Bs, N_Cr; at least 1)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    sub = parser.add_subparsers(dest="action", required=True)
    sub.add_parser("info", help="identification, law, calibration version, loop statistics, live corners")
    dtc = sub.add_parser("dtc", help="stored DTCs with status and snapshot")
    dtc.add_argument("--clear", action="store_true", help="clear all DTCs")
    which = dtc.add_mutually_exclusive_group()
    which.add_argument("--mask", type=_mask, default=REPORTED_STATUS, metavar="HEX",
                       help=f"report the DTCs whose status has any of these bits (default {REPORTED_STATUS:02X}: "
                            "failed now, this cycle or since the last clear, pending, confirmed, warning lamp; "
                            "FF: any bit, which a DTC tested and passed since the last clear does not have)")
    which.add_argument("--supported", action="store_true",
                       help="every DTC the ECU supports, whatever its status (0x00: tested, passed)")
    read = sub.add_parser("read", help="read one DID (hex, e.g. F190, or its name)")
    read.add_argument("did")
    write = sub.add_parser("write-gains", help="write calibration gains from a YAML mapping (name: value)")
    write.add_argument("file")
    back = sub.add_parser("rollback", help="make an earlier calibration version active (0 = YAML default)")
    back.add_argument("version", type=_version, help="0..65535")
    act = sub.add_parser("actuator-test", help="drive one damper A -> E -> A (vehicle at standstill)")
    act.add_argument("corner", choices=registry.CORNERS)
    sub.add_parser("unlock", help="extended session and security access (checks the secret)")


def bus_config(args: argparse.Namespace) -> dict[str, Any]:
    """python-can kwargs from the arguments (raises ConfigError)."""
    config: dict[str, Any] = {}
    if args.config:
        data = load_yaml(args.config)
        if not isinstance(data, dict) or not isinstance(data.get("bus"), dict):
            raise ConfigError("bus", f"{args.config}: no bus section")
        config.update(data["bus"])
    if args.interface:
        config["interface"] = args.interface
    if args.channel:
        config["channel"] = args.channel
    for item in args.bus_arg:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError("--bus-arg", f"expected KEY=VALUE, got {item!r}")
        config[key] = yaml.safe_load(value)
    if "interface" not in config or "channel" not in config:
        raise ConfigError("bus", "give --config FILE or --interface and --channel")
    config.pop("can_filters", None)
    return config


# ISO 14229-1 DTC status bits that say something happened: testFailed, testFailedThisOperationCycle,
# pendingDTC, confirmedDTC, testFailedSinceLastClear, warningIndicatorRequested (0xAF); not the two
# "test not completed" bits, which every supported DTC has after a clear.
REPORTED_STATUS = 0xAF


def _mask(text: str) -> int:
    try:
        value = int(text, 16)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a hex byte, got {text!r}") from None
    if not 0 < value <= 0xFF:
        raise argparse.ArgumentTypeError(f"must be 01..FF, got {text}")
    return value


def _version(text: str) -> int:
    """A calibration version (routine 0x0202's u16)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a version number, got {text!r}") from None
    if not 0 <= value <= 0xFFFF:
        raise argparse.ArgumentTypeError(f"must be 0..65535, got {text}")
    return value


def _did(text: str) -> int:
    """A DID of the description, by name (``corner_live.FL``) or by hex number; ValueError otherwise."""
    desc = load()
    for d in desc.dids.values():
        if text in (d.name, f"{d.name}.{registry.CORNERS[d.corner]}" if d.corner is not None else ""):
            return d.id
    try:
        did = int(text, 16)
    except ValueError:
        did = -1
    if did not in {d.id for d in desc.dids.values()}:
        names = ", ".join(sorted({d.name for d in desc.dids.values()}))
        raise ValueError(f"unknown DID {text!r}: a name ({names}) or the hex number of one") from None
    return did


# Actions that unlock the ECU first: without the secret the key would be empty, a failed attempt that
# counts towards the ECU's lockout (kept across its restarts).
NEEDS_SECRET = ("unlock", "write-gains", "rollback", "actuator-test")


def _secret(path: str | None) -> bytes | None:
    if not path:
        return None
    with open(path, "rb") as fh:
        return fh.read().strip()


def _action(client: Any, args: argparse.Namespace) -> Any:
    if args.action == "info":
        return tester.info(client)
    if args.action == "dtc":
        if args.clear:
            client.clear_dtc(0xFFFFFF)
            return {"cleared": True}
        return tester.dtcs(client, args.mask, supported=args.supported)
    if args.action == "read":
        did = _did(args.did)
        return client.read_data_by_identifier([did]).service_data.values[did]
    if args.action == "write-gains":
        gains = load_yaml(args.file)
        if not isinstance(gains, dict):
            raise ConfigError(args.file, "expected a mapping of gain names to numbers")
        return {"active_version": tester.write_gains(client, gains)}
    if args.action == "rollback":
        return {"active_version": tester.rollback(client, args.version)}
    if args.action == "actuator-test":
        return tester.actuator_test(client, registry.CORNERS.index(args.corner))
    tester.unlock(client)
    return {"unlocked": True}


def _print(result: Any, as_json: bool, action: str = "") -> None:
    if as_json:
        print(json.dumps(result, indent=2, default=str))
    elif action == "actuator-test":
        corner = registry.CORNERS[result["corner"]] if result["corner"] < len(registry.CORNERS) else result["corner"]
        print(f"actuator test {corner}: {result['result']} ({result['phases_passed']} of {tester.ACTUATOR_PHASES} "
              f"phases reached, state {result['state']})")
    elif isinstance(result, list):
        for row in result:
            print(f"{row['label']} {row['code']} status 0x{row['status']:02X} {row['name']}")
            for did, values in row.get("snapshot", {}).items():
                print(f"    {did}: {values}")
        if not result:
            print("no DTCs")
    elif isinstance(result, dict):
        for key, value in result.items():
            print(f"{key}: {value}")
    else:
        print(result)


def run(args: argparse.Namespace) -> int:
    try:
        config = bus_config(args)
        secret = _secret(args.secret_file)
        if args.action == "read":
            _did(args.did)  # an unknown DID is the user's, before any bus traffic
    except (ConfigError, OSError, ValueError) as exc:
        print(f"affosmc diag: {exc}", file=sys.stderr)
        return EX_USAGE
    if args.action in NEEDS_SECRET and not secret:
        print(f"affosmc diag: {args.action} needs the SecurityAccess secret (--secret-file or "
              "$AFFOSMC_DIAG_SECRET_FILE): an empty key would count as a failed attempt towards the ECU's lockout",
              file=sys.stderr)
        return EX_USAGE
    logging.getLogger("UdsClient").setLevel(logging.CRITICAL)  # its errors are ours to tell, once
    try:
        bus = can.Bus(**config)
    except Exception as exc:  # every driver raises its own kind
        print(f"affosmc diag: bus unavailable: {exc}", file=sys.stderr)
        return EX_UNAVAILABLE
    try:
        with tester.open_client(bus, secret, timeout_s=args.timeout) as client:
            result = _action(client, args)
            _print(result, args.json, args.action)
        if args.action == "actuator-test" and result["state"] != tester.ACTUATOR_PASSED:
            return EX_FAIL  # failed, aborted, or not ended in time
        return 0
    except (udsoncan.exceptions.NegativeResponseException, udsoncan.exceptions.TimeoutException,
            udsoncan.exceptions.InvalidResponseException, udsoncan.exceptions.UnexpectedResponseException) as exc:
        print(f"affosmc diag: {exc}", file=sys.stderr)
        return EX_FAIL
    except BrokenPipeError:
        raise  # the reader went away (`| head`): the command line's handler ends quietly
    except (ConfigError, KeyError, ValueError, OSError) as exc:
        print(f"affosmc diag: {exc}", file=sys.stderr)
        return EX_USAGE
    finally:
        bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="affosmc diag", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
