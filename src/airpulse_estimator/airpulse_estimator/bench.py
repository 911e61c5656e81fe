"""``airpulse bench estimator``: cost and accuracy of the estimator vs imufusion and ahrs.

Issue 3's benchmark. On the same synthetic flight (a known rotation sequence
with wingbeat-like body pitch at 3.25 Hz, flapping specific force, sensor
noise and gyro bias; :func:`synthetic_flight`) it prints, side by side:

* per-sample cost of our :class:`~airpulse_estimator.madgwick.Madgwick`
  6-axis update, of the full per-sample loop
  :class:`~airpulse_estimator.madgwick.AttitudeEstimator` (input policy,
  Madgwick, Euler angles and the pitch+roll wingbeat RLS), of ``imufusion``
  (C, x-io's Fusion) and of ``ahrs`` (Python/numpy Madgwick);
* their tilt (roll/pitch) error against truth at equal gain beta, and for
  the RLS its slow-pitch error against the true slow pitch.

Targets: our Madgwick within 2.5x imufusion's cost, Madgwick+RLS
<= 5 us per sample, accuracy no worse than ahrs at equal gain. imufusion is a
different algorithm (a complementary filter whose "gain" is not Madgwick's
beta) and is shown both at gain = beta and at its default 0.5.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from airpulse_estimator.madgwick import AttitudeEstimator, Madgwick

G0 = 9.80665


def synthetic_flight(seconds: float = 30.0, rate_hz: float = 100.0, seed: int = 1,
                     wingbeat_hz: float = 3.25, pitch_amplitude: float = math.radians(25.0),
                     gyro_bias=(0.02, -0.015, 0.01), gyro_noise: float = 0.01,
                     accel_noise: float = 0.05, flap_accel: float = 0.5 * G0) -> dict:
    """A flight with known truth: ZYX Euler angles, body rates, IMU samples.

    Body pitch: a slow part stepping between -34 and -6 deg every 5 s
    (smoothed with a 0.3 s time constant, like Target_pitch of the paper's
    Fig. 5F flight) plus a wingbeat harmonic of ``pitch_amplitude`` at
    ``wingbeat_hz``; roll: a small wingbeat harmonic plus a slow sway; yaw: a
    slow turn. Gyro = exact body rates + bias + white noise (rad/s);
    accelerometer = gravity in the body frame + a flapping specific force
    along body z at twice the wingbeat (``flap_accel``) + white noise (m/s^2).
    Returns numpy arrays ``t, gyro (N,3), accel (N,3), q_true (N,4 w,x,y,z),
    roll, pitch, yaw, pitch_slow, roll_slow``.
    """
    rng = np.random.default_rng(seed)
    n = int(round(seconds * rate_hz))
    t = np.arange(n) / rate_hz
    w = 2.0 * math.pi * wingbeat_hz
    # slow pitch: steps every 5 s between -34 and -6 deg through a first-order lag (analytic)
    targets = np.radians(np.where((t // 5.0) % 2 == 0, -34.0, -6.0))
    tau = 0.3
    slow = np.empty(n)
    slow_rate = np.empty(n)
    x = targets[0]
    dt = 1.0 / rate_hz
    a = math.exp(-dt / tau)
    for i in range(n):
        x = targets[i] + (x - targets[i]) * a
        slow[i] = x
        slow_rate[i] = (targets[i] - x) / tau
    pitch = slow + pitch_amplitude * np.sin(w * t + 0.3)
    pitch_rate = slow_rate + pitch_amplitude * w * np.cos(w * t + 0.3)
    roll_slow = 0.1 * np.sin(0.4 * t)
    roll = roll_slow + math.radians(4.0) * np.sin(w * t + 1.0)
    roll_rate = 0.04 * np.cos(0.4 * t) + math.radians(4.0) * w * np.cos(w * t + 1.0)
    yaw = 0.2 * t + 0.05 * np.sin(w * t)
    yaw_rate = 0.2 + 0.05 * w * np.cos(w * t)
    sphi, cphi = np.sin(roll), np.cos(roll)
    sth, cth = np.sin(pitch), np.cos(pitch)
    # ZYX Euler rates -> body rates
    p = roll_rate - yaw_rate * sth
    q = pitch_rate * cphi + yaw_rate * sphi * cth
    r = -pitch_rate * sphi + yaw_rate * cphi * cth
    gyro = np.column_stack((p, q, r)) + np.asarray(gyro_bias) + rng.normal(0.0, gyro_noise, (n, 3))
    # gravity reaction in the body frame: R^T (0, 0, g)
    grav = G0 * np.column_stack((-sth, sphi * cth, cphi * cth))
    flap = np.zeros((n, 3))
    flap[:, 2] = flap_accel * np.sin(2.0 * w * t)
    accel = grav + flap + rng.normal(0.0, accel_noise, (n, 3))
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    q_true = np.column_stack((cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                              cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy))
    return {'t': t, 'gyro': gyro, 'accel': accel, 'q_true': q_true, 'roll': roll, 'pitch': pitch,
            'yaw': yaw, 'pitch_slow': slow, 'roll_slow': roll_slow, 'rate_hz': rate_hz}


def tilt_error_rad(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Angle (rad) between estimated and true world-up in the body frame (yaw-free error)."""
    def up(q):
        w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        return np.column_stack((2 * (x * z - w * y), 2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
    dot = np.clip(np.sum(up(q_est) * up(q_true), axis=1), -1.0, 1.0)
    return np.arccos(dot)


CHUNK = 200
"""Samples per timed chunk: short enough that a preemption on the shared machine spoils one chunk
only (the best of the rounds is kept per chunk), long enough to amortise the timer."""


def run(seconds: float = 30.0, gain: float = 0.1, repeat: int = 7, seed: int = 1) -> list[dict]:
    """Run every implementation over the same samples; one result dict per row.

    Timing: ``repeat`` rounds; in each, every implementation runs the whole
    flight in turn (interleaved, so load changes hit all alike), timed per
    chunk of :data:`CHUNK` samples. The cost per sample is the sum over chunks
    of each chunk's best round, divided by the samples. Every timed loop reads
    the orientation after each update, as a consumer would. Accuracy comes
    from the same runs.
    """
    import imufusion
    from ahrs.filters import Madgwick as AhrsMadgwick

    fl = synthetic_flight(seconds=seconds, seed=seed)
    t = fl['t']
    n = len(t)
    dt = 1.0 / fl['rate_hz']
    gyro_t = [tuple(r) for r in fl['gyro'].tolist()]
    accel_t = [tuple(r) for r in fl['accel'].tolist()]
    gyro_deg = [tuple(r) for r in np.degrees(fl['gyro']).tolist()]
    accel_g = [tuple(r) for r in (fl['accel'] / G0).tolist()]
    gyro_np = list(fl['gyro'])
    accel_np = list(fl['accel'])
    t_l = t.tolist()
    q0 = tuple(fl['q_true'][0])
    skip = int(1.0 * fl['rate_hz'])  # errors after the first second

    # each factory returns step(i0, i1, out, slow) running samples i0..i1-1 on a fresh filter
    def ours():
        f = Madgwick(gain=gain, orientation=q0)
        upd = f.update_imu

        def step(i0, i1, out, slow):
            for i in range(i0, i1):
                upd(gyro_t[i], accel_t[i], dt)
                out[i] = f.orientation
        return step

    def ours_rls():
        est = AttitudeEstimator(gain=gain)
        est.filter.orientation = q0
        upd = est.update

        def step(i0, i1, out, slow):
            for i in range(i0, i1):
                upd(t_l[i], gyro_t[i], accel_t[i])
                out[i] = est.q
                slow[i] = est.pitch_slow
        return step

    def fusion_at(fusion_gain):
        def make():
            ahrs = imufusion.Ahrs()
            s = imufusion.AhrsSettings()
            s.convention = imufusion.CONVENTION_NWU
            s.gain = fusion_gain
            s.gyroscope_range = 2000.0
            s.acceleration_rejection = 0.0
            s.magnetic_rejection = 0.0
            s.sample_rate = int(fl['rate_hz'])
            ahrs.set_settings(s)
            ahrs.set_sample_period(dt)
            ahrs.set_quaternion(np.asarray(q0))
            ahrs.skip_startup()
            upd = ahrs.update_no_magnetometer
            getq = ahrs.get_quaternion

            def step(i0, i1, out, slow):
                for i in range(i0, i1):
                    upd(gyro_deg[i], accel_g[i])
                    out[i] = getq()
            return step
        return make

    def ahrs_ref():
        f = AhrsMadgwick(gain=gain, frequency=fl['rate_hz'])
        state = [np.asarray(q0)]

        def step(i0, i1, out, slow):
            q = state[0]
            for i in range(i0, i1):
                q = f.updateIMU(q, gyro_np[i], accel_np[i], dt=dt)
                out[i] = q
            state[0] = q
        return step

    impls = [
        ('ours Madgwick (update_imu)', ours, repeat),
        ('ours Madgwick+RLS (AttitudeEstimator)', ours_rls, repeat),
        (f'imufusion gain={gain:g}', fusion_at(gain), repeat),
        ('imufusion gain=0.5 (its default)', fusion_at(0.5), repeat),
        ('ahrs Madgwick (numpy)', ahrs_ref, 2),  # ~40 us/sample: two rounds suffice
    ]
    chunks = [(i, min(i + CHUNK, n)) for i in range(0, n, CHUNK)]
    best = {name: [math.inf] * len(chunks) for name, _, _ in impls}
    results = {name: ([None] * n, [math.nan] * n) for name, _, _ in impls}
    failed = {}
    clock = time.perf_counter_ns
    for r in range(max(1, repeat)):
        for name, make, rounds in impls:
            if name in failed or r >= rounds:
                continue
            out, slow = results[name]
            try:
                step = make()
                b = best[name]
                for k, (i0, i1) in enumerate(chunks):
                    t0 = clock()
                    step(i0, i1, out, slow)
                    b[k] = min(b[k], clock() - t0)
            except Exception as exc:  # an API change in a reference library must not hide the others
                failed[name] = str(exc)
    rows = []
    for name, _, _ in impls:
        if name in failed:
            rows.append({'name': name, 'error': failed[name]})
            continue
        out, slow = results[name]
        err = np.degrees(tilt_error_rad(np.asarray(out, dtype=float), fl['q_true']))[skip:]
        row = {'name': name, 'us': sum(best[name]) / n / 1000.0,
               'tilt_rms_deg': float(np.sqrt(np.mean(err ** 2))), 'tilt_max_deg': float(err.max())}
        if 'RLS' in name:
            slow_err = np.degrees(np.asarray(slow) - fl['pitch_slow'])[skip:]
            row['slow_rms_deg'] = float(np.sqrt(np.mean(slow_err ** 2)))
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='airpulse bench estimator', description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=30.0, help='synthetic flight length (s, 100 Hz)')
    ap.add_argument('--gain', type=float, default=0.1, help='Madgwick beta for every filter')
    ap.add_argument('--repeat', type=int, default=7,
                    help='interleaved timing rounds (best per chunk is kept)')
    ap.add_argument('--seed', type=int, default=1)
    args = ap.parse_args(argv)
    rows = run(args.seconds, args.gain, args.repeat, args.seed)
    print(f'synthetic flight {args.seconds:g} s at 100 Hz, wingbeat 3.25 Hz +-25 deg pitch, flapping '
          f'specific force, gyro bias and noise; gain beta = {args.gain:g}; errors after the first second')
    print(f'{"implementation":<42} {"us/sample":>10} {"tilt RMS":>9} {"tilt max":>9} {"slow pitch":>11}')
    by = {}
    for r in rows:
        if 'error' in r:
            print(f'{r["name"]:<42} failed: {r["error"]}')
            continue
        by[r['name'].split(' ')[0] + (' rls' if 'RLS' in r['name'] else '')
           + (' d' if 'default' in r['name'] else '')] = r
        slow = f'{r["slow_rms_deg"]:.2f} deg' if 'slow_rms_deg' in r else ''
        print(f'{r["name"]:<42} {r["us"]:>10.2f} {r["tilt_rms_deg"]:>7.2f} d {r["tilt_max_deg"]:>7.2f} d '
              f'{slow:>11}')
    ours, rls, ahrs_r = by.get('ours'), by.get('ours rls'), by.get('ahrs')
    fusions = [r for k, r in by.items() if k.startswith('imufusion')]
    fusion = min(fusions, key=lambda r: r['us']) if fusions else None  # the faster imufusion timing
    print('\ntargets:')
    status = 0
    if ours and fusion:
        ratio = ours['us'] / fusion['us']
        ok = ratio <= 2.5
        status |= not ok
        print(f'  ours Madgwick / imufusion cost = {ratio:.2f}x (target <= 2.5x)  {"PASS" if ok else "MISS"}')
    if rls:
        ok = rls['us'] <= 5.0
        status |= not ok
        print(f'  Madgwick+RLS = {rls["us"]:.2f} us/sample (target <= 5 us)  {"PASS" if ok else "MISS"}')
    if ours and ahrs_r:
        ok = ours['tilt_rms_deg'] <= ahrs_r['tilt_rms_deg'] * 1.001 + 1e-6
        status |= not ok
        print(f'  tilt RMS ours {ours["tilt_rms_deg"]:.3f} deg vs ahrs {ahrs_r["tilt_rms_deg"]:.3f} deg '
              f'at equal gain (target: no worse)  {"PASS" if ok else "MISS"}')
    print('  (timings on a shared machine; the exit status does not depend on them)' if status else '')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
