"""The byte link to a finger rig over any pyserial URL: handshake, a reader thread, link health.

The reader thread decodes everything that arrives, keeps only the newest telemetry (so a
100 Hz loop never waits on the port), queues replies and faults, and sends a HEARTBEAT
every 200 ms so the device knows the host is alive. The handshake also reads the factory
calibration a device keeps, when it announces one. Link loss latches: once no telemetry
came for `link_timeout_s` (judged after each read of the port), or the port failed, the
link stays lost until the user asks for a new one; it never reconnects by itself.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import serial

from exo_driver.real_rig import wire
from exo_driver.real_rig.wire import (
    Capability,
    Configure,
    Configured,
    FactoryCalibration,
    Fault,
    FaultCode,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloReply,
    ReadFactoryCalibration,
    Telemetry,
    WriteFactoryCalibration,
)
from exo_driver.runtime.realtime import LOOP_PRIORITY, request_realtime
from protocols.records import CHANNELS

#: No telemetry for longer than this (at 100 Hz: ten frames in a row) and the link is lost.
LINK_TIMEOUT_S = 0.1
HEARTBEAT_PERIOD_S = 0.2
BAUDRATE = 115_200  # the mbed interface chip bridges USB to the LPC1768 UART at this rate: both ends agree
_READ_TIMEOUT_S = 0.01
_WRITE_TIMEOUT_S = 0.05


class RigError(Exception):
    """The rig cannot be used: one line for a person, naming the port and what to do."""


class LinkMonitor:
    """Latches link loss: silence longer than the timeout, or an explicit loss (port gone)."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.last_heard_s: float | None = None
        self.lost_at_s: float | None = None
        self.reason: str | None = None
        self.event = threading.Event()
        self._lock = threading.Lock()

    @property
    def lost(self) -> bool:
        return self.reason is not None

    def heard(self, now: float) -> None:
        """Telemetry arrived at `now`; arms the monitor on first call."""
        if self.reason is None:
            self.last_heard_s = now

    def check(self, now: float) -> bool:
        """True once the link is lost; declares it lost when silent past the timeout."""
        heard = self.last_heard_s
        if self.reason is None and heard is not None and now - heard > self.timeout_s:
            self.lose(f"no telemetry for {now - heard:.3f} s (the limit is {self.timeout_s:g} s)", now)
        return self.lost

    def lose(self, reason: str, now: float | None = None) -> None:
        with self._lock:
            if self.reason is None:
                self.reason, self.lost_at_s = reason, now
                self.event.set()


@dataclass(frozen=True, slots=True)
class Received:
    """The newest telemetry, its arrival time on the link's clock, and a running count."""

    telemetry: Telemetry
    arrived_s: float
    count: int
    session: int  # which handshake of this link it belongs to


class SerialLink:
    """One connection to a rig. `open()` handshakes; `close()` lets go of the port."""

    def __init__(
        self,
        url: str,
        *,
        timeout_s: float = 1.0,
        link_timeout_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.url = url
        self.timeout_s = timeout_s
        self.monitor = LinkMonitor(LINK_TIMEOUT_S if link_timeout_s is None else link_timeout_s)
        self.device: HelloReply | None = None
        #: The device's answer to READ_FACTORY_CALIBRATION at the handshake; None when it keeps none.
        self.factory: FactoryCalibration | None = None
        self.applied: Configured | None = None
        self._clock = clock
        self._port: serial.SerialBase | None = None
        self._reader: threading.Thread | None = None
        self._closing = threading.Event()
        self._decoder = FrameDecoder("host")
        self._send_lock = threading.Lock()
        self._seq = 0
        self._session = False
        self._sessions = 0
        self._replies: queue.Queue = queue.Queue()
        self._faults: deque[Fault] = deque(maxlen=256)
        self._latest: Received | None = None
        self._telemetry_arrived = threading.Condition()
        self._device_rejected = 0
        self._write_timeouts = 0
        self._last_write_ok_s = 0.0  # set when the port opens
        self._resync_next = False
        #: Why the reader thread runs at normal priority, or None when it runs real-time.
        self.realtime_refused: str | None = None

    # ---- opening ---------------------------------------------------------------------

    def open(self) -> HelloReply:
        """Open the port, start the reader and handshake; the newest telemetry flows after."""
        try:
            self._port = serial.serial_for_url(
                self.url, baudrate=BAUDRATE, timeout=_READ_TIMEOUT_S, write_timeout=_WRITE_TIMEOUT_S
            )
        except (serial.SerialException, ValueError, OSError) as error:
            raise RigError(f"cannot open {self.url}: {error}") from None
        self._port.reset_input_buffer()
        self._last_write_ok_s = self._clock()
        self._reader = threading.Thread(target=self._read_loop, name=f"rig reader {self.url}", daemon=True)
        self._reader.start()
        try:
            return self.handshake()
        except RigError:
            self.close()
            raise

    def handshake(self) -> HelloReply:
        """HELLO, check the protocol version, wait for the first telemetry of the session, read
        the factory calibration of a device that announces one."""
        if self.monitor.lost:
            raise RigError(f"the link to {self.url} was lost ({self.monitor.reason}); reconnect to use it again")
        self._session = False
        self._drain_replies()
        if self._send(Hello(), resync=True) is None:
            raise RigError(f"cannot write to {self.url}: {self.monitor.reason}")
        reply = self._await_reply(HelloReply, "reply to HELLO")
        if reply.protocol_version != wire.PROTOCOL_VERSION:
            newer = "exo-session" if reply.protocol_version > wire.PROTOCOL_VERSION else "the rig's firmware"
            raise RigError(
                f"{self.url} speaks wire protocol {reply.protocol_version}, this exo-session speaks "
                f"{wire.PROTOCOL_VERSION}: update {newer}"
            )
        self.device = reply
        with self._telemetry_arrived:
            first = self._telemetry_arrived.wait_for(
                lambda: (self._latest is not None and self._latest.session == self._sessions) or self.monitor.lost,
                self.timeout_s,
            )
        if not first or self.monitor.lost:
            raise RigError(f"{self.url} answered HELLO but sent no telemetry within {self.timeout_s:g} s")
        self.factory = None
        if reply.capabilities & Capability.FACTORY_CALIBRATION:
            self._send(ReadFactoryCalibration())
            self.factory = self._await_reply(FactoryCalibration, "reply to READ_FACTORY_CALIBRATION")
        return reply

    def configure(self, config: Configure) -> Configured:
        """Send the session's configuration; returns what the device applied."""
        self._drain_replies()
        self._send(config)
        reply = self._await_reply((Configured, Fault), "reply to CONFIGURE")
        if isinstance(reply, Fault):
            channel = CHANNELS[reply.channel] if reply.channel < len(CHANNELS) else f"channel {reply.channel}"
            raise RigError(
                f"{self.url} refused the configuration: the {channel} end stops would be "
                f"{reply.value}..{reply.limit} counts, outside the firmware's own"
            )
        self.applied = reply
        return reply

    def write_factory_calibration(self, record: bytes) -> FactoryCalibration:
        """Ask the device to keep `record` as its factory calibration; its answer says how it went.

        The motors must be stopped (no command for the watchdog time, no release running). A
        board may stall while it stores (the LPC1768 erases flash for about 100 ms), which this
        link may take for a loss: read the record back over a new link.
        """
        self._drain_replies()
        self._send(WriteFactoryCalibration(record))
        return self._await_reply(FactoryCalibration, "reply to WRITE_FACTORY_CALIBRATION")

    # ---- using ------------------------------------------------------------------------

    def send(self, message: wire.Message) -> int | None:
        """Send one message; its sequence number, or None (and the link lost) when the port refuses it."""
        return self._send(message)

    def latest(self) -> Received | None:
        """The newest telemetry of this session, or None before the first."""
        return self._latest

    def next_telemetry(self, after: int, timeout_s: float) -> Received:
        """Wait for telemetry newer than count `after`; RigError after `timeout_s` or on link loss."""
        with self._telemetry_arrived:
            arrived = self._telemetry_arrived.wait_for(lambda: self._count() > after or self.monitor.lost, timeout_s)
        if self.monitor.lost:
            raise RigError(f"the link to {self.url} was lost: {self.monitor.reason}")
        if not arrived:
            raise RigError(f"{self.url} sent no telemetry within {timeout_s:g} s")
        return self._latest  # type: ignore[return-value]

    def faults(self) -> list[Fault]:
        """The FAULT messages received since the last call, oldest first."""
        drained = []
        while self._faults:
            drained.append(self._faults.popleft())
        return drained

    def counters(self) -> dict[str, int]:
        """Frames accepted, lost (sequence gaps) and rejected by reason on this end, the device's
        own count of frames it rejected (from its telemetry), and writes that timed out."""
        d = self._decoder
        return {
            "accepted": d.accepted,
            "lost": d.lost,
            **d.rejected,
            "device_rejected": self._device_rejected,
            "write_timeouts": self._write_timeouts,
        }

    @property
    def link_lost(self) -> bool:
        """Judged by the reader thread after it has drained the port (every 10 ms at most), so a
        pause of this process with telemetry waiting in the port is not taken for silence."""
        return self.monitor.lost

    def close(self) -> None:
        self._closing.set()
        port = self._port
        if port is not None:
            with contextlib.suppress(Exception):  # the port may be gone; closing must still succeed
                port.cancel_read()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=1.0)
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()
        self._port = None

    # ---- inside -----------------------------------------------------------------------

    def _count(self) -> int:
        latest = self._latest
        return latest.count if latest is not None else 0

    def _send(self, message: wire.Message, resync: bool = False) -> int | None:
        port = self._port
        if port is None:
            return None
        with self._send_lock:
            seq = self._seq
            frame = wire.encode_frame(message, seq)
            self._seq = (seq + 1) & 0xFFFF
            resync, self._resync_next = resync or self._resync_next, False
            try:
                port.write(b"\0" + frame if resync else frame)  # a leading 0 ends any partial frame
            except serial.SerialTimeoutException as error:
                return None if self._write_timed_out(error) else seq
            except Exception as error:  # SerialException, OSError on a vanished port
                self.monitor.lose(f"cannot write to {self.url} ({error})", self._clock())
                return None
            self._last_write_ok_s = self._clock()
        return seq

    def _write_timed_out(self, error: Exception) -> bool:
        """pyserial also times a write out when this process was paused past the timeout after
        the bytes went out (it looks at the clock once os.write has returned): a stall of the
        host, not a dead device. So a timed-out write is counted, taken as sent (a frame that
        did not arrive shows as a sequence gap or missing reply) and the next frame resynced;
        the link is lost (True) when writes have failed for longer than the link timeout."""
        now = self._clock()
        self._write_timeouts += 1
        self._resync_next = True
        if now - self._last_write_ok_s > self.monitor.timeout_s:
            self.monitor.lose(f"cannot write to {self.url} for {now - self._last_write_ok_s:.3f} s ({error})", now)
        return self.monitor.lost

    def _drain_replies(self) -> None:
        while not self._replies.empty():
            self._replies.get_nowait()

    def _await_reply(self, kinds, what: str):
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            try:
                reply = self._replies.get(timeout=max(0.0, remaining))
            except queue.Empty:
                raise RigError(
                    f"no {what} from {self.url} within {self.timeout_s:g} s: is it an exo-session rig "
                    f"(firmware 1.x) and is nothing else using the port?"
                ) from None
            if isinstance(reply, kinds):
                return reply

    def _read_loop(self) -> None:
        # The loop reads the newest telemetry the moment it wakes: this thread must have put it there.
        self.realtime_refused = request_realtime(LOOP_PRIORITY)
        port = self._port
        next_heartbeat = self._clock() + HEARTBEAT_PERIOD_S
        while not self._closing.is_set():
            try:
                data = port.read(port.in_waiting or 1)
            except Exception as error:  # SerialException, OSError, or a port closed under us
                if not self._closing.is_set():
                    self.monitor.lose(f"the port {self.url} went away ({error})", self._clock())
                    self._wake_waiters()
                return
            now = self._clock()
            for _seq, message in self._decoder.feed(data):
                self._dispatch(message, now)
            if self.monitor.check(now):
                self._wake_waiters()
            elif self._session and now >= next_heartbeat:
                self._send(Heartbeat())
                next_heartbeat = now + HEARTBEAT_PERIOD_S

    def _dispatch(self, message: wire.Message, now: float) -> None:
        if isinstance(message, Telemetry):
            if self._session:
                self._device_rejected = message.rx_rejected
                with self._telemetry_arrived:
                    self._latest = Received(message, now, self._count() + 1, self._sessions)
                    self.monitor.heard(now)
                    self._telemetry_arrived.notify_all()
            return
        if isinstance(message, HelloReply):
            self._session = message.protocol_version == wire.PROTOCOL_VERSION
            if self._session:
                self._sessions += 1
        elif isinstance(message, Fault):
            self._faults.append(message)
            if message.code != FaultCode.CONFIG_REFUSED:
                return
        self._replies.put(message)

    def _wake_waiters(self) -> None:
        with self._telemetry_arrived:
            self._telemetry_arrived.notify_all()
