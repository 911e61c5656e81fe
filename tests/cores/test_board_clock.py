"""Board clock -> host time mapping (airpulse_bridge.link.board_clock)."""

import numpy as np
import pytest

from airpulse_bridge.link.board_clock import BoardClock, SimClockGate

WRAP = 1 << 32


def simulate(n=30_000, rate=1000.0, drift_ppm=80.0, board_start_us=5_000_000, host_start_ns=10**15,
             min_delay_ns=1_500_000, jitter_ns=500_000, read_period_ns=4_000_000, seed=1):
    """Board samples at ``rate`` on a drifting clock; arrivals = true time + delay, read in bursts.

    Returns (raw board_us (wrapped u32), arrival_ns, true host time of sampling ns).
    """
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    board_us = board_start_us + np.round(k * 1e6 / rate).astype(np.int64)
    # board runs fast by drift_ppm: board elapsed = host elapsed * (1 + drift)
    true_ns = host_start_ns + ((board_us - board_start_us) * 1000 / (1 + drift_ppm * 1e-6)).astype(np.int64)
    at_host = true_ns + min_delay_ns + rng.exponential(jitter_ns, n).astype(np.int64)
    # the reader wakes up every read_period (+- jitter) and takes everything that arrived
    phase = int(rng.integers(read_period_ns))
    ticks = np.ceil((at_host - host_start_ns - phase) / read_period_ns)
    reads = ticks * read_period_ns + host_start_ns + phase
    arrival = np.maximum.accumulate(reads.astype(np.int64) + rng.integers(0, 200_000, n))
    return board_us % WRAP, arrival, true_ns


def run(clock, raw, arrival):
    return np.array([clock.stamp(int(b), int(a)) for b, a in zip(raw, arrival, strict=True)], dtype=np.int64)


@pytest.mark.parametrize('seed,read_period_ns', [(1, 4_000_000), (3, 4_000_000), (4, 1_000_000)])
def test_stamps_monotonic_jitter_free_and_settle_on_the_envelope(seed, read_period_ns):
    # 1 kHz samples read every 1 or 4 ms: the delay floor aliases with a 1 ms / 80 ppm = 12.5 s
    # beat, the hard case for the slope; once two beats are in the window the estimate settles.
    raw, arrival, true_ns = simulate(n=40_000, seed=seed, read_period_ns=read_period_ns)
    c = BoardClock()
    out = run(c, raw, arrival)
    assert np.all(np.diff(out) > 0)
    assert np.all(out <= arrival + 2_000_000)
    d_arr = np.diff(arrival[1000:])
    assert np.std(d_arr) > 5e5  # arrivals come in bursts of a read: ~ms of jitter
    # stamps keep the 1 ms sample spacing from the start (after 1 s): corrections are slewed
    d_out = np.diff(out[1000:])
    assert np.std(d_out) < 2_000  # < 2 us
    assert np.max(np.abs(d_out - 1_000_000)) <= 11_000
    settled = slice(25_000, None)
    assert np.all(out[settled] <= arrival[settled] + 50_000)  # not after the arrival (50 us)
    # stamp = sampling time + (nearly) the minimal transport delay, constant
    err = out[settled] - true_ns[settled]
    assert np.all(err > 0)
    assert np.ptp(err) < 200_000  # 0.2 ms
    assert abs(np.median(err) - 1_500_000) < 300_000
    assert c.drift * 1e6 == pytest.approx(80.0, abs=10.0)
    assert c.synced and c.resets == 0


def test_negative_drift_and_slow_rate():
    raw, arrival, true_ns = simulate(n=6000, rate=100.0, drift_ppm=-120.0, read_period_ns=1_000_000, seed=3)
    c = BoardClock()
    out = run(c, raw, arrival)
    assert np.all(np.diff(out) > 0)
    err = out[2000:] - true_ns[2000:]
    assert np.ptp(err) < 400_000
    assert c.drift * 1e6 == pytest.approx(-120.0, abs=25.0)


def test_counter_wrap_is_unwrapped():
    start = WRAP - 3_000_000  # wraps 3 s in
    raw, arrival, true_ns = simulate(n=10_000, board_start_us=start, read_period_ns=1_000_000, seed=4)
    assert raw.min() < 1_000_000 < WRAP - 1_000_000 < raw.max()
    c = BoardClock()
    out = run(c, raw, arrival)
    assert c.resets == 0
    assert np.all(np.diff(out) > 0)
    i = int(np.argmax(raw < 1_000_000))  # first sample after the wrap
    around = np.diff(out[i - 50:i + 50])
    assert np.all(np.abs(around - 1_000_000) < 5_000)


def test_board_reboot_restarts_estimate_and_stays_monotonic():
    # (USB full-speed frames: the host reads every 1 ms)
    raw1, arr1, true1 = simulate(n=5000, board_start_us=900_000_000, read_period_ns=1_000_000, seed=5)
    # reboot: 0.8 s of silence, the counter restarts near zero
    raw2, arr2, true2 = simulate(n=5000, board_start_us=200_000, host_start_ns=int(true1[-1]) + 800_000_000,
                                 read_period_ns=1_000_000, seed=6)
    c = BoardClock()
    out = run(c, np.concatenate([raw1, raw2]), np.concatenate([arr1, arr2]))
    assert c.resets == 1
    assert np.all(np.diff(out) > 0)
    # Until the envelope has seen a full beat of sample vs read phase (1 ms / 80 ppm = 12.5 s), the
    # offset is known to within one read period: stamp - sampling time in [min delay, + 1 ms + margin]
    err2 = out[5000:] - true2
    assert np.all((err2 > 1_400_000) & (err2 < 2_800_000))
    assert np.std(np.diff(out[5000 + 1000:])) < 10_000


def test_reboot_that_looks_like_a_small_forward_step_is_detected():
    # counter near the wrap, then the board reboots: modular delta is small and forward,
    # but 2 s of host time passed: inconsistent, so the estimate restarts
    raw1, arr1, true1 = simulate(n=2000, board_start_us=WRAP - 2_001_000, read_period_ns=1_000_000, seed=7)
    raw2, arr2, true2 = simulate(n=2000, board_start_us=0, host_start_ns=int(true1[-1]) + 2_000_000_000,
                                 read_period_ns=1_000_000, seed=8)
    c = BoardClock()
    out = run(c, np.concatenate([raw1, raw2]), np.concatenate([arr1, arr2]))
    assert c.resets == 1
    assert np.all(np.diff(out) > 0)
    err2 = out[2000:] - true2
    assert np.all((err2 > 1_400_000) & (err2 < 2_800_000))


def test_mixed_sensors_out_of_order_share_the_clock():
    raw, arrival, true_ns = simulate(n=6000, read_period_ns=1_000_000, seed=9)
    c = BoardClock()
    imu, mag, mag_true = [], [], []
    for i, (b, a) in enumerate(zip(raw, arrival, strict=True)):
        imu.append(c.stamp(int(b), int(a), stream=0x10))
        if i % 10 == 5:
            # a magnetometer sample taken 3 ms before this IMU sample, sent after it
            mag.append(c.stamp((int(b) - 3000) % WRAP, int(a) + 50_000, stream=0x11))
            mag_true.append(true_ns[i] - 3_000_000)
    imu, mag = np.array(imu), np.array(mag)
    assert c.resets == 0
    assert np.all(np.diff(imu) > 0) and np.all(np.diff(mag) > 0)
    assert np.std(np.diff(imu[1000:])) < 2_000
    # the older sample is stamped at its own sampling time (same offset as the IMU), not bumped
    err_mag = mag[200:] - np.array(mag_true[200:])
    err_imu = imu[2005::10][:len(err_mag)] - true_ns[2005::10][:len(err_mag)]
    assert np.all(np.abs(err_mag - err_imu) < 50_000)


def test_bad_wrap_bits():
    with pytest.raises(ValueError, match='wrap_bits'):
        BoardClock(wrap_bits=4)


def test_sim_board_clock_is_the_identity_unwrapped_and_monotonic_per_stream():
    from airpulse_bridge.link.board_clock import SimBoardClock

    clock = SimBoardClock()
    us = np.arange(0, 3 * WRAP // 2, 10_000_000, dtype=np.int64)[:500] + 10_000
    out = [clock.stamp(int(u) % WRAP, arrival_ns=12345) for u in us]
    assert out[0] == 10_000_000                      # the board time itself, not the arrival
    assert out == [int(u) * 1000 for u in us]         # unwrapped across the u32 wrap
    clock = SimBoardClock()
    assert clock.stamp(7, stream=0) == 7000
    assert clock.stamp(5, stream=1) == 5000           # an older sample of another stream: as stamped
    assert clock.stamp(5, stream=1) == 5001           # a repeated stamp never goes backwards


def test_sim_clock_gate_holds_a_sample_until_the_clock_covers_it():
    """SimClockGate: a sample stamped ahead of the clock waits for the clock update that covers it;
    one the clock covers (within the microsecond tolerance) passes at once; a clock that never
    comes lets it through after the timeout, counted."""
    import threading

    clock = {'ns': 1_000_000_000}
    gate = SimClockGate(lambda: clock['ns'], timeout_s=5.0)
    assert gate.wait(1_000_000_500) and gate.waits == 0          # within the tolerance of 1 us
    passed = threading.Event()
    waiter = threading.Thread(target=lambda: gate.wait(1_010_000_000) and passed.set())
    waiter.start()
    assert not passed.wait(0.2)                                   # still held: the clock is behind
    clock['ns'] = 1_005_000_000
    gate.notify()
    assert not passed.wait(0.2)                                   # not yet covered
    clock['ns'] = 1_010_000_000
    gate.notify()
    assert passed.wait(5.0)
    waiter.join(5.0)
    assert (gate.waits, gate.timeouts) == (1, 0)
    short = SimClockGate(lambda: 0, timeout_s=0.05)
    assert not short.wait(10_000_000) and (short.waits, short.timeouts) == (1, 1)
