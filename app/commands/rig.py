"""`exo-session rig`: the real finger rig — list ports, check, calibrate, or emulate one."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from dataclasses import dataclass

from serial.tools import list_ports

from app import exit_codes
from app.arguments import UsageError
from app.paths import data_dir
from app.printable import printable
from exo_driver.emulator.pty_device import serve_emulator
from exo_driver.real_rig import wire
from exo_driver.real_rig.calibration import Calibration, CalibrationError, CalibrationStore, run_calibration
from exo_driver.real_rig.factory_calibration import choose_calibration, pack_record
from exo_driver.real_rig.serial_link import RigError, SerialLink
from exo_driver.runtime.realtime import LOOP_PRIORITY
from exo_driver.runtime.rig_interface import Rig
from protocols.records import CHANNELS, JOINTS

#: USB vendor id of the mbed interface chip on the LPC1768 board.
MBED_VENDOR_ID = 0x0D28


def emulated_rig(seed: int) -> Rig:
    """The finger behind `rig emulate`: the simulated finger, in real time."""
    from exo_driver.runtime.clock import MonotonicClock
    from exo_driver.sim.simulated_finger import SimulatedFinger

    return SimulatedFinger(MonotonicClock(), seed=seed, drive_compensation=False)  # the firmware boosts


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
    raise UsageError(
        f"exo-session rig: {found} on USB: name the rig with --port URL "
        f"(`exo-session rig ports` lists the serial ports)"
    )


def run_ports(args: argparse.Namespace) -> int:
    ports = sorted(list_ports.comports(), key=lambda p: p.device)
    if not ports:
        print("no serial ports found (`exo-session rig emulate` makes one)")
    for p in ports:
        marker = "  <- mbed" if p.vid == MBED_VENDOR_ID else ""
        print(f"{printable(p.device)}  {printable(p.description)}{marker}")  # the names a USB device gives itself
    return exit_codes.OK


@dataclass(frozen=True)
class RigCheck:
    """What `rig check` learnt from a rig over one link, for `format_check` to print."""

    url: str
    hello: wire.HelloReply
    calibration: Calibration | None
    calibration_text: str  #: where the calibration comes from, or why there is none
    readings: list[wire.Telemetry]
    counters: dict[str, int]
    realtime_refused: str | None  #: why the loop may not run real-time; None: it may
    faults: list[wire.Fault]


def run_check(args: argparse.Namespace) -> int:
    try:
        check = gather_check(_port(args), args.readings)
    except RigError as error:
        print(printable(f"exo-session rig check: {error}"), file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE
    print(format_check(check))
    return exit_codes.OK


def gather_check(url: str, readings: int) -> RigCheck:
    """Handshake with the rig on `url`, choose its calibration, take `readings` telemetry frames,
    then its counters and faults; RigError if the link fails."""
    link = SerialLink(url)
    try:
        hello = link.open()
        try:
            choice = choose_calibration(_store(), hello.device_id_text, link.factory, url)
        except CalibrationError as error:
            calibration, calibration_text = None, f"unusable: {error}"
        else:
            calibration = choice.calibration
            calibration_text = f"{'' if calibration else 'none: '}{choice.description}"
        telemetry = _next_readings(link, readings)
        return RigCheck(
            url, hello, calibration, calibration_text, telemetry, link.counters(), link.realtime_refused, link.faults()
        )
    finally:
        link.close()


def _next_readings(link: SerialLink, readings: int) -> list[wire.Telemetry]:
    """The next `readings` telemetry frames, each newer than the last."""
    count = link.latest().count  # type: ignore[union-attr]
    frames = []
    for _ in range(readings):
        received = link.next_telemetry(after=count, timeout_s=link.timeout_s)
        count = received.count
        frames.append(received.telemetry)
    return frames


def format_check(check: RigCheck) -> str:
    """The check as `rig check` prints it: the device, its calibration, the readings, the link's health."""
    hello = check.hello
    kinds = [c.name.lower().replace("_", " ") for c in wire.Capability if hello.capabilities & c]
    status = wire.Status(check.readings[-1].status)
    counters = check.counters
    rejected = ", ".join(f"{k} {v}" for k, v in counters.items() if k in wire.REJECT_REASONS and v) or "none"
    realtime = check.realtime_refused or f"granted (the loop and the reader run at SCHED_FIFO {LOOP_PRIORITY})"
    return "\n".join(
        [
            f"port          {check.url}",
            f"firmware      {hello.firmware_version} (wire protocol {hello.protocol_version})",
            f"device id     {hello.device_id_text}",
            f"capabilities  {', '.join(kinds) or 'none'}",
            f"calibration   {check.calibration_text}",
            "",
            *(_reading_line(telemetry, check.calibration) for telemetry in check.readings),
            "",
            f"status        {', '.join(s.name.lower() for s in wire.Status if status & s) or 'none'}",
            f"host decoder  accepted {counters['accepted']}, lost {counters['lost']}, rejected: {rejected}",
            f"device        rejected {counters['device_rejected']} frames since power-on",
            f"real time     {realtime}",
            *(f"fault         {_fault_text(fault)}" for fault in check.faults),
        ]
    )


def _reading_line(telemetry: wire.Telemetry, calibration: Calibration | None) -> str:
    raw = (
        f"raw plunger {telemetry.plunger[0]:4d} {telemetry.plunger[1]:4d}  pressure {telemetry.pressure[0]:4d} "
        f"{telemetry.pressure[1]:4d}  touch {telemetry.touch[0]:4d} {telemetry.touch[1]:4d}  flex "
        + " ".join(f"{c:4d}" for c in telemetry.flex)
    )
    if calibration is None:
        return raw
    r = calibration.reading(telemetry, telemetry.device_time_us / 1e6)
    angles = " ".join("  —  " if math.isnan(a) else f"{a:5.1f}" for a in r.joint_deg)
    return (
        f"{' '.join(j.upper() for j in JOINTS)} {angles} deg  plunger "
        + " ".join(f"{x * 1000:5.2f}" for x in r.piston_m)
        + " mm  pressure "
        + " ".join(f"{p / 1000:5.1f}" for p in r.pressure_pa)
        + f" kPa   | {raw}"
    )


def _fault_text(fault: wire.Fault) -> str:
    try:
        name = wire.FaultCode(fault.code).name.lower().replace("_", " ")
    except ValueError:
        name = f"code {fault.code}"
    where = f" on the {CHANNELS[fault.channel]} channel" if fault.channel < len(CHANNELS) else ""
    return f"{name}{where} (value {fault.value}, limit {fault.limit})"


def run_calibrate(args: argparse.Namespace) -> int:
    """The user's own calibration, kept in their data folder for this device id; or with
    `--factory`, once at manufacture, the same walk-through (on the factory's fixture) with its
    result kept in the rig itself, where every host finds it at the handshake."""
    if args.factory:
        return _calibrate(_port(args), _keep_in_the_rig, factory=True)
    return _calibrate(
        _port(args),
        lambda link, calibration: (
            f"Saved the calibration of rig {calibration.device_id} to {_store().save(calibration)}."
        ),
    )


def _calibrate(url: str, keep, factory: bool = False) -> int:
    """Walk through the calibration on `url`; `keep(link, calibration)` stores it and says where."""
    link = SerialLink(url)
    try:
        link.open()
        if factory and link.factory is not None and link.factory.stored:
            print("The rig keeps a factory calibration already: this one replaces it.")
        calibration = run_calibration(link, ask=input, say=print)
        done = keep(link, calibration)
    except (RigError, CalibrationError) as error:
        print(printable(f"exo-session rig calibrate: {error}"), file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE
    except EOFError:
        print("exo-session rig calibrate: cancelled (input ended); nothing was stored", file=sys.stderr)
        return exit_codes.RUNTIME_FAILURE
    finally:
        link.send(wire.Command((0, 0), flags=0))
        link.close()
    print(done)
    return exit_codes.OK


_WRITE_REFUSED = {
    wire.FactoryAnswer.REFUSED_MOTORS_ON: "a motor was still commanded; run the calibration again",
    wire.FactoryAnswer.REFUSED_RECORD: "it took the record for another rig's (its firmware reads another format)",
    wire.FactoryAnswer.STORAGE_FAILED: "its storage failed or read back different: the rig needs service",
}


def _keep_in_the_rig(link: SerialLink, calibration: Calibration) -> str:
    """Write the factory calibration, then read it back over a new link as every host will."""
    if link.device is None or not link.device.capabilities & wire.Capability.FACTORY_CALIBRATION:
        raise CalibrationError(f"the rig on {link.url} cannot keep a factory calibration (its firmware is older)")
    record = pack_record(calibration)
    answer = link.write_factory_calibration(record).answer
    if answer != wire.FactoryAnswer.WRITTEN:
        why = _WRITE_REFUSED.get(answer, f"it gave the answer {answer}")
        raise CalibrationError(f"the rig did not store its factory calibration: {why}")
    link.close()  # storing may have stalled the board past this link's patience
    check = SerialLink(link.url)
    try:
        check.open()
        kept = check.factory
    finally:
        check.close()
    if kept is None or kept.record != record:
        raise CalibrationError(
            "the rig answered that it stored its factory calibration, but reads back another: the rig needs service"
        )
    return f"Stored the factory calibration of rig {calibration.device_id} in the rig."


def run_emulate(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    serve_emulator(emulated_rig(args.seed), seed=args.seed, stop=stop, on_ready=lambda path: print(path, flush=True))
    return exit_codes.OK
