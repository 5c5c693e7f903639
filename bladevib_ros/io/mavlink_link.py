"""A live MAVLink link to one autopilot, as an onboard computer (component 191).

The link's I/O (socket, receive thread, tlog file): :class:`MavlinkLink`. The decoding is
:mod:`bladevib_ros.core.telemetry`, the clock mapping :mod:`bladevib_ros.core.timesync`,
the dialect :mod:`bladevib_ros.io.mavlink_dialect`. Rates in Hz, times in ns on the
host/ROS clock.
"""
from __future__ import annotations

import hashlib
import queue
import socket
import struct
import threading
import time
import types
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bladevib_ros.core.telemetry import COMPONENT_TYPES, TelemetryConverter, autopilot_time_ns
from bladevib_ros.core.timesync import BootClock
from bladevib_ros.core.types import TelemetrySample
from bladevib_ros.errors import InputError
from bladevib_ros.io.mavlink_dialect import mavlink, mavutil

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_CMD_SET_MESSAGE_INTERVAL = 511

# REQUEST_DATA_STREAM groups (ArduPilot's assignment) used when SET_MESSAGE_INTERVAL fails.
DATA_STREAM_OF = {
    "ATTITUDE": mavlink.MAV_DATA_STREAM_EXTRA1,
    "ATTITUDE_QUATERNION": mavlink.MAV_DATA_STREAM_EXTRA1,
    "LOCAL_POSITION_NED": mavlink.MAV_DATA_STREAM_POSITION,
    "ODOMETRY": mavlink.MAV_DATA_STREAM_POSITION,
    "DISTANCE_SENSOR": mavlink.MAV_DATA_STREAM_EXTRA3,
    "GIMBAL_DEVICE_ATTITUDE_STATUS": mavlink.MAV_DATA_STREAM_EXTRA3,
    "MOUNT_ORIENTATION": mavlink.MAV_DATA_STREAM_EXTRA3,
}

DEFAULT_RATES_HZ = {"ATTITUDE": 50.0, "LOCAL_POSITION_NED": 30.0, "DISTANCE_SENSOR": 10.0,
                    "GIMBAL_DEVICE_ATTITUDE_STATUS": 10.0}


def check_signature(mav, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """MAVLink 2 signature check in the specification's order: signature first, then timestamp.

    pymavlink 2.4.50 records a stream's timestamp before it verifies the
    signature, so one wrongly signed packet with a future timestamp makes every
    genuine packet of that stream look replayed. Here only a packet whose
    signature verifies may advance the stream's timestamp.
    """
    signing = mav.signing
    h = hashlib.sha256()
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
    stream_key = (msgbuf[-13], src_system, src_component)
    last = signing.stream_timestamps.get(stream_key)
    if last is not None and timestamp <= last:
        return False  # replayed
    if last is None and timestamp + 6000 * 1000 < signing.timestamp:
        return False  # a new stream more than a minute behind our clock
    signing.stream_timestamps[stream_key] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


class LinkConfigError(InputError):
    """A link parameter that cannot work (unknown message, unreadable key file)."""


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte MAVLink 2 secret key from a file.

    Accepted contents: 32 raw bytes; 64 hex digits; otherwise a passphrase whose
    SHA-256 is the key (as MAVProxy's ``signing setup <passphrase>`` does).
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise LinkConfigError(f"cannot read signing key file {path}: {exc.strerror}") from None
    if len(data) == 32:
        return data
    text = data.decode("utf-8", "replace").strip()
    if not text:
        raise LinkConfigError(f"signing key file {path} is empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode()).digest()


def parse_rates(items: list[str] | dict[str, float]) -> dict[str, float]:
    """``["ATTITUDE:50", ...]`` (or a dict) -> {message name: rate Hz}, checked against the dialect."""
    rates = dict(items) if isinstance(items, dict) else {}
    if not isinstance(items, dict):
        for item in items:
            name, sep, value = str(item).partition(":")
            try:
                rates[name.strip().upper()] = float(value) if sep else float("nan")
            except ValueError:
                raise LinkConfigError(f"bad stream rate {item!r}: expected NAME:HZ") from None
    for name, hz in rates.items():
        if not hasattr(mavlink, f"MAVLINK_MSG_ID_{name}"):
            raise LinkConfigError(f"unknown MAVLink message {name!r} in stream rates")
        if not 0.0 < hz <= 1000.0:
            raise LinkConfigError(f"stream rate of {name} must be in (0, 1000] Hz, got {hz}")
    return rates


@dataclass
class LinkConfig:
    connection: str
    baud: int = 57600
    target_system: int = 1  # 0: the first vehicle heard
    target_component: int = 1  # 0: the component of that vehicle's HEARTBEAT
    source_system: int = 1  # a companion computer shares the vehicle's system id (as mavros)
    source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER
    rates_hz: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    signing_key: bytes | None = None
    heartbeat_period_s: float = 1.0
    timesync_period_s: float = 0.1
    link_timeout_s: float = 3.0
    command_timeout_s: float = 0.5
    command_retries: int = 3
    rate_check_after_s: float = 3.0  # wait this long after an ACK before judging the rate
    rate_tolerance: float = 0.5  # achieved/requested below this is a failure
    range_orientation: int | None = 0  # DISTANCE_SENSOR orientation to use (None: any)
    tlog_path: str | None = None  # record every decoded packet with its receive time (a session's telemetry.tlog)


@dataclass
class StreamRequest:
    name: str
    rate_hz: float
    state: str = "pending"  # pending, sent, accepted, timeout (then fallback), fallback, failed
    tries: int = 0
    sent_ns: int = 0
    accepted_ns: int = 0
    rate_checks: int = 0


@dataclass
class LinkStatus:
    state: str  # opening, waiting, connected, lost
    target: tuple[int, int]
    counters: dict[str, int]
    requested_hz: dict[str, float]
    achieved_hz: dict[str, float]
    streams: dict[str, str]
    time_source: str
    offset_ns: float | None
    rtt_ms: float | None
    reboots: int
    last_error: str


class RateMeter:
    """Message rate over a sliding window of arrival times."""

    def __init__(self, window_s: float = 2.0):
        self.window_ns = int(window_s * 1e9)
        self._t: dict[str, deque[int]] = {}

    def add(self, name: str, t_ns: int) -> None:
        q = self._t.setdefault(name, deque())
        q.append(t_ns)
        while q[0] < t_ns - self.window_ns:  # bounded memory for types nobody asks about
            q.popleft()

    def reset(self) -> None:
        self._t.clear()

    def rate_hz(self, name: str, now_ns: int) -> float:
        q = self._t.get(name)
        if not q:
            return 0.0
        while q and q[0] < now_ns - self.window_ns:
            q.popleft()
        return len(q) / (self.window_ns * 1e-9)


class MavlinkLink:
    """A receive thread for one autopilot. ``start()`` launches the thread, ``close()`` stops it.

    The thread

    * opens the connection (pymavlink strings: ``udpin:0.0.0.0:14550``, ``udpout:host:port``,
      ``tcp:host:port``, a serial device with ``baud``) and re-opens it after I/O errors;
    * stamps every packet on arrival (``clock_ns``, the host/ROS clock) right after
      ``select()`` returns, so that TIMESYNC round trips are not inflated by polling;
    * waits for the target's HEARTBEAT (``target_system``/``target_component``, 0 = the first
      vehicle heard) and drops and counts packets from other senders;
    * sends its own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz and TIMESYNC requests at
      10 Hz, and answers the autopilot's TIMESYNC requests;
    * requests each stream with MAV_CMD_SET_MESSAGE_INTERVAL (one command in flight, since
      COMMAND_ACK does not say which message it acknowledges), retries, checks the achieved
      rate and falls back to REQUEST_DATA_STREAM when the command is refused, unanswered or
      its rate is not met;
    * accepts gimbal attitude also from the vehicle's other components (a MAVLink gimbal
      device has its own boot clock, mapped by the lower envelope);
    * counts garbage, CRC errors, signature failures, foreign senders; declares the link lost
      after ``link_timeout_s`` of silence, and re-requests the streams on reconnection or
      autopilot reboot (intervals are not persistent);
    * converts telemetry to :class:`TelemetrySample` on the host clock
      (:class:`~bladevib_ros.core.timesync.BootClock`);
    * optionally records a tlog (``tlog_path``): pymavlink's ``setup_logfile`` is ignored on
      UDP links, so the receive thread writes the records itself.

    The caller drains samples with :meth:`drain` and reads :meth:`status`.
    """

    def __init__(self, config: LinkConfig, clock_ns: Callable[[], int] = time.time_ns):
        self.config = config
        self.clock_ns = clock_ns  # the host (ROS system) clock the stamps are mapped onto
        self.boot_clock = BootClock()
        self.converter = TelemetryConverter(config.range_orientation)
        self.rates = RateMeter()
        self.counters: dict[str, int] = {}
        self.state = "opening"
        self.target = (config.target_system, config.target_component)
        self.streams = {n: StreamRequest(n, hz) for n, hz in config.rates_hz.items()}
        self._samples: queue.SimpleQueue[TelemetrySample] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn = None
        self._last_rx_ns = 0
        self._next_heartbeat_ns = 0
        self._next_timesync_ns = 0
        self.last_error = ""
        self._device_clocks: dict[tuple[int, int], BootClock] = {}
        self._tlog = None

    # -- public -----------------------------------------------------------
    def start(self) -> None:
        if self.config.tlog_path:
            try:
                self._tlog = open(self.config.tlog_path, "ab")
            except OSError as exc:
                raise LinkConfigError(f"cannot write tlog {self.config.tlog_path}: {exc.strerror}") from None
        self._thread = threading.Thread(target=self._run, name="mavlink_link", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_conn()
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    def drain(self) -> list[TelemetrySample]:
        out = []
        while True:
            try:
                out.append(self._samples.get_nowait())
            except queue.Empty:
                return out

    def status(self) -> LinkStatus:
        now = self.clock_ns()
        with self._lock:
            ts = self.boot_clock.timesync
            counters = dict(self.counters)
            stats = self.converter.stats
            counters.update(nan=stats.nan, out_of_range=stats.out_of_range,
                            timesync_rejected_rtt=ts.stats.rejected_rtt, timesync_resets=ts.stats.resets)
            return LinkStatus(
                state=self.state, target=self.target, counters=counters,
                requested_hz={n: s.rate_hz for n, s in self.streams.items()},
                achieved_hz={n: self.rates.rate_hz(n, now) for n in self.streams},
                streams={n: s.state for n, s in self.streams.items()},
                time_source=self.boot_clock.source, offset_ns=self.boot_clock.offset_ns,
                rtt_ms=ts.stats.last_rtt_ns * 1e-6 if ts.stats.samples or ts.stats.rejected_rtt else None,
                reboots=self.boot_clock.reboots, last_error=self.last_error)

    # -- connection -------------------------------------------------------
    @staticmethod
    def _open_pymavlink(config: LinkConfig):
        # retries=0: one connection attempt; the link thread retries itself, without pymavlink's prints.
        return mavutil.mavlink_connection(config.connection, baud=config.baud, source_system=config.source_system,
                                          source_component=config.source_component, autoreconnect=False, retries=0)

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def _close_conn(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None

    def _ensure_conn(self) -> bool:
        if self._conn is not None:
            return True
        try:
            conn = self._open_pymavlink(self.config)
        except Exception as exc:  # pymavlink raises OSError, SerialException, ValueError...
            with self._lock:
                self._count("open_errors")
                self.last_error = f"cannot open {self.config.connection}: {exc}"
            return False
        conn.mav.robust_parsing = True
        if self.config.signing_key is not None:
            conn.setup_signing(self.config.signing_key, sign_outgoing=True, allow_unsigned_callback=None)
            conn.mav.check_signature = types.MethodType(check_signature, conn.mav)
        self._conn = conn
        with self._lock:
            self.state = "waiting" if self.state == "opening" else self.state
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._ensure_conn():
                self._stop.wait(1.0)
                continue
            try:
                ready = self._conn.select(0.01)
                now = self.clock_ns()
                if ready:
                    self._check_eof()
                    while (msg := self._conn.recv_msg()) is not None:
                        self._handle(msg, now)
                self._periodic(self.clock_ns())
            except (OSError, EOFError) as exc:
                with self._lock:
                    self._count("io_errors")
                    self.last_error = f"link I/O error: {exc}"
                self._close_conn()
                self._stop.wait(0.5)
            except Exception as exc:  # a parser bug on hostile input must not end the link thread
                with self._lock:
                    self._count("internal_errors")
                    self.last_error = f"{type(exc).__name__}: {exc}"

    def _check_eof(self) -> None:
        """A TCP peer that closed makes select() ready with nothing to read; pymavlink would spin on it."""
        port = getattr(self._conn, "port", None)
        if isinstance(self._conn, mavutil.mavtcp) and port is not None:
            if port.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b"":
                raise EOFError("connection closed by the peer")

    # -- receive ----------------------------------------------------------
    def _handle(self, msg, recv_ns: int) -> None:
        mtype = msg.get_type()
        with self._lock:
            if mtype == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                key = "crc_errors" if "CRC" in reason else "signature_errors" if "signature" in reason else "garbage"
                self._count(key)
                return
            if self._tlog is not None:  # as QGroundControl/MAVProxy: every valid packet, any sender
                self._write_tlog(msg, recv_ns)
            if msg.get_msgId() < 0:  # MAVLink_unknown: valid frame, message not in the dialect
                self._count("unknown_messages")
                return
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if not self._from_target(msg, src):
                if mtype in COMPONENT_TYPES and src[0] == self.target[0] and self.state == "connected":
                    sample = self._vehicle_component(msg, src, recv_ns)
                else:
                    self._count("foreign")
                    return
            else:
                sample = self._from_autopilot(msg, mtype, recv_ns)
        if sample is not None:
            self._samples.put(sample)

    def _write_tlog(self, msg, recv_ns: int) -> None:
        try:
            self._tlog.write(struct.pack(">Q", recv_ns // 1000) + bytes(msg.get_msgbuf()))
        except OSError as exc:
            self._count("tlog_errors")
            self.last_error = f"tlog write failed: {exc.strerror}"

    def _vehicle_component(self, msg, src: tuple[int, int], recv_ns: int) -> TelemetrySample | None:
        """Another component of the vehicle (a gimbal, a companion computer's rangefinder): its own
        boot clock, mapped by the lower envelope."""
        self.rates.add(msg.get_type(), recv_ns)
        t_dev = autopilot_time_ns(msg)
        if t_dev is None:
            return None
        clock = self._device_clocks.setdefault(src, BootClock())
        clock.observe(t_dev, recv_ns)
        return self.converter.convert(msg, clock.to_host_ns(t_dev))

    def _from_autopilot(self, msg, mtype: str, recv_ns: int) -> TelemetrySample | None:
        self._last_rx_ns = recv_ns
        self._count("received")
        if mtype == "HEARTBEAT":
            self._on_heartbeat(recv_ns)
            return None
        if self.state != "connected":
            self._count("before_heartbeat")
            return None
        if mtype == "TIMESYNC":
            self._on_timesync(msg, recv_ns)
            return None
        if mtype == "COMMAND_ACK":
            self._on_command_ack(msg, recv_ns)
            return None
        self.rates.add(mtype, recv_ns)
        t_ap = autopilot_time_ns(msg)
        if t_ap is None:
            return None
        if self.boot_clock.observe(t_ap, recv_ns):
            self._on_reboot()
        return self.converter.convert(msg, self.boot_clock.to_host_ns(t_ap))

    def _from_target(self, msg, src: tuple[int, int]) -> bool:
        sysid, compid = self.target
        if sysid == 0 or compid == 0:  # not locked yet: lock onto the first vehicle heartbeat
            if msg.get_type() != "HEARTBEAT" or not self._conn.probably_vehicle_heartbeat(msg):
                return False
            if sysid not in (0, src[0]):
                return False
            self.target = (src[0], src[1] if compid == 0 else compid)
        return src == self.target

    def _on_heartbeat(self, now_ns: int) -> None:
        if self.state != "connected":
            if self.state == "lost":
                self._count("reconnects")
            self.state = "connected"
            self._restart_streams()

    def _on_reboot(self) -> None:
        self._count("reboots_detected")
        self._restart_streams()

    def _restart_streams(self) -> None:
        self.rates.reset()
        for s in self.streams.values():
            s.state, s.tries, s.rate_checks = "pending", 0, 0

    def _on_timesync(self, msg, now_ns: int) -> None:
        if msg.tc1 == 0:  # the autopilot asks us: answer with our clock
            self._send(lambda mav: mav.timesync_send(self.clock_ns(), msg.ts1))
            return
        if self.boot_clock.observe_timesync_clock(int(msg.tc1), now_ns):
            self._on_reboot()
        self.boot_clock.timesync.reply(int(msg.ts1), int(msg.tc1), now_ns)

    def _on_command_ack(self, msg, now_ns: int) -> None:
        if msg.command != MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        current = next((s for s in self.streams.values() if s.state == "sent"), None)
        if current is None:
            return
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            current.state, current.accepted_ns = "accepted", now_ns
        elif msg.result in (mavlink.MAV_RESULT_IN_PROGRESS, mavlink.MAV_RESULT_TEMPORARILY_REJECTED):
            current.state = "pending"
        else:
            self._count("interval_refused")
            self._fallback(current)

    # -- send -------------------------------------------------------------
    def _send(self, fn) -> None:
        try:
            fn(self._conn.mav)
            self._count("sent")
        except OSError:
            self._count("send_errors")

    def _periodic(self, now_ns: int) -> None:
        cfg = self.config
        with self._lock:
            if now_ns >= self._next_heartbeat_ns:
                self._next_heartbeat_ns = now_ns + int(cfg.heartbeat_period_s * 1e9)
                self._send(lambda mav: mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                          mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                          mavlink.MAV_STATE_ACTIVE))
            if self.state == "connected" and now_ns - self._last_rx_ns > cfg.link_timeout_s * 1e9:
                self.state = "lost"
                self._count("link_losses")
            if self.state != "connected":
                return
            if now_ns >= self._next_timesync_ns:
                self._next_timesync_ns = now_ns + int(cfg.timesync_period_s * 1e9)
                ts1 = self.boot_clock.timesync.request(self.clock_ns())
                self._send(lambda mav: mav.timesync_send(0, ts1))
            self._service_streams(now_ns)

    def _service_streams(self, now_ns: int) -> None:
        cfg = self.config
        in_flight = next((s for s in self.streams.values() if s.state == "sent"), None)
        if in_flight is not None and now_ns - in_flight.sent_ns > cfg.command_timeout_s * 1e9:
            self._count("command_timeouts")
            in_flight.state = "pending" if in_flight.tries < cfg.command_retries else "timeout"
            if in_flight.state == "timeout":
                self._fallback(in_flight)
            in_flight = None
        for s in self.streams.values():
            if s.state == "accepted" and now_ns - s.accepted_ns > cfg.rate_check_after_s * 1e9:
                if self.rates.rate_hz(s.name, now_ns) < cfg.rate_tolerance * s.rate_hz:
                    self._count("rate_not_met")
                    s.rate_checks += 1
                    s.accepted_ns = now_ns
                    if s.rate_checks >= 2:
                        self._fallback(s)
                    else:
                        s.state = "pending"
        if in_flight is None:
            pending = next((s for s in self.streams.values() if s.state == "pending"), None)
            if pending is not None:
                pending.state, pending.sent_ns = "sent", now_ns
                pending.tries += 1
                msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{pending.name}")
                interval_us = 1e6 / pending.rate_hz
                self._send(lambda mav: mav.command_long_send(*self.target, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                             msg_id, interval_us, 0, 0, 0, 0, 0))

    def _fallback(self, s: StreamRequest) -> None:
        """REQUEST_DATA_STREAM for the stream group of ``s`` at the highest rate asked in that group."""
        stream_id = DATA_STREAM_OF.get(s.name)
        if stream_id is None:
            s.state = "failed"
            return
        s.state = "fallback"
        s.accepted_ns = self.clock_ns()
        self._count("data_stream_fallbacks")
        rate = max(x.rate_hz for x in self.streams.values() if DATA_STREAM_OF.get(x.name) == stream_id)
        self._send(lambda mav: mav.request_data_stream_send(*self.target, stream_id, max(1, round(rate)), 1))
