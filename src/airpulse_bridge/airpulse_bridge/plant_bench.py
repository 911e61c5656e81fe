"""``airpulse bench plant``: the sim_board plant's speed against real time.

Simulates a 20 s open-loop flight at the nominal rhythm (3.25 Hz, zeta 45 deg,
servo commands at 100 Hz, plant step 2 ms, the default) and prints the speed factor
(simulated seconds per wall-clock second) next to the target (>= 50x, issue 7),
together with the flight's accelerometer and pitch statistics next to the
paper's (Results "Demonstration of undulatory free flight").
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from airpulse_bridge.plant import (
    NOMINAL_AMPLITUDE_RAD,
    NOMINAL_FREQUENCY_HZ,
    Plant,
    PlantParams,
    star_phase_command,
)

TARGET_SPEED = 50.0


def run(duration: float, dt: float) -> dict:
    plant = Plant(PlantParams(dt=dt))
    cmd = star_phase_command(NOMINAL_AMPLITUDE_RAD, 0.0, 0.0, NOMINAL_FREQUENCY_HZ)
    cal = plant.calibration
    per_cmd = max(1, int(round(0.01 / dt)))
    n = int(round(duration * 100))
    pitch = np.empty(n)
    acc = np.empty((n, 3))
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(n):
        y = cmd(k * 0.01)
        plant.set_servo_pulses(cal.angle_to_pulse(y, 0), cal.angle_to_pulse(y, 1))
        plant.step(per_cmd)
        pitch[k] = plant.pitch
        acc[k] = plant.specific_force
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    half = n // 4
    cyc = int(round(100 / NOMINAL_FREQUENCY_HZ))
    p = np.degrees(pitch[half:])
    pp = np.median([np.ptp(p[i:i + cyc]) for i in range(0, len(p) - cyc, cyc)])
    mag = np.linalg.norm(acc[half:], axis=1) / 9.81
    return {'wall': wall, 'speed': duration / wall, 'cpu_speed': duration / max(cpu, 1e-9),
            'pp': pp, 'pitch_mean': p.mean(),
            'acc_mean': mag.mean(), 'acc_std': mag.std(), 'acc_max': mag.max(),
            'power': plant.servo_power_estimate()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='airpulse bench plant', description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=20.0, help='simulated flight [s] (20)')
    ap.add_argument('--dt', type=float, default=PlantParams.dt, help=f'plant step [s] ({PlantParams.dt})')
    args = ap.parse_args(argv)
    r = run(args.duration, args.dt)
    rows = [
        ('speed factor vs real time (wall clock)', f"{r['speed']:.1f}x", f'>= {TARGET_SPEED:.0f}x'),
        ('speed factor (process CPU time)', f"{r['cpu_speed']:.1f}x", f'>= {TARGET_SPEED:.0f}x'),
        (f'wall time for {args.duration:.0f} s flight', f"{r['wall']:.3f} s",
         f'<= {args.duration / TARGET_SPEED:.3f} s'),
        ('body pitch p-p per wingbeat', f"{r['pp']:.1f} deg", '40-80 deg (paper: ~70)'),
        ('mean body pitch (open loop trim)', f"{r['pitch_mean']:.1f} deg", 'flights -34..-6 deg'),
        ('|accelerometer| mean +- std', f"{r['acc_mean']:.2f} +- {r['acc_std']:.2f} g", '1.594 +- 0.816 g'),
        ('|accelerometer| peak', f"{r['acc_max']:.2f} g", '5.475 g'),
        ('servo power (mean)', f"{r['power']:.2f} W", '5.87-6.04 W'),
    ]
    w0 = max(len(a) for a, _, _ in rows)
    w1 = max(len(b) for _, b, _ in rows)
    print(f"{'quantity':<{w0}}  {'plant':>{w1}}  reference")
    for a, b, c in rows:
        print(f'{a:<{w0}}  {b:>{w1}}  {c}')
    ok = r['speed'] >= TARGET_SPEED
    print(f"\nspeed target {'met' if ok else 'NOT met'} ({math.floor(r['speed'])}x vs {TARGET_SPEED:.0f}x)")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
