"""TIMESYNC filter (PX4's), lower-envelope offset and reboot detection on synthetic clocks with known truth."""
import numpy as np
import pytest

from bladevib_ros.core.timesync import (CONVERGENCE_WINDOW, GAIN_FINAL, GAIN_INITIAL, WARMUP_SAMPLES, BootClock,
                                        EnvelopeOffset, TimesyncFilter)
from bladevib_ros.io.tlog import envelope_offsets_ns

HOST0 = 1_700_000_000_000_000_000
SKEW = 50e-6


def boot_ns(host_ns, boot_host_ns):
    return int((host_ns - boot_host_ns) * (1 + SKEW))


def run_filter(f, n, rng, boot_host_ns, start_ns=HOST0, period_ns=100_000_000, delay_us=(150, 40)):
    errors = []
    for i in range(n):
        h = start_ns + i * period_ns
        ts1 = f.request(h)
        d_up, d_down = (int(abs(rng.normal(*delay_us)) * 1e3) for _ in range(2))
        now = h + d_up + d_down
        f.reply(ts1, boot_ns(h + d_up, boot_host_ns), now)
        errors.append(f.offset_ns - (now - boot_ns(now, boot_host_ns)))
    return np.array(errors)


def test_offset_with_skew_converges_below_100us():
    f = TimesyncFilter()
    boot_host = HOST0 - 1234_000_000_000
    err = run_filter(f, 1500, np.random.default_rng(1), boot_host)
    assert np.abs(err[100:]).max() < 100e3  # ns
    # the skew term learns the 50 ppm drift: -5 us per 100 ms sample
    assert f.skew_ns == pytest.approx(-SKEW * 100e6, rel=0.1)


def test_gain_schedule():
    f = TimesyncFilter()
    assert f.gains()[0] == pytest.approx(GAIN_INITIAL)
    gains = []
    for k in range(0, CONVERGENCE_WINDOW + 1, 50):
        f.sequence = k
        gains.append(f.gains()[0])
    assert all(a >= b for a, b in zip(gains, gains[1:]))
    assert gains[-1] == pytest.approx(GAIN_FINAL)


def test_rtt_gate_and_matching():
    f = TimesyncFilter()
    ts1 = f.request(HOST0)
    assert not f.reply(ts1, 5_000_000_000, HOST0 + 20_000_000)  # 20 ms round trip
    assert f.stats.rejected_rtt == 1 and not f.valid
    assert not f.reply(HOST0 + 1, 5_000_000_000, HOST0 + 2_000_000)  # ts1 we never sent
    assert f.stats.unmatched == 1 and not f.valid


def test_five_consecutive_outliers_reset_the_filter():
    f = TimesyncFilter()
    boot_host = HOST0 - 100_000_000_000
    run_filter(f, CONVERGENCE_WINDOW + 10, np.random.default_rng(2), boot_host)
    offset = f.offset_ns
    jumped = boot_host - 2_000_000_000  # the autopilot clock steps by 2 s
    start = HOST0 + (CONVERGENCE_WINDOW + 10) * 100_000_000
    run_filter(f, 4, np.random.default_rng(3), jumped, start_ns=start)
    assert f.stats.outliers == 4 and f.offset_ns == pytest.approx(offset, abs=1e6)
    err = run_filter(f, 30, np.random.default_rng(4), jumped, start_ns=start + 4 * 100_000_000)
    assert f.stats.resets == 1
    assert abs(err[-1]) < 200e3


def test_envelope_offset_is_min_latency():
    env = EnvelopeOffset(window_ns=2_000_000_000)
    rng = np.random.default_rng(5)
    offset = 10**18
    for i in range(500):
        t_ap = i * 10_000_000
        env.add(offset + t_ap + 1_000_000 + int(rng.exponential(5e6)), t_ap)
    assert 1_000_000 <= env.offset_ns - offset < 1_200_000


def test_boot_clock_detects_reboot():
    bc = BootClock()
    assert not bc.observe(500_000_000_000, HOST0)
    assert bc.to_host_ns(500_000_000_000) == HOST0
    assert bc.observe(300_000_000, HOST0 + 1_000_000_000)  # boot time back to 0.3 s
    assert bc.reboots == 1 and bc.source == "envelope"
    assert bc.to_host_ns(300_000_000) == HOST0 + 1_000_000_000


def test_offline_envelope_segments_and_skew():
    rng = np.random.default_rng(6)
    host = HOST0 + np.arange(0, 120_000_000_000, 20_000_000)  # 120 s at 50 Hz
    reboot_at = len(host) // 2
    boot_host = np.where(np.arange(len(host)) < reboot_at, HOST0 - 600_000_000_000, host[reboot_at] - 2_000_000_000)
    boot = ((host - boot_host) * (1 + SKEW)).astype(np.int64)
    latency = 3_000_000 + rng.exponential(4e6, len(host)).astype(np.int64)
    offsets, reboots = envelope_offsets_ns(host + latency, boot)
    assert reboots == 1
    err = boot + offsets - host  # mapped stamp minus true sample time
    assert np.all(err >= 2_000_000) and np.all(err < 3_600_000)  # min latency (3 ms) + skew bias


def test_warmup_keeps_the_tightest_round_trip():
    """A slow first exchange (5 ms RTT, all of it on the way out) must not bias the start."""
    f = TimesyncFilter()
    boot_host = HOST0 - 50_000_000_000
    ts1 = f.request(HOST0)
    f.reply(ts1, boot_ns(HOST0 + 5_000_000, boot_host), HOST0 + 5_000_000)  # sample error -2.5 ms
    err = run_filter(f, WARMUP_SAMPLES, np.random.default_rng(7), boot_host, start_ns=HOST0 + 100_000_000,
                     delay_us=(100, 10))
    assert f.converged and abs(err[-1]) < 50e3
