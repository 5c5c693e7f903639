"""Telemetry logs (``.tlog``) as QGroundControl / MAVProxy write them.

Format: records of an 8-byte big-endian receive time (µs since the Unix epoch, on the
recording computer's clock, the image clock: shared interfaces §1) followed by one raw
MAVLink v1 (0xFE) or v2 (0xFD) packet. Reading is robust: a record with an implausible
time, a failed CRC or cut off is counted and the reader re-synchronises
(:func:`iter_tlog`). The autopilot's own time is mapped onto the receive clock by the
lower envelope of ``t_recv - t_boot`` (:func:`envelope_offsets_ns`).
"""
from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.ndimage import minimum_filter1d

from bladevib_ros.core.telemetry import (COMPONENT_TYPES, TELEMETRY_TYPES, ConverterStats, TelemetryConverter,
                                         autopilot_time_ns)
from bladevib_ros.core.types import TelemetrySample
from bladevib_ros.errors import InputError
from bladevib_ros.io.mavlink_dialect import mavlink

MIN_TIME_US = 946_684_800 * 10**6  # 2000-01-01
MAX_TIME_US = 4_102_444_800 * 10**6  # 2100-01-01
MAX_STEP_US = 3600 * 10**6
MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
# Messages whose time field is the send/sample time on the boot clock (ArduPilot and PX4).
TIMED_TYPES = TELEMETRY_TYPES | {"SYSTEM_TIME", "GLOBAL_POSITION_INT", "SCALED_IMU", "SCALED_IMU2",
                                 "SCALED_PRESSURE", "RAW_IMU", "HIGHRES_IMU"}
NON_VEHICLE_TYPES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
                     mavlink.MAV_TYPE_ADSB}


class TlogError(InputError):
    """A file that is not a readable tlog."""


@dataclass
class TlogStats:
    records: int = 0
    garbage_bytes: int = 0
    crc_errors: int = 0  # and other undecodable packets
    unknown_messages: int = 0
    truncated: int = 0
    resyncs: int = 0
    foreign: int = 0  # packets not from the autopilot followed
    reboots: int = 0
    types: dict[str, int] = field(default_factory=dict)


@dataclass
class TlogRecord:
    recv_ns: int
    msg: object  # pymavlink MAVLink_message


def _packet_length(data: bytes, start: int) -> int | None:
    """Length of the packet starting at ``start`` (magic byte), or None if its header is cut off."""
    if start + 3 > len(data):
        return None
    if data[start] == MAGIC_V1:
        return 6 + data[start + 1] + 2
    return 10 + data[start + 1] + 2 + (13 if data[start + 2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)


def _plausible(t_us: int, last_us: int | None) -> bool:
    return MIN_TIME_US <= t_us <= MAX_TIME_US and (last_us is None or abs(t_us - last_us) < MAX_STEP_US)


def _resync(data: bytes, pos: int, last_us: int | None) -> int:
    """The next record start after ``pos``: a plausible time followed by a magic byte."""
    i = pos + 1
    n = len(data)
    while i + 9 <= n:
        j1, j2 = data.find(b"\xfe", i + 8), data.find(b"\xfd", i + 8)
        cands = [j for j in (j1, j2) if j >= 0]
        if not cands:
            return n
        i = min(cands) - 8
        if _plausible(struct.unpack_from(">Q", data, i)[0], last_us):
            return i
        i += 1
    return n


def iter_tlog(path: str | Path, stats: TlogStats | None = None) -> Iterator[TlogRecord]:
    """Decoded records of a tlog, in file order; problems are counted in ``stats``.

    A record whose time is implausible (before 2000, after 2100, or an hour away from its
    predecessor), whose packet fails its CRC or is cut off is counted, and the reader
    re-synchronises on the next plausible ``time + magic`` pair instead of giving up.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise TlogError(f"cannot read tlog {path}: {exc.strerror}") from None
    stats = stats if stats is not None else TlogStats()
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    pos, last_us, n = 0, None, len(data)
    while pos + 8 < n:
        t_us = struct.unpack_from(">Q", data, pos)[0]
        length = _packet_length(data, pos + 8) if data[pos + 8] in (MAGIC_V1, MAGIC_V2) else None
        if length is None or not _plausible(t_us, last_us):
            if length is None and data[pos + 8] in (MAGIC_V1, MAGIC_V2):
                stats.truncated += 1
                break
            nxt = _resync(data, pos, last_us)
            stats.garbage_bytes += nxt - pos
            stats.resyncs += 1
            pos = nxt
            continue
        end = pos + 8 + length
        if end > n:
            stats.truncated += 1
            stats.garbage_bytes += n - pos
            break
        try:
            msg = mav.decode(bytearray(data[pos + 8:end]))
        except (mavlink.MAVError, struct.error, IndexError):
            stats.crc_errors += 1
            nxt = _resync(data, pos, last_us)
            stats.garbage_bytes += nxt - pos
            pos = nxt
            continue
        pos, last_us = end, t_us
        if msg.get_msgId() < 0:
            stats.unknown_messages += 1
            continue
        stats.records += 1
        mtype = msg.get_type()
        stats.types[mtype] = stats.types.get(mtype, 0) + 1
        yield TlogRecord(t_us * 1000, msg)


def find_vehicle(records: list[TlogRecord]) -> tuple[int, int] | None:
    """(system, component) of the first vehicle HEARTBEAT (not a GCS, companion, gimbal or ADS-B)."""
    for r in records:
        m = r.msg
        if (m.get_type() == "HEARTBEAT" and m.type not in NON_VEHICLE_TYPES
                and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID):
            return m.get_srcSystem(), m.get_srcComponent()
    return None


def envelope_offsets_ns(recv_ns: np.ndarray, boot_ns: np.ndarray, window_s: float = 10.0,
                        reboot_backstep_s: float = 1.0) -> tuple[np.ndarray, int]:
    """Per-sample ``offset = min(t_recv - t_boot)`` over a centred window, per boot segment.

    Returns the offsets (ns, int64) and the number of reboots found.

    A receive time includes the link latency; the autopilot's own time (``time_boot_ms`` /
    ``time_usec``) is exact but on its boot clock. For every time-stamped message
    ``d = t_recv - t_boot = offset + latency`` with ``latency >= 0``, so the offset is the
    lower envelope of ``d``: the minimum over a centred sliding window (default 10 s),
    computed per 1 s bin. It tracks clock skew (bias at most skew x window / 2), is immune to
    latency spikes, and carries the link's minimum latency as a constant bias (ArduPilot
    stamps ATTITUDE when it sends it, so that bias is the pure transport delay). Reboots
    (boot time going back by > 1 s) start a new segment.
    """
    recv_ns = np.asarray(recv_ns, np.int64)
    boot_ns = np.asarray(boot_ns, np.int64)
    out = np.zeros(len(recv_ns), np.int64)
    if len(recv_ns) == 0:
        return out, 0
    cuts = np.flatnonzero(np.diff(boot_ns) < -int(reboot_backstep_s * 1e9)) + 1
    bounds = [0, *cuts.tolist(), len(recv_ns)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        d = recv_ns[a:b] - boot_ns[a:b]
        bins = (recv_ns[a:b] - recv_ns[a:b].min()) // 1_000_000_000
        binmin = np.full(int(bins.max()) + 1, np.iinfo(np.int64).max, np.int64)
        np.minimum.at(binmin, bins, d)
        size = max(1, int(round(window_s)))
        out[a:b] = minimum_filter1d(binmin, size=size, mode="nearest")[bins]
    return out, len(cuts)


@dataclass
class TlogTelemetry:
    samples: list[TelemetrySample]
    stats: TlogStats
    vehicle: tuple[int, int] | None
    converter_stats: ConverterStats
    time_source: str = "envelope"
    min_offset_ns: int | None = None


def load_tlog_telemetry(path: str | Path, *, vehicle: tuple[int, int] | None = None,
                        range_orientation: int | None = 0, window_s: float = 10.0) -> TlogTelemetry:
    """All telemetry of a tlog as samples on the recording (image) clock.

    Each sender (the autopilot, and the vehicle's gimbal device component, e.g. 154) has
    its own boot clock and envelope (:func:`envelope_offsets_ns`). SYSTEM_TIME is not used:
    its Unix time is the autopilot's (GPS) clock, not the image clock.
    """
    stats = TlogStats()
    records = list(iter_tlog(path, stats))
    if not records:
        raise TlogError(f"{path}: no MAVLink packets found (is it a .tlog?)")
    vehicle = vehicle or find_vehicle(records)
    timed: dict[tuple[int, int], list[tuple[TlogRecord, int]]] = {}  # per sender: its own boot clock
    for r in records:
        src = (r.msg.get_srcSystem(), r.msg.get_srcComponent())
        mtype = r.msg.get_type()
        component = mtype in COMPONENT_TYPES and vehicle is not None and src[0] == vehicle[0]
        if vehicle is not None and src != vehicle and not component:
            stats.foreign += 1
            continue
        if mtype in TIMED_TYPES:
            t = autopilot_time_ns(r.msg)
            if t is not None:
                timed.setdefault(src, []).append((r, t))
    stamped = []  # (recv_ns, stamp_ns, msg)
    min_offset = None
    for src, items in timed.items():
        recv = np.array([r.recv_ns for r, _ in items], np.int64)
        boot = np.array([t for _, t in items], np.int64)
        offsets, reboots = envelope_offsets_ns(recv, boot, window_s)
        if src == vehicle:
            stats.reboots = reboots
            min_offset = int(offsets.min())
        stamped += [(r.recv_ns, int(t + off), r.msg) for (r, t), off in zip(items, offsets)]
    stamped.sort(key=lambda x: x[0])  # convert in arrival order: gimbal needs the attitude before it
    converter = TelemetryConverter(range_orientation)
    samples = []
    for _, stamp_ns, msg in stamped:
        s = converter.convert(msg, stamp_ns)
        if s is not None:
            samples.append(s)
    samples.sort(key=lambda s: s.stamp_ns)
    return TlogTelemetry(samples, stats, vehicle, converter.stats, min_offset_ns=min_offset)


def read_tlog_telemetry(path: str | Path) -> list[TelemetrySample]:
    """Telemetry samples of a tlog on the image clock (Unix-epoch ns), sorted by stamp."""
    return load_tlog_telemetry(path).samples


def write_tlog(path: str | Path, records: list[TlogRecord]) -> None:
    """Records as a tlog (each packet's own bytes after its receive time), e.g. re-timed ones."""
    with open(path, "wb") as f:
        for r in records:
            f.write(struct.pack(">Q", r.recv_ns // 1000) + bytes(r.msg.get_msgbuf()))
