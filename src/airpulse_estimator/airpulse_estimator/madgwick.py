"""Madgwick gradient-descent attitude filter, 6-axis (IMU) and 9-axis (MARG).

Paper appendix "State estimation and PID tuning": the board runs the
quaternion Madgwick filter (Madgwick 2011, "An efficient orientation filter
for inertial and inertial/magnetic sensor arrays") at 100 Hz, 6-axis indoors
with the yaw initialised to zero at start-up.

Per sample (Madgwick 2011, Sec. 3-4; numbers are the report's equations):

* gyro rate of change ``qdot_w = 1/2 q (x) [0, w]`` (eq. 11-12);
* gradient step on the objective ``f(q) = R(q)^T r - s`` for the reference
  gravity ``r = e_z`` (accelerometer ``s = a/|a|``, eq. 25) and, for MARG,
  the earth field ``b`` (magnetometer, eq. 29-31), ``grad = J^T f`` (eq. 20),
  normalised (eq. 44);
* gyro bias drift compensation (eq. 47-48): ``w_eps = 2 q* (x) grad_hat``,
  ``w_b += zeta w_eps dt``, ``w_c = w - w_b``;
* fusion ``qdot = qdot_w - beta grad_hat`` (eq. 43), integrated over dt and
  renormalised.

``q = (w, x, y, z)`` rotates body-frame vectors into the world frame (as in
``sensor_msgs/Imu`` and ``imu_filter_madgwick``); the body frame is FLU and
the world frame ENU by default (``world_frame='enu'``; ``'nwu'`` and
``'ned'`` as in ``imu_filter_madgwick``: the MARG field reference points to
north along world +y for ENU, +x for NWU/NED; for NED the filter runs in NWU
and the published orientation is turned by 180 deg about north).

Written with ``math`` scalars: at one call per IMU sample numpy's per-call
overhead would cost more than the arithmetic.
"""

from __future__ import annotations

import math

from airpulse_estimator.mounting import SensorToBody
from airpulse_estimator.rls import HarmonicRLS

WORLD_FRAMES = ('enu', 'nwu', 'ned')
_INF = math.inf
_ZERO3 = (0.0, 0.0, 0.0)
# Squared gradient norm below which the correction step is skipped: Madgwick normalises the
# gradient (eq. 44), so at the exact solution a rounding residual (|s| ~ 1e-16) would otherwise
# become a full beta*dt step in an arbitrary direction (a jitter of ~beta*dt on noise-free input).
_SN_MIN = 1e-24


def quat_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Z-Y-X Euler angles ``(roll, pitch, yaw)`` (rad) of a body->world quaternion.

    REP 103: pitch is the right-handed rotation about body y (left), so a
    positive pitch is nose DOWN; the asin argument is clamped so that a
    rounding excursion past +-1 cannot produce NaN.
    """
    sp = 2.0 * (w * y - x * z)
    if sp > 1.0:
        sp = 1.0
    elif sp < -1.0:
        sp = -1.0
    return (math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
            math.asin(sp),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Body->world quaternion ``(w, x, y, z)`` of Z-Y-X Euler angles (rad)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def quat_multiply(p, q) -> tuple[float, float, float, float]:
    """Hamilton product ``p (x) q`` of ``(w, x, y, z)`` quaternions."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


def quat_rotate(q, v) -> tuple[float, float, float]:
    """``R(q) v``: a body-frame vector expressed in the world frame."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1.0 - 2.0 * (y * y + z * z)) * vx + 2.0 * (x * y - w * z) * vy + 2.0 * (x * z + w * y) * vz,
            2.0 * (x * y + w * z) * vx + (1.0 - 2.0 * (x * x + z * z)) * vy + 2.0 * (y * z - w * x) * vz,
            2.0 * (x * z - w * y) * vx + 2.0 * (y * z + w * x) * vy + (1.0 - 2.0 * (x * x + y * y)) * vz)


# NED orientation = (180 deg about north) (x) NWU orientation
_NWU_TO_NED = (0.0, 1.0, 0.0, 0.0)


def orientation_from_vectors(accel, mag=None, world_frame: str = 'enu') -> tuple[float, float, float, float]:
    """Initial attitude from one accelerometer (and magnetometer) sample.

    Roll and pitch from the gravity direction (at rest the accelerometer reads
    +g along world up); yaw from the horizontal magnetic field (magnetic north
    along world +y for ENU, +x for NWU/NED) or 0 without a magnetometer (the
    paper's 6-axis board initialises yaw to zero after IMU start-up).
    Raises ValueError for a non-finite or zero-norm accelerometer.
    """
    ax, ay, az = (float(v) for v in accel)
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if not (math.isfinite(n) and n > 0.0):
        raise ValueError(f'orientation_from_vectors: accelerometer {tuple(accel)!r} is non-finite or zero')
    roll = math.atan2(ay, az)
    pitch = math.atan2(-ax, math.hypot(ay, az))
    yaw = 0.0
    if mag is not None:
        mx, my, mz = (float(v) for v in mag)
        if all(math.isfinite(v) for v in (mx, my, mz)) and (mx or my or mz):
            # de-rotate roll and pitch, then the horizontal field's heading (north along world x)
            q_rp = euler_to_quat(roll, pitch, 0.0)
            hx, hy, _ = quat_rotate(q_rp, (mx, my, mz))
            if hx or hy:
                yaw = -math.atan2(hy, hx)  # NWU: the body yaw that puts the field along +x
                if world_frame == 'enu':
                    yaw += 0.5 * math.pi   # ENU: north along +y
    q = euler_to_quat(roll, pitch, yaw)
    if world_frame == 'ned':
        q = quat_multiply(_NWU_TO_NED, q)
    return q


class Madgwick:
    """Madgwick 2011 gradient-descent quaternion filter (paper appendix "State estimation").

    ``gain`` is beta (rad/s) of eq. 43; ``zeta`` (rad/s^2 scale) the gyro
    bias drift gain of eq. 48 (0 disables it); ``orientation`` the initial
    ``(w, x, y, z)``, or None to initialise from the first accelerometer
    (and magnetometer) sample with :func:`orientation_from_vectors`.
    Units: gyro rad/s, accel any (normalised), mag any (normalised), dt s.
    """

    __slots__ = ('gain', 'zeta', 'world_frame', '_q', '_ned',
                 '_b', 'initialized', '_north_y')

    def __init__(self, gain: float = 0.1, zeta: float = 0.0, orientation=None, world_frame: str = 'enu'):
        if not (math.isfinite(gain) and gain >= 0.0):
            raise ValueError(f'Madgwick: gain must be finite and >= 0, got {gain!r}')
        if not (math.isfinite(zeta) and zeta >= 0.0):
            raise ValueError(f'Madgwick: zeta must be finite and >= 0, got {zeta!r}')
        if world_frame not in WORLD_FRAMES:
            raise ValueError(f'Madgwick: world_frame must be one of {WORLD_FRAMES}, got {world_frame!r}')
        self.gain = float(gain)
        self.zeta = float(zeta)
        self.world_frame = world_frame
        self._north_y = world_frame == 'enu'
        self._ned = world_frame == 'ned'
        self._b = _ZERO3
        self._q = (1.0, 0.0, 0.0, 0.0)
        self.initialized = False
        if orientation is not None:
            self.orientation = orientation

    # ------------------------------------------------------------------ state
    @property
    def orientation(self) -> tuple[float, float, float, float]:
        """Body->world quaternion ``(w, x, y, z)`` in the configured world frame."""
        if self._ned:
            return quat_multiply(_NWU_TO_NED, self._q)
        return self._q

    @orientation.setter
    def orientation(self, q) -> None:
        w, x, y, z = (float(v) for v in q)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if not (math.isfinite(n) and n > 0.0):
            raise ValueError(f'Madgwick: orientation {tuple(q)!r} is not a finite non-zero quaternion')
        w, x, y, z = w / n, x / n, y / n, z / n
        if self.world_frame == 'ned':  # internal state is NWU; the NED<->NWU turn is its own inverse
            w, x, y, z = quat_multiply(_NWU_TO_NED, (w, x, y, z))
        self._q = (w, x, y, z)
        self.initialized = True

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        """Estimated gyro bias (rad/s), body frame (eq. 48; zero when zeta = 0)."""
        return self._b

    def euler(self) -> tuple[float, float, float]:
        """``(roll, pitch, yaw)`` (rad, Z-Y-X, REP 103) of :attr:`orientation`."""
        return quat_to_euler(*self.orientation)

    def reset(self, orientation=None) -> None:
        """Back to the initial state: bias zero, orientation given or taken from the next sample."""
        self._b = _ZERO3
        self._q = (1.0, 0.0, 0.0, 0.0)
        self.initialized = False
        if orientation is not None:
            self.orientation = orientation

    def _drift(self, q0, q1, q2, q3, s0, s1, s2, s3, dt) -> None:
        """Gyro bias drift compensation, Madgwick 2011 eq. 47-48: w_b += zeta (2 q* (x) s) dt."""
        zdt = 2.0 * self.zeta * dt
        bx, by, bz = self._b
        self._b = (bx + (q0 * s1 - q1 * s0 - q2 * s3 + q3 * s2) * zdt,
                   by + (q0 * s2 + q1 * s3 - q2 * s0 - q3 * s1) * zdt,
                   bz + (q0 * s3 - q1 * s2 + q2 * s1 - q3 * s0) * zdt)

    def _check(self, gx, gy, gz, dt) -> None:
        if not (math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz)):
            raise ValueError(f'Madgwick: non-finite gyro ({gx!r}, {gy!r}, {gz!r})')
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f'Madgwick: dt must be finite and >= 0, got {dt!r}')

    def _init_from(self, ax, ay, az, mag=None) -> bool:
        try:
            q = orientation_from_vectors((ax, ay, az), mag, 'nwu' if self.world_frame == 'ned' else
                                         self.world_frame)
        except ValueError:
            return False
        self._q = q
        self.initialized = True
        return True

    # ------------------------------------------------------------------ updates
    def update_imu(self, gyro_rad_s, accel, dt: float) -> bool:
        """6-axis update. Returns False (gyro-only step) if the accelerometer was unusable.

        A non-finite or zero-norm accelerometer sample skips the correction
        step (eq. 43 with beta = 0 for this sample). Gyro and dt must be finite
        (ValueError otherwise, state unchanged: the caller's input policy
        decides what to skip). Sequences of Python floats are fastest; numpy
        rows work but numpy scalar arithmetic is several times slower.
        """
        gx, gy, gz = gyro_rad_s
        ax, ay, az = accel
        if not 0.0 <= dt < _INF:
            self._check(gx, gy, gz, dt)
        q0, q1, q2, q3 = self._q
        n = ax * ax + ay * ay + az * az
        ok = 0.0 < n < _INF  # False for zero, inf and NaN
        if not self.initialized:
            self._check(gx, gy, gz, dt)
            if ok and self._init_from(ax, ay, az):
                return True
        if ok:
            r = n ** -0.5
            # objective f_g (eq. 25) and half the gradient J_g^T f_g (eq. 26, 34); the factor
            # does not matter since the step is normalised (eq. 44)
            f0 = 2.0 * (q1 * q3 - q0 * q2) - ax * r
            f1 = 2.0 * (q0 * q1 + q2 * q3) - ay * r
            f2 = 2.0 * (1.0 - 2.0 * (q1 * q1 + q2 * q2) - az * r)
            s0 = q1 * f1 - q2 * f0
            s1 = q3 * f0 + q0 * f1 - q1 * f2
            s2 = q3 * f1 - q0 * f0 - q2 * f2
            s3 = q1 * f0 + q2 * f1
            sn = s0 * s0 + s1 * s1 + s2 * s2 + s3 * s3
            if sn > _SN_MIN:
                sn = sn ** -0.5
                if self.zeta > 0.0:  # gyro bias drift, eq. 47-48 (normalised step)
                    self._drift(q0, q1, q2, q3, s0 * sn, s1 * sn, s2 * sn, s3 * sn, dt)
                k = self.gain * dt * sn
            else:
                k = 0.0
        else:
            s0 = s1 = s2 = s3 = k = 0.0
        # q += (1/2 q (x) [0, w - w_b] - beta s_hat) dt   (eq. 12, 43)
        h = 0.5 * dt
        b = self._b
        if b is not _ZERO3:
            gx = (gx - b[0]) * h
            gy = (gy - b[1]) * h
            gz = (gz - b[2]) * h
        else:
            gx *= h
            gy *= h
            gz *= h
        q0, q1, q2, q3 = (q0 - q1 * gx - q2 * gy - q3 * gz - k * s0,
                          q1 + q0 * gx + q2 * gz - q3 * gy - k * s1,
                          q2 + q0 * gy - q1 * gz + q3 * gx - k * s2,
                          q3 + q0 * gz + q1 * gy - q2 * gx - k * s3)
        n = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3
        if not (0.0 < n < _INF):
            self._check(gx, gy, gz, dt)  # raises on the cause; state unchanged
            return False
        n = n ** -0.5
        self._q = (q0 * n, q1 * n, q2 * n, q3 * n)
        return ok

    def update_marg(self, gyro_rad_s, accel, mag, dt: float) -> bool:
        """9-axis update. Returns False if the accelerometer was unusable (gyro-only step).

        An unusable (non-finite or zero) magnetometer falls back to the 6-axis
        update; an unusable accelerometer to the gyro-only step.
        """
        gx, gy, gz = gyro_rad_s
        ax, ay, az = accel
        mx, my, mz = mag
        nm = mx * mx + my * my + mz * mz
        na = ax * ax + ay * ay + az * az
        if not 0.0 <= dt < _INF:
            self._check(gx, gy, gz, dt)
        if not (0.0 < nm < _INF) or not (0.0 < na < _INF):
            # no usable field: the 6-axis update (which handles a bad accelerometer)
            return self.update_imu(gyro_rad_s, accel, dt)
        if not self.initialized:
            self._check(gx, gy, gz, dt)
            if self._init_from(ax, ay, az, (mx, my, mz)):
                return True
        q0, q1, q2, q3 = self._q
        r = na ** -0.5
        ax *= r
        ay *= r
        az *= r
        r = nm ** -0.5
        mx *= r
        my *= r
        mz *= r
        # earth-frame field h = R(q) m and reference b with no east (NWU) / west (ENU) part, eq. 45-46
        hx = (1.0 - 2.0 * (q2 * q2 + q3 * q3)) * mx + 2.0 * (q1 * q2 - q0 * q3) * my \
            + 2.0 * (q1 * q3 + q0 * q2) * mz
        hy = 2.0 * (q1 * q2 + q0 * q3) * mx + (1.0 - 2.0 * (q1 * q1 + q3 * q3)) * my \
            + 2.0 * (q2 * q3 - q0 * q1) * mz
        bz = 2.0 * (q1 * q3 - q0 * q2) * mx + 2.0 * (q2 * q3 + q0 * q1) * my \
            + (1.0 - 2.0 * (q1 * q1 + q2 * q2)) * mz
        bh = math.sqrt(hx * hx + hy * hy)
        if self._north_y:
            bx, by = 0.0, bh
        else:
            bx, by = bh, 0.0
        # f = R(q)^T r - s for gravity (r = e_z) and field (r = b), gradient J^T f, eq. 31-34
        f0 = 2.0 * (q1 * q3 - q0 * q2) - ax
        f1 = 2.0 * (q0 * q1 + q2 * q3) - ay
        f2 = 1.0 - 2.0 * (q1 * q1 + q2 * q2) - az
        u0 = bx * (1.0 - 2.0 * (q2 * q2 + q3 * q3)) + 2.0 * by * (q0 * q3 + q1 * q2) \
            + 2.0 * bz * (q1 * q3 - q0 * q2) - mx
        u1 = 2.0 * bx * (q1 * q2 - q0 * q3) + by * (1.0 - 2.0 * (q1 * q1 + q3 * q3)) \
            + 2.0 * bz * (q0 * q1 + q2 * q3) - my
        u2 = 2.0 * bx * (q0 * q2 + q1 * q3) + 2.0 * by * (q2 * q3 - q0 * q1) \
            + bz * (1.0 - 2.0 * (q1 * q1 + q2 * q2)) - mz
        s0 = 2.0 * (-q2 * f0 + q1 * f1
                    + (by * q3 - bz * q2) * u0 + (bz * q1 - bx * q3) * u1 + (bx * q2 - by * q1) * u2)
        s1 = 2.0 * (q3 * f0 + q0 * f1 - 2.0 * q1 * f2
                    + (by * q2 + bz * q3) * u0 + (bx * q2 - 2.0 * by * q1 + bz * q0) * u1
                    + (bx * q3 - by * q0 - 2.0 * bz * q1) * u2)
        s2 = 2.0 * (-q0 * f0 + q3 * f1 - 2.0 * q2 * f2
                    + (by * q1 - 2.0 * bx * q2 - bz * q0) * u0 + (bx * q1 + bz * q3) * u1
                    + (bx * q0 + by * q3 - 2.0 * bz * q2) * u2)
        s3 = 2.0 * (q1 * f0 + q2 * f1
                    + (by * q0 - 2.0 * bx * q3 + bz * q1) * u0 + (bz * q2 - bx * q0 - 2.0 * by * q3) * u1
                    + (bx * q1 + by * q2) * u2)
        sn = s0 * s0 + s1 * s1 + s2 * s2 + s3 * s3
        if sn > _SN_MIN:
            sn = sn ** -0.5
            s0 *= sn
            s1 *= sn
            s2 *= sn
            s3 *= sn
            if self.zeta > 0.0:  # gyro bias drift, eq. 47-48
                self._drift(q0, q1, q2, q3, s0, s1, s2, s3, dt)
        b = self._b
        if b is not _ZERO3:
            gx -= b[0]
            gy -= b[1]
            gz -= b[2]
        h = 0.5 * dt
        bd = self.gain * dt
        d0 = (-q1 * gx - q2 * gy - q3 * gz) * h - bd * s0
        d1 = (q0 * gx + q2 * gz - q3 * gy) * h - bd * s1
        d2 = (q0 * gy - q1 * gz + q3 * gx) * h - bd * s2
        d3 = (q0 * gz + q1 * gy - q2 * gx) * h - bd * s3
        q0 += d0
        q1 += d1
        q2 += d2
        q3 += d3
        n = q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3
        if not (0.0 < n < _INF):
            self._check(gx, gy, gz, dt)
            return False
        n = n ** -0.5
        self._q = (q0 * n, q1 * n, q2 * n, q3 * n)
        return True


# ---------------------------------------------------------------------------------------------
# The board's per-sample estimation loop: input policy, mounting, Madgwick, RLS.
# ---------------------------------------------------------------------------------------------

COUNTER_NAMES = ('samples', 'published', 'accel_rejected', 'gyro_rejected', 'gyro_saturated',
                 'mag_rejected', 'stamp_rejected', 'stamp_ahead', 'non_monotonic', 'time_gaps',
                 'time_resets', 'nonfinite_outputs')
# counters of samples that produce no estimate (samples = published + these)
_DROPPING = ('stamp_rejected', 'stamp_ahead', 'gyro_rejected', 'non_monotonic', 'nonfinite_outputs')


class AttitudeEstimator:
    """What the board runs per IMU sample (paper appendix "State estimation"; Methods RLS).

    Mounting (sensor -> body FLU), the Madgwick filter (6-axis by default,
    9-axis with ``use_mag``), Z-Y-X Euler angles, and the wingbeat-harmonic
    RLS (:class:`airpulse_estimator.rls.HarmonicRLS`) on body pitch and roll
    (not yaw), sharing one regressor: fixed frequency, or the CPG phase when
    given (the paper's adaptive regressor).

    Input policy (every case counted in :attr:`counters`):

    * ``stamp_rejected``: a non-finite time stamp; the sample is dropped.
    * ``gyro_rejected``: a non-finite gyro; the sample is dropped (no estimate
      can be propagated without it).
    * ``accel_rejected``: a non-finite or zero-norm accelerometer; the sample
      is used gyro-only (no correction step) and flagged.
    * ``mag_rejected``: with ``use_mag``, a missing/non-finite/zero
      magnetometer; the 6-axis update is used for that sample.
    * ``gyro_saturated``: any gyro axis at or beyond ``gyro_saturation``
      (rad/s, the sensor's range); the sample is used and flagged.
    * ``stamp_ahead``: given the receipt time ``now``, a stamp later than
      ``now + max_stamp_lead``: a sample cannot be received before it was
      taken, so it is forged or mis-stamped (e.g. a foreign ``imu/data_raw``
      stamped 200 ms ahead, which would otherwise make every real sample
      after it look out of order); the sample is dropped and the time base
      is left alone.
    * ``non_monotonic``: a stamp not after the previous one (duplicate or
      out of order); the sample is dropped, unless it goes back by more than
      ``time_jump_reset`` (then ``time_resets``).
    * ``time_gaps``: a step longer than ``max_dt``; the gyro is integrated
      over ``max_dt`` only (the rate of one sample says nothing about the
      gap) and the correction step proceeds.
    * ``time_resets``: a jump forward or back by more than
      ``time_jump_reset`` (a restarted board or a looped bag): the filter and
      RLS are reset and re-initialised from this sample.
    * ``nonfinite_outputs``: defence in depth; if an output were non-finite
      the filter is reset and nothing is returned.

    With ``constant_dt > 0`` that dt is used instead of stamp differences
    (stamps are still checked for order), as in ``imu_filter_madgwick``.
    After :meth:`update` returns True the estimate is in the attributes
    ``q`` (w, x, y, z), ``roll``, ``pitch``, ``yaw``, ``rates`` (bias-corrected
    body rates), ``pitch_slow``, ``pitch_harmonic`` (amplitude, phase),
    ``roll_slow``, ``roll_harmonic``, ``accel_rejected``, ``gyro_saturated``
    and ``rls_adaptive``; all are finite.
    """

    def __init__(self, gain: float = 0.1, zeta: float = 0.0, use_mag: bool = False,
                 world_frame: str = 'enu', constant_dt: float = 0.0,
                 sensor_to_body_rpy_deg=(0.0, 0.0, 0.0), mag_bias=(0.0, 0.0, 0.0),
                 gyro_saturation: float = math.radians(1990.0), max_dt: float = 0.1,
                 time_jump_reset: float = 1.0, max_stamp_lead: float = 0.05, rls_pitch: bool = True,
                 rls_roll: bool = True,
                 rls_frequency_hz: float = 3.25, rls_forgetting: float = 0.97, rls_p0: float = 100.0,
                 rls_p_max: float = 1.0e4):
        if not (math.isfinite(constant_dt) and constant_dt >= 0.0):
            raise ValueError(f'AttitudeEstimator: constant_dt must be >= 0, got {constant_dt!r}')
        if not (math.isfinite(max_dt) and max_dt > 0.0):
            raise ValueError(f'AttitudeEstimator: max_dt must be > 0, got {max_dt!r}')
        if not (time_jump_reset > max_dt):
            raise ValueError(f'AttitudeEstimator: time_jump_reset ({time_jump_reset!r}) must exceed '
                             f'max_dt ({max_dt!r})')
        if not (max_stamp_lead > 0.0):
            raise ValueError(f'AttitudeEstimator: max_stamp_lead must be > 0, got {max_stamp_lead!r}')
        if not (gyro_saturation > 0.0):
            raise ValueError(f'AttitudeEstimator: gyro_saturation must be > 0, got {gyro_saturation!r}')
        self.filter = Madgwick(gain=gain, zeta=zeta, world_frame=world_frame)
        self.use_mag = bool(use_mag)
        self.constant_dt = float(constant_dt)
        self.mounting = SensorToBody(sensor_to_body_rpy_deg)
        self.mag_bias = tuple(float(v) for v in mag_bias)
        self.gyro_saturation = float(gyro_saturation)
        self.max_dt = float(max_dt)
        self.time_jump_reset = float(time_jump_reset)
        self.max_stamp_lead = float(max_stamp_lead)
        self.rls_pitch = bool(rls_pitch)
        self.rls_roll = bool(rls_roll)
        self.rls = HarmonicRLS(rls_frequency_hz, rls_forgetting, p0=rls_p0, p_max=rls_p_max)
        self._counts = dict.fromkeys(COUNTER_NAMES[2:], 0)
        self.published = 0
        self._rotate = not self.mounting.is_identity
        self._t_last: float | None = None
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.roll = self.pitch = self.yaw = 0.0
        self.rates = (0.0, 0.0, 0.0)
        self.pitch_slow = self.roll_slow = 0.0
        self._hp = (0.0, 0.0)
        self._hr = (0.0, 0.0)
        self._rls_any = self.rls_pitch or self.rls_roll
        self._rls_both = self.rls_pitch and self.rls_roll
        self.accel_rejected = False
        self.gyro_saturated = False
        self.rls_adaptive = False

    @property
    def pitch_harmonic(self) -> tuple[float, float]:
        """Wingbeat harmonic of pitch: amplitude sqrt(a^2+b^2) (rad) and phase atan2(b, a) (rad)."""
        a, b = self._hp
        return math.hypot(a, b), math.atan2(b, a)

    @property
    def roll_harmonic(self) -> tuple[float, float]:
        """Wingbeat harmonic of roll: amplitude (rad) and phase (rad)."""
        a, b = self._hr
        return math.hypot(a, b), math.atan2(b, a)

    def reset(self) -> None:
        """Forget the attitude, bias, RLS and time base (the next sample initialises)."""
        self.filter.reset()
        self.rls.reset()
        self._t_last = None

    def update(self, t: float, gyro, accel, mag=None, phase: float | None = None,
               now: float | None = None) -> bool:
        """Process one IMU sample at time ``t`` (s); True if a new estimate is available.

        ``gyro`` rad/s and ``accel`` (any unit; m/s^2 from the bridge) in the
        SENSOR frame; ``mag`` (any unit, sensor frame) used when ``use_mag``;
        ``phase`` the RLS regressor phase (rad) from the CPG, or None for the
        fixed-frequency regressor; ``now`` (s, the clock of ``t``) the time the
        sample was received, if known: a stamp more than ``max_stamp_lead``
        after it is dropped (``stamp_ahead``). Written for speed (it runs per IMU sample):
        finiteness is tested as ``x - x == 0`` (false for NaN and +-inf).
        """
        gx, gy, gz = gyro
        if not (t - t == 0.0 and gx - gx == 0.0 and gy - gy == 0.0 and gz - gz == 0.0):
            self._count('stamp_rejected' if t - t != 0.0 else 'gyro_rejected')
            return False
        if now is not None and t - now > self.max_stamp_lead:
            self._count('stamp_ahead')
            return False
        t_last = self._t_last
        if t_last is None:
            dt = 0.0
        else:
            dt = t - t_last
            if not 0.0 < dt <= self.max_dt:
                if dt < -self.time_jump_reset or dt > self.time_jump_reset:
                    self._count('time_resets')
                    self.reset()
                    dt = 0.0
                elif dt <= 0.0:
                    self._count('non_monotonic')
                    return False
                else:
                    self._count('time_gaps')
                    dt = self.max_dt
            if self.constant_dt > 0.0 and dt > 0.0:
                dt = self.constant_dt
        if self._rotate:
            mnt = self.mounting
            gyro = mnt.apply(gx, gy, gz)
            gx, gy, gz = gyro
            accel = mnt.apply(*accel)
        sat = self.gyro_saturation
        if -sat < gx < sat and -sat < gy < sat and -sat < gz < sat:
            self.gyro_saturated = False
        else:
            self.gyro_saturated = True
            self._count('gyro_saturated')
        f = self.filter
        if self.use_mag:
            ok = self._marg(f, gyro, accel, mag, dt)
        else:
            ok = f.update_imu(gyro, accel, dt)
        if ok:
            self.accel_rejected = False
        else:
            self.accel_rejected = True
            self._count('accel_rejected')
        self._t_last = t
        q = f.orientation
        w, x, y, z = q
        # Z-Y-X Euler angles (quat_to_euler, inlined)
        sp = 2.0 * (w * y - x * z)
        if sp > 1.0:
            sp = 1.0
        elif sp < -1.0:
            sp = -1.0
        pitch = math.asin(sp)
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        if self._rls_both:
            cp, ap, bp, cr, ar, br = self.rls.update_pair(t, pitch, roll, phase)
        elif self._rls_any:
            cp, ap, bp, cr, ar, br = self.rls.update_pair(t, pitch, roll, phase)
            if not self.rls_pitch:
                cp, ap, bp = pitch, 0.0, 0.0
            if not self.rls_roll:
                cr, ar, br = roll, 0.0, 0.0
        else:
            cp, ap, bp, cr, ar, br = pitch, 0.0, 0.0, roll, 0.0, 0.0
        b = f._b
        if b is not _ZERO3:
            gx -= b[0]
            gy -= b[1]
            gz -= b[2]
        total = w + x + y + z + roll + yaw + cp + ap + bp + cr + ar + br + gx + gy + gz
        if total - total != 0.0:  # any NaN or +-inf among the outputs makes this NaN
            self._count('nonfinite_outputs')
            self.reset()
            return False
        self.q = q
        self.roll = roll
        self.pitch = pitch
        self.yaw = yaw
        self.rates = (gx, gy, gz)
        self.pitch_slow = cp
        self.roll_slow = cr
        self._hp = (ap, bp)
        self._hr = (ar, br)
        self.rls_adaptive = phase is not None
        self.published += 1
        return True

    def _count(self, name: str) -> None:
        self._counts[name] += 1

    @property
    def counters(self) -> dict[str, int]:
        """Every counter of the input policy, plus ``samples`` (all calls) and ``published``."""
        out = dict(self._counts)
        out['published'] = self.published
        out['samples'] = self.published + sum(out[k] for k in _DROPPING)
        return out

    def _marg(self, f: Madgwick, gyro, accel, mag, dt: float) -> bool:
        if mag is None:
            self._count('mag_rejected')
            return f.update_imu(gyro, accel, dt)
        bx, by, bz = self.mag_bias
        mx, my, mz = mag
        mx -= bx
        my -= by
        mz -= bz
        if self._rotate:
            mx, my, mz = self.mounting.apply(mx, my, mz)
        nm = mx * mx + my * my + mz * mz
        if 0.0 < nm < _INF:
            return f.update_marg(gyro, accel, (mx, my, mz), dt)
        self._count('mag_rejected')
        return f.update_imu(gyro, accel, dt)
