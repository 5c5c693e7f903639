"""``telemetry.tlog``: the autopilot's MAVLink 2 stream consistent with the true motion.

What a companion computer logging the flight controller (1/1) and a MAVLink gimbal device
(component 154) would record: HEARTBEAT, SYSTEM_TIME, ATTITUDE, LOCAL_POSITION_NED,
DISTANCE_SENSOR and, for a gimballed camera, GIMBAL_DEVICE_ATTITUDE_STATUS (gimbal protocol
v2), as tlog records on the image clock (µs since the Unix epoch). Each message has its own
rate and phase, boot clocks drift, receive times lag with jitter, values carry bias and
noise (:func:`write_tlog`). Frames are NED / FRD as MAVLink defines them.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from bladevib_ros.sim.platform import Platform, euler_to_matrix, euler_to_quaternion  # noqa: E402

GIMBAL_COMPONENT = mavlink2.MAV_COMP_ID_GIMBAL
GIMBAL_FLAGS = (mavlink2.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mavlink2.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
                | mavlink2.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def write_tlog(path: str | Path, scene: dict, platform: Platform, rng: np.random.Generator) -> dict[str, int]:
    """Write the tlog of a scene; returns the number of messages of each type.

    Realism: every message is sampled at its own rate with a random phase; ``time_boot_ms``
    runs on the autopilot's boot clock (boot ``boot_offset_s`` before the first frame, running
    ``clock_drift_ppm`` fast; the gimbal device has its own, booted ``gimbal_boot_offset_s``
    before the first frame); the receive time lags the sample time by ``latency_s`` plus
    exponential jitter; angles and positions carry a constant bias plus white noise
    (EKF-like), the rangefinder white noise and centimetre quantisation. SYSTEM_TIME's Unix
    time is the autopilot's (GPS) time, ``unix_offset_s`` off the image clock.

    Gimbal attitude: ``q`` has roll and pitch relative to the horizon and, with
    GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, yaw relative to the vehicle's heading
    (``delta_yaw`` carries the same angle). The rangefinder looks along body x and reports the
    distance to the blade plane along that line.
    """
    tel = scene["telemetry"]
    t0 = float(scene["t0_unix_s"])
    boot_unix = t0 - float(tel["boot_offset_s"])
    skew = 1 + float(tel["clock_drift_ppm"]) * 1e-6
    gimballed = scene["mount"]["kind"] == "gimballed"
    rates = {k: float(v) for k, v in tel["rates_hz"].items()
             if v and (gimballed or k != "GIMBAL_DEVICE_ATTITUDE_STATUS")}
    att_bias = np.radians(tel["attitude_bias_deg"])
    pos_bias = np.asarray(tel["position_bias_m"], float)
    z_blade = float(scene["stand_off_m"])
    start, stop = -0.5, float(scene["duration_s"]) + 0.5
    events = []  # (receive_us, sample session time, type)
    for kind, rate in sorted(rates.items()):
        t = start + rng.uniform(0, 1 / rate) + np.arange(int((stop - start) * rate)) / rate
        lat = float(tel["latency_s"]) + rng.exponential(float(tel["latency_jitter_s"]), t.size)
        recv_us = np.round((t0 + t + lat) * 1e6).astype(np.int64)
        events += [(int(r), float(ti), kind) for r, ti in zip(recv_us, t)]
        if kind == "HEARTBEAT" and gimballed:
            events += [(int(r) + 137, float(ti), "GIMBAL_HEARTBEAT") for r, ti in zip(recv_us, t)]
    events.sort()
    times = np.array([e[1] for e in events])
    body = platform.body(times)
    cam = platform.camera_euler(times, body)
    boot_ms = np.floor((t0 + times - boot_unix) * skew * 1000).astype(np.int64)
    # the gimbal device is a separate board with its own boot clock (and crystal)
    gimbal_unix = t0 - float(tel["gimbal_boot_offset_s"])
    gimbal_ms = np.floor((t0 + times - gimbal_unix) * (1 - 0.5 * (skew - 1)) * 1000).astype(np.int64)
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gimbal = mavlink2.MAVLink(None, srcSystem=1, srcComponent=GIMBAL_COMPONENT)
    counts: dict[str, int] = {}
    last_us = 0
    sd_att, sd_pos = np.radians(tel["attitude_noise_deg"]), float(tel["position_noise_m"])
    with open(path, "wb") as fh:
        for i, (recv_us, _, kind) in enumerate(events):
            ms = int(boot_ms[i])
            if kind == "HEARTBEAT":
                msg = ap.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                          217, 5, mavlink2.MAV_STATE_ACTIVE)  # armed, guided, LOITER
                link = ap
            elif kind == "GIMBAL_HEARTBEAT":
                msg = gimbal.heartbeat_encode(mavlink2.MAV_TYPE_GIMBAL, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                              mavlink2.MAV_STATE_ACTIVE)
                link = gimbal
            elif kind == "SYSTEM_TIME":
                unix_us = int(round((t0 + times[i] + float(tel["unix_offset_s"])) * 1e6))
                msg, link = ap.system_time_encode(unix_us, ms), ap
            elif kind == "ATTITUDE":
                e = body["euler"][i] + att_bias + rng.normal(0, sd_att, 3)
                w = body["euler_rate"][i] + rng.normal(0, 2 * sd_att, 3)
                msg, link = ap.attitude_encode(ms, e[0], e[1], float(_wrap(e[2])), *w), ap
            elif kind == "LOCAL_POSITION_NED":
                p = body["pos_ned"][i] + pos_bias + rng.normal(0, sd_pos, 3)
                v = body["vel_ned"][i] + rng.normal(0, sd_pos, 3)
                msg, link = ap.local_position_ned_encode(ms, *p, *v), ap
            elif kind == "DISTANCE_SENSOR":
                fwd_w = platform.r_ned_w.T @ euler_to_matrix(*body["euler"][i])[:, 0]
                centre_w = (body["pos_ned"][i] - platform.p0_ned) @ platform.r_ned_w
                rng_m = (z_blade - centre_w[2]) / fwd_w[2] + rng.normal(0, float(tel["range_noise_m"]))
                msg = ap.distance_sensor_encode(ms, 20, 5000, int(round(rng_m * 100)), mavlink2.MAV_DISTANCE_SENSOR_LASER,
                                                0, mavlink2.MAV_SENSOR_ROTATION_NONE, 9)
                link = ap
            else:  # GIMBAL_DEVICE_ATTITUDE_STATUS
                rel_yaw = float(_wrap(cam[i, 2] - body["euler"][i, 2]))
                n = rng.normal(0, np.radians(tel["gimbal_noise_deg"]), 3)
                q = euler_to_quaternion(cam[i, 0] + n[0], cam[i, 1] + n[1], rel_yaw + n[2])
                nan = float("nan")
                msg = gimbal.gimbal_device_attitude_status_encode(0, 0, int(gimbal_ms[i]), GIMBAL_FLAGS, [float(v) for v in q],
                                                                  nan, nan, nan, 0, rel_yaw, nan, 0)
                link = gimbal
            last_us = max(last_us + 1, recv_us)  # a logger writes in arrival order, strictly increasing
            fh.write(last_us.to_bytes(8, "big") + msg.pack(link))
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts
