"""The real finger rig as a `Rig`: wire protocol 1 over a serial port, readings in SI units.

`read()` holds the 100 Hz loop 3 ms at most: it returns the newest telemetry the reader thread
has decoded, calibrated, or None when nothing new arrived in that time. The calibration is the
user's own for the device, else the factory calibration the device keeps. Link loss is
reported, not hidden: `link_lost` turns True (and `link_lost_event` is set) when no telemetry
came for 100 ms or the port failed; from then on `read()` returns None and `write()` does
nothing, until the user asks for `reconnect()`. The rig never reconnects by itself.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from exo_driver.real_rig import wire
from exo_driver.real_rig.calibration import Calibration, CalibrationError, CalibrationStore, RigLimits
from exo_driver.real_rig.factory_calibration import choose_calibration
from exo_driver.real_rig.serial_link import RigError, SerialLink
from exo_driver.real_rig.wire import Command, EmergencyStop, Release, Status
from exo_driver.runtime.rig_interface import RigCommand, RigInfo, RigReading

#: The device's 100 Hz telemetry and the loop's 100 Hz tick drift past each other, so a frame
#: due now often lands a moment after the loop looks. Wait this long for it rather than call
#: the reading missing: the loop then holds its last command without a look at the finger, and
#: from a second missing tick on the motors are off (the supervisor's hold_missing_ticks).
READ_WAIT_S = 0.003


class SerialRig:
    """A rig on `url` (any pyserial URL: /dev/ttyACM0, /dev/pts/5, rfc2217://host:port ...).

    `calibration` is the mapping for the device, or a store to look up the user's own in by the
    device id found in the handshake, with the device's factory calibration as the fallback.
    `link_timeout_s` defaults to serial_link.LINK_TIMEOUT_S (0.1 s).
    """

    def __init__(
        self,
        url: str,
        calibration: Calibration | CalibrationStore,
        *,
        timeout_s: float = 1.0,
        limits: RigLimits | None = None,
        link_timeout_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.url = url
        self.limits = limits or RigLimits()
        self._source = calibration
        self._timeout_s = timeout_s
        self._link_timeout_s = link_timeout_s
        self._clock = clock
        self._link: SerialLink | None = None
        self.calibration: Calibration | None = calibration if isinstance(calibration, Calibration) else None
        self._stopped = True
        self._last_count = 0
        self._time_base_us = 0
        self._last_device_us: int | None = None

    # ---- the Rig protocol ----------------------------------------------------------------

    #: Telemetry may pause this many 10 ms ticks (USB and OS scheduling) before the supervisor
    #: calls the readings stale; the link itself is lost after LINK_TIMEOUT_S.
    tolerated_gap_ticks = 7

    def start(self) -> RigInfo:
        """Connect (the first time), handshake and configure the device's own limits."""
        if self._link is None:
            link = SerialLink(
                self.url, timeout_s=self._timeout_s, link_timeout_s=self._link_timeout_s, clock=self._clock
            )
            reply = link.open()
            self._link = link
        else:
            reply = self._link.handshake()
        try:
            self.calibration = self._calibration_for(reply.device_id_text)
            self._link.configure(self.calibration.device_config(self.limits))
        except (RigError, CalibrationError):
            self.close()
            raise
        self._stopped = False
        return RigInfo(
            name=self.url,
            firmware_version=reply.firmware_version,
            simulated=bool(reply.capabilities & wire.Capability.EMULATOR),
        )

    def read(self) -> RigReading | None:
        link = self._link
        if link is None or self.calibration is None or link.link_lost:
            return None
        received = link.latest()
        if received is None or received.count == self._last_count:
            try:
                received = link.next_telemetry(self._last_count, READ_WAIT_S)
            except RigError:
                return None
        self._last_count = received.count
        return self.calibration.reading(received.telemetry, self._device_seconds(received.telemetry.device_time_us))

    def write(self, command: RigCommand) -> None:
        """COMMAND (duty in ±1 as ±10000, brake on) or RELEASE; ignored after stop() or link loss."""
        link = self._link
        if link is None or self._stopped or link.monitor.lost:
            return
        if command.release:
            link.send(Release())
        else:
            link.send(Command((wire.duty_to_wire(command.duty[0]), wire.duty_to_wire(command.duty[1]))))

    def stop(self) -> None:
        """Zero duty, then EMERGENCY_STOP: the device latches its drivers off until the next start().

        Best effort on a lost link (the port may still carry it). To retract the plungers,
        write a release and wait for it before stopping.
        """
        self._stopped = True
        link = self._link
        if link is not None:
            link.send(Command((0, 0), flags=0))
            link.send(EmergencyStop())

    def close(self) -> None:
        self.stop()
        if self._link is not None:
            self._link.close()
            self._link = None

    # ---- beyond the protocol -----------------------------------------------------------

    def reconnect(self) -> RigInfo:
        """A new link on the user's word: close whatever is left, open again, handshake."""
        self.close()
        self._last_count, self._time_base_us, self._last_device_us = 0, 0, None
        return self.start()

    @property
    def link_lost(self) -> bool:
        """True once the link is lost (no telemetry for link_timeout_s, or the port failed)."""
        return self._link is not None and self._link.link_lost

    @property
    def link_lost_reason(self) -> str | None:
        return self._link.monitor.reason if self._link is not None else None

    @property
    def link_lost_event(self) -> threading.Event | None:
        """Set the moment the link is declared lost (for a supervisor that waits on it)."""
        return self._link.monitor.event if self._link is not None else None

    @property
    def link(self) -> SerialLink | None:
        """The link underneath, for diagnostics (applied configuration, counters, monitor)."""
        return self._link

    @property
    def device(self) -> wire.HelloReply | None:
        return self._link.device if self._link is not None else None

    @property
    def status(self) -> Status | None:
        """The device's status bits in its newest telemetry."""
        received = self._link.latest() if self._link is not None else None
        return Status(received.telemetry.status) if received is not None else None

    def counters(self) -> dict[str, int]:
        return self._link.counters() if self._link is not None else {}

    def faults(self) -> list[wire.Fault]:
        """The device's FAULT messages since the last call."""
        return self._link.faults() if self._link is not None else []

    def _calibration_for(self, device_id: str) -> Calibration:
        source = self._source
        if isinstance(source, Calibration):
            if source.device_id != device_id:
                raise CalibrationError(
                    f"the calibration is for rig {source.device_id}, but {self.url} is rig "
                    f"{device_id}: calibrate this one"
                )
            return source
        choice = choose_calibration(source, device_id, self._link.factory, self.url)  # type: ignore[union-attr]
        if choice.calibration is None:
            raise CalibrationError(f"the rig {device_id} on {self.url} is not calibrated: {choice.description}")
        return choice.calibration

    def _device_seconds(self, device_us: int) -> float:
        """The device's wrapping 32-bit microseconds as seconds that keep counting."""
        if self._last_device_us is not None and device_us < self._last_device_us:
            self._time_base_us += 1 << 32
        self._last_device_us = device_us
        return (self._time_base_us + device_us) / 1e6
