"""Simulated sensors of the AirPulse flight board (ROS-free).

Board hardware from the paper (Methods "Fabrication of robot components"):
ICM-42688-P IMU (+-16 g, +-2000 deg/s), BMM350 magnetometer (+-2000 uT,
up to 400 Hz), BMP390L barometer (+-3 Pa, up to 200 Hz), INA219 current
monitors on the two servo rails, an 8.2 V boost rail for the servos.
Outputs are in the units of the wire protocol (docs/protocol.md): m/s^2,
rad/s, tesla, Pa, V, A; body frame FLU.

Modelling choices (ASSUMED where the paper gives no number):

- IMU: the plant's specific force and body rate are averaged over each
  output sample period (a boxcar decimation filter, as the sensor's own
  decimation does), then bias + white noise, quantisation to the 16-bit
  full scale and saturation at +-16 g / +-2000 deg/s. Noise: 0.03 m/s^2 and
  0.003 rad/s per sample (a few times the ICM-42688-P datasheet density at
  these bandwidths, to stand for airframe vibration); turn-on bias drawn
  per seed, accelerometer up to 0.1 m/s^2, gyro up to 0.01 rad/s, plus a gyro
  bias random walk 1e-4 rad/s/sqrt(s). Sample rate 100 Hz default, 1..1000 Hz.
- Magnetometer: a constant world field (ENU) of 22 uT north and 42 uT down
  (mid-latitude), rotated into the body, plus a hard-iron offset
  (0.5, -0.3, 0.8) uT and 0.1 uT noise, saturating at +-2000 uT.
- Barometer: ISA pressure at the IMU's altitude (p0 = 101325 Pa at z = 0),
  1 Pa noise (paper: +-3 Pa) plus a slow drift; 25 deg C.
- Power: per servo, I = I_idle + P_mech / (eta V), P_mech the plant's
  mechanical shaft power (|torque x rate| of the wing inertia and the
  aerodynamic hinge moment, averaged over the sample period), plus 5 mA
  noise; the rail V = 8.2 V - R_out I_total. I_idle = 0.15 A and
  eta = 0.105 (ASSUMED) put the nominal rhythm (3.25 Hz, zeta 45 deg) at
  ~6 W, the paper's measured 5.87-6.04 W mean; a parked wing draws I_idle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from airpulse_bridge.link.protocol import (  # the sensor ranges of docs/protocol.md
    ACCEL_RANGE,  # m/s^2
    CURRENT_RANGE,  # A
    GYRO_RANGE,  # rad/s
    MAG_RANGE,  # T
)

G0 = 9.81


def _rot_T(q, v):
    """R(q)^T v for a body->world quaternion (w, x, y, z): world vector into body."""
    w, x, y, z = q
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return (r00 * v[0] + r10 * v[1] + r20 * v[2],
            r01 * v[0] + r11 * v[1] + r21 * v[2],
            r02 * v[0] + r12 * v[1] + r22 * v[2])


@dataclass
class ImuSample:
    t: float
    accel: tuple[float, float, float]   # m/s^2, body FLU
    gyro: tuple[float, float, float]    # rad/s
    temperature: float


class Imu:
    """ICM-42688-P-like IMU at ``rate_hz`` fed by the plant's every step."""

    def __init__(self, rate_hz: float = 100.0, accel_noise: float = 0.03, gyro_noise: float = 0.003,
                 accel_bias_max: float = 0.1, gyro_bias_max: float = 0.01,
                 gyro_bias_walk: float = 1e-4, seed: int | None = 0):
        if not (1.0 <= rate_hz <= 1000.0):
            raise ValueError(f'imu rate_hz = {rate_hz!r} out of range [1, 1000]')
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.rng = np.random.default_rng(seed)
        self.accel_noise = accel_noise
        self.gyro_noise = gyro_noise
        self.gyro_bias_walk = gyro_bias_walk
        self.accel_bias = self.rng.uniform(-accel_bias_max, accel_bias_max, 3)
        self.gyro_bias = self.rng.uniform(-gyro_bias_max, gyro_bias_max, 3)
        self._acc = [0.0, 0.0, 0.0]
        self._gyr = [0.0, 0.0, 0.0]
        self._n = 0
        self._next = self.period
        self.saturated = 0      # samples with any saturated axis

    def accumulate(self, specific_force, omega) -> None:
        a, g = self._acc, self._gyr
        a[0] += specific_force[0]
        a[1] += specific_force[1]
        a[2] += specific_force[2]
        g[0] += omega[0]
        g[1] += omega[1]
        g[2] += omega[2]
        self._n += 1

    def due(self, t: float) -> bool:
        return t >= self._next - 1e-9

    def sample(self, t: float) -> ImuSample:
        """The sample at board time ``t`` from what was accumulated since the last one."""
        n = max(1, self._n)
        self.gyro_bias += self.rng.normal(0.0, self.gyro_bias_walk * math.sqrt(self.period), 3)
        na = self.rng.normal(0.0, self.accel_noise, 3)
        ng = self.rng.normal(0.0, self.gyro_noise, 3)
        acc = [self._acc[k] / n + self.accel_bias[k] + na[k] for k in range(3)]
        gyr = [self._gyr[k] / n + self.gyro_bias[k] + ng[k] for k in range(3)]
        sat = False
        qa = ACCEL_RANGE / 32768.0
        qg = GYRO_RANGE / 32768.0
        for k in range(3):
            if abs(acc[k]) > ACCEL_RANGE:
                sat = True
            if abs(gyr[k]) > GYRO_RANGE:
                sat = True
            acc[k] = max(-ACCEL_RANGE, min(ACCEL_RANGE, round(acc[k] / qa) * qa))
            gyr[k] = max(-GYRO_RANGE, min(GYRO_RANGE, round(gyr[k] / qg) * qg))
        self.saturated += int(sat)
        self._acc = [0.0, 0.0, 0.0]
        self._gyr = [0.0, 0.0, 0.0]
        self._n = 0
        while self._next <= t + 1e-9:
            self._next += self.period
        return ImuSample(t, (acc[0], acc[1], acc[2]), (gyr[0], gyr[1], gyr[2]), 25.0 + 0.5 * math.sin(t / 60))


class Magnetometer:
    """BMM350-like magnetometer: world field into the body, hard iron, noise [T]."""

    def __init__(self, rate_hz: float = 50.0, field_enu=(0.0, 22e-6, -42e-6),
                 hard_iron=(0.5e-6, -0.3e-6, 0.8e-6), noise: float = 0.1e-6, seed: int | None = 1):
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.field = tuple(field_enu)
        self.hard_iron = tuple(hard_iron)
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self._next = self.period

    def due(self, t: float) -> bool:
        return t >= self._next - 1e-9

    def sample(self, t: float, quaternion) -> tuple[float, float, float]:
        b = _rot_T(quaternion, self.field)
        nz = self.rng.normal(0.0, self.noise, 3)
        while self._next <= t + 1e-9:
            self._next += self.period
        return tuple(max(-MAG_RANGE, min(MAG_RANGE, b[k] + self.hard_iron[k] + nz[k]))
                     for k in range(3))


def isa_pressure(altitude_m: float, p0: float = 101325.0) -> float:
    """International Standard Atmosphere pressure [Pa] at ``altitude_m`` above the p0 level."""
    return p0 * (1.0 - 2.25577e-5 * altitude_m) ** 5.25588


class Barometer:
    """BMP390L-like barometer: ISA pressure at the IMU altitude, noise and drift [Pa]."""

    def __init__(self, rate_hz: float = 50.0, noise: float = 1.0, drift: float = 0.05,
                 p0: float = 101325.0, seed: int | None = 2):
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.noise = noise
        self.drift = drift
        self.p0 = p0
        self.rng = np.random.default_rng(seed)
        self.offset = 0.0
        self._next = self.period

    def due(self, t: float) -> bool:
        return t >= self._next - 1e-9

    def sample(self, t: float, altitude_m: float) -> tuple[float, float]:
        self.offset += self.rng.normal(0.0, self.drift * math.sqrt(self.period))
        while self._next <= t + 1e-9:
            self._next += self.period
        return isa_pressure(altitude_m, self.p0) + self.offset + self.rng.normal(0.0, self.noise), 25.0


class PowerModel:
    """INA219-like servo currents and the 8.2 V servo rail from the plant's shaft work."""

    def __init__(self, rate_hz: float = 20.0, rail_voltage: float = 8.2, output_resistance: float = 0.05,
                 idle_current: float = 0.15, efficiency: float = 0.105, noise: float = 0.005,
                 seed: int | None = 3):
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.rail_voltage = rail_voltage
        self.output_resistance = output_resistance
        self.idle_current = idle_current
        self.efficiency = efficiency
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self._next = self.period
        self._last_work: tuple[float, ...] | None = None
        self._last_t = 0.0

    def due(self, t: float) -> bool:
        return t >= self._next - 1e-9

    def currents_from_power(self, mech_power) -> tuple[float, float]:
        v = self.rail_voltage
        return tuple(self.idle_current + max(0.0, pw) / (self.efficiency * v) for pw in mech_power)

    def sample(self, t: float, servo_work) -> tuple[float, tuple[float, float]]:
        """(bus_voltage [V], (left, right) current [A]) over the period since the last sample."""
        work = tuple(servo_work)
        dt = t - self._last_t
        if self._last_work is None or dt <= 0.0:
            mech = (0.0, 0.0)
        else:
            mech = tuple((work[k] - self._last_work[k]) / dt for k in range(2))
        self._last_work = work
        self._last_t = t
        while self._next <= t + 1e-9:
            self._next += self.period
        cur: tuple[float, ...] = self.currents_from_power(mech)
        cur = tuple(min(CURRENT_RANGE, max(0.0, c + self.rng.normal(0.0, self.noise))) for c in cur)
        v = self.rail_voltage - self.output_resistance * (cur[0] + cur[1]) + self.rng.normal(0.0, 0.005)
        return v, (cur[0], cur[1])

    def mean_power_of(self, plant, window: float | None = None) -> float:
        """Mean electrical servo power [W] of ``plant`` since its start (noise-free)."""
        if plant.t <= 0.0:
            return self.rail_voltage * 2 * self.idle_current
        mech = [w / plant.t for w in plant.servo_work]
        cur = self.currents_from_power(mech)
        v = self.rail_voltage - self.output_resistance * sum(cur)
        return v * sum(cur)
