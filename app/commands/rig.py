"""`exo-session rig`: the real finger rig — list ports, check, calibrate, or emulate one."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading

from serial.tools import list_ports

from app import exit_codes
from app.arguments import UsageError, whole_number
from app.paths import data_dir
from exo_driver import wire
from exo_driver.calibration import Calibration, CalibrationError, CalibrationStore, run_calibration
from exo_driver.emulator import serve_emulator
from exo_driver.realtime import LOOP_PRIORITY
from exo_driver.rig import Rig
from exo_driver.serial_link import RigError, SerialLink
from protocols.records import CHANNELS, JOINTS

#: USB vendor id of the mbed interface chip on the LPC1768 board.
MBED_VENDOR_ID = 0x0D28


def emulated_rig(seed: int) -> Rig:
    """The finger behind `rig emulate`: the simulated finger, in real time."""
    from exo_driver.clock import MonotonicClock
    from exo_driver.finger import SimulatedFinger

    return SimulatedFinger(MonotonicClock(), seed=seed, drive_compensation=False)  # the firmware boosts


def register(commands: argparse._SubParsersAction) -> None:
    rig = commands.add_parser("rig", help="the real finger rig: ports, check, calibrate, emulate",
                              description="Work with the finger rig on a serial port (or its emulator).")
    sub = rig.add_subparsers(title="rig commands", metavar="COMMAND")
    rig.set_defaults(handler=lambda args: _usage(rig))

    ports = sub.add_parser("ports", help="list the serial ports", description="List the serial ports; an mbed is marked.")
    ports.set_defaults(handler=run_ports)

    port_help = "pyserial URL or device of the rig (default: the one mbed found on USB)"
    check = sub.add_parser("check", help="handshake, show the device, its calibration and a few readings",
                           description="Handshake with the rig and show what it is and what it reads.")
    check.add_argument("--port", metavar="URL", help=port_help)
    check.add_argument("--readings", type=whole_number(1, 1000), default=5, help="readings to show (default 5)")
    check.set_defaults(handler=run_check)

    calibrate = sub.add_parser("calibrate", help="measure the flex sensors and plungers, store the result",
                               description="Walk through extension and flexion of each joint and a known "
                                           "displacement of each plunger; store the mapping for this device.")
    calibrate.add_argument("--port", metavar="URL", help=port_help)
    calibrate.set_defaults(handler=run_calibrate)

    emulate = sub.add_parser("emulate", help="an emulated rig on a pseudo-terminal (prints its path)",
                             description="Serve wire protocol 1 on a new pseudo-terminal until Ctrl-C or SIGTERM.")
    emulate.add_argument("--seed", type=whole_number(0, 2**32 - 1), default=0,
                         help="seed of the emulated device: its id and sensor gains and offsets (default 0)")
    emulate.set_defaults(handler=run_emulate)


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return exit_codes.BAD_INPUT


def _store() -> CalibrationStore:
    return CalibrationStore(data_dir())


def _port(args: argparse.Namespace) -> str:
    if args.port:
        return args.port
    mbeds = [p.device for p in list_ports.comports() if p.vid == MBED_VENDOR_ID]
    if len(mbeds) == 1:
        return mbeds[0]
    found = "no mbed" if not mbeds else f"{len(mbeds)} mbeds ({', '.join(mbeds)})"
    raise UsageError(f"exo-session rig: {found} on USB: name the rig with --port URL "
                     f"(`exo-session rig ports` lists the serial ports)")


def run_ports(args: argparse.Namespace) -> int:
    ports = sorted(list_ports.comports(), key=lambda p: p.device)
    if not ports:
        print("no serial ports found (`exo-session rig emulate` makes one)")
    for p in ports:
        marker = "  <- mbed" if p.vid == MBED_VENDOR_ID else ""
        print(f"{p.device}  {p.description}{marker}")
    return exit_codes.OK


def run_check(args: argparse.Namespace) -> int:
    url = _port(args)
    link = SerialLink(url)
    try:
        reply = link.open()
        device_id = reply.device_id_text
        kinds = [c.name.lower().replace("_", " ") for c in wire.Capability if reply.capabilities & c]
        print(f"port          {url}")
        print(f"firmware      {reply.firmware_version} (wire protocol {reply.protocol_version})")
        print(f"device id     {device_id}")
        print(f"capabilities  {', '.join(kinds) or 'none'}")
        store = _store()
        try:
            calibration = store.load(device_id)
        except CalibrationError as error:
            calibration = None
            print(f"calibration   unusable: {error}")
        else:
            if calibration is None:
                print(f"calibration   none: run `exo-session rig calibrate --port {url}`")
            else:
                print(f"calibration   {calibration.calibrated_at or 'stored'} ({store.path_for(device_id)})")
        print()
        count = link.latest().count  # type: ignore[union-attr]
        for _ in range(args.readings):
            received = link.next_telemetry(after=count, timeout_s=link.timeout_s)
            count = received.count
            print(_reading_line(received.telemetry, calibration))
        print()
        status = wire.Status(received.telemetry.status)
        print(f"status        {', '.join(s.name.lower() for s in wire.Status if status & s) or 'none'}")
        counters = link.counters()
        rejected = {k: v for k, v in counters.items() if k in wire.REJECT_REASONS and v}
        detail = ", ".join(f"{k} {v}" for k, v in rejected.items()) or "none"
        print(f"host decoder  accepted {counters['accepted']}, lost {counters['lost']}, rejected: {detail}")
        print(f"device        rejected {counters['device_rejected']} frames since power-on")
        print(f"real time     {link.realtime_refused or f'granted (the loop and the reader run at SCHED_FIFO {LOOP_PRIORITY})'}")
        for fault in link.faults():
            print(f"fault         {_fault_text(fault)}")
    except RigError as error:
        print(f"exo-session rig check: {error}", file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE
    finally:
        link.close()
    return exit_codes.OK


def _reading_line(telemetry: wire.Telemetry, calibration: Calibration | None) -> str:
    raw = (f"raw plunger {telemetry.plunger[0]:4d} {telemetry.plunger[1]:4d}  pressure {telemetry.pressure[0]:4d} "
           f"{telemetry.pressure[1]:4d}  touch {telemetry.touch[0]:4d} {telemetry.touch[1]:4d}  flex "
           + " ".join(f"{c:4d}" for c in telemetry.flex))
    if calibration is None:
        return raw
    r = calibration.reading(telemetry, telemetry.device_time_us / 1e6)
    angles = " ".join("  —  " if math.isnan(a) else f"{a:5.1f}" for a in r.joint_deg)
    return (f"{' '.join(j.upper() for j in JOINTS)} {angles} deg  piston "
            + " ".join(f"{x * 1000:5.2f}" for x in r.piston_m) + " mm  pressure "
            + " ".join(f"{p / 1000:5.1f}" for p in r.pressure_pa) + f" kPa   | {raw}")


def _fault_text(fault: wire.Fault) -> str:
    try:
        name = wire.FaultCode(fault.code).name.lower().replace("_", " ")
    except ValueError:
        name = f"code {fault.code}"
    where = f" on the {CHANNELS[fault.channel]} channel" if fault.channel < len(CHANNELS) else ""
    return f"{name}{where} (value {fault.value}, limit {fault.limit})"


def run_calibrate(args: argparse.Namespace) -> int:
    url = _port(args)
    link = SerialLink(url)
    try:
        link.open()
        calibration = run_calibration(link, ask=input, say=print)
        path = _store().save(calibration)
    except (RigError, CalibrationError) as error:
        print(f"exo-session rig calibrate: {error}", file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE
    except EOFError:
        print("exo-session rig calibrate: cancelled (input ended); nothing was stored", file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE
    finally:
        link.send(wire.Command((0, 0), flags=0))
        link.close()
    print(f"Saved the calibration of rig {calibration.device_id} to {path}.")
    return exit_codes.OK


def run_emulate(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    serve_emulator(emulated_rig(args.seed), seed=args.seed, stop=stop, on_ready=lambda path: print(path, flush=True))
    return exit_codes.OK
