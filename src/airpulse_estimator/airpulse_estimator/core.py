"""The estimator node's whole decision logic, ROS-free: what ``estimator`` does with each input.

:class:`EstimatorCore` owns the attitude estimator
(:class:`~airpulse_estimator.madgwick.AttitudeEstimator`: Madgwick + wingbeat RLS, paper
appendix "State estimation and PID tuning" and Methods "Online pitch estimation using
recursive least squares"), the barometric altitude and the INPUT POLICY around them:

- the magnetometer field is used with an IMU sample only while it is fresh: received
  within ``mag_timeout`` of the IMU sample's receipt (and only with ``use_mag``);
- the RLS phase source: with ``rls_use_cpg_phase``, while the last ``cpg/state`` is fresh
  (received within ``rls_cpg_timeout``) and armed, the regressor phase is the mean of the
  two wing phases extrapolated to the IMU stamp with their mean rate (the lead bounded by
  the timeout); otherwise the fixed ``rls_frequency_hz`` regressor;
- a CPG state with a non-finite phase or rate is counted and ignored.

Freshness is judged on RECEIVE times, which the caller passes in, on the clock of the
stamps (the node: its clock at the callback; ``airpulse estimate``: the bag's log time), so
the same object decides the same way live and offline (docs/architecture.md, "Time"); an
IMU sample stamped more than ``max_stamp_lead`` ahead of its receipt is dropped by the
estimator (``stamp_ahead``). :meth:`EstimatorCore.from_params`
builds it from the node's parameter values (``estimator_node.PARAMETERS``), for both.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from airpulse_estimator.altitude import BaroAltitude
from airpulse_estimator.madgwick import AttitudeEstimator

__all__ = ['EstimatorCore', 'RUNTIME_PARAMETERS']

DEG = math.pi / 180.0

#: parameters a running node may change (the others are read-only)
RUNTIME_PARAMETERS = ('gain', 'zeta', 'rls_frequency_hz', 'rls_use_cpg_phase', 'rls_cpg_timeout',
                      'mag_timeout')


class EstimatorCore:
    """Attitude, slow pitch and altitude from the IMU, magnetometer, CPG and barometer streams."""

    def __init__(self, estimator: AttitudeEstimator, baro: BaroAltitude, *, use_cpg_phase: bool = True,
                 cpg_timeout: float = 0.1, mag_timeout: float = 0.1):
        self.estimator = estimator
        self.baro = baro
        self.use_cpg_phase = bool(use_cpg_phase)
        self.cpg_timeout = float(cpg_timeout)
        self.mag_timeout = float(mag_timeout)
        self._mag: tuple[float, float, float] | None = None
        self._mag_rx = 0.0
        self._cpg: tuple[float, float, float, bool] | None = None   # (phase, rate, stamp s, armed)
        self._cpg_rx = 0.0
        self.cpg_used = 0
        self.bad_msgs = 0
        self.baro_samples = 0

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> EstimatorCore:
        """The core of a node whose parameters have the values ``p`` (names of ``PARAMETERS``)."""
        estimator = AttitudeEstimator(
            gain=p['gain'], zeta=p['zeta'], use_mag=p['use_mag'], world_frame=p['world_frame'],
            constant_dt=p['constant_dt'],
            sensor_to_body_rpy_deg=tuple(float(v) for v in p['sensor_to_body_rpy_deg']),
            mag_bias=(p['mag_bias_x'], p['mag_bias_y'], p['mag_bias_z']),
            gyro_saturation=p['gyro_saturation_deg_s'] * DEG, max_dt=p['max_dt'],
            time_jump_reset=p['time_jump_reset'], max_stamp_lead=p['max_stamp_lead'],
            rls_pitch=p['rls_pitch'], rls_roll=p['rls_roll'],
            rls_frequency_hz=p['rls_frequency_hz'], rls_forgetting=p['rls_forgetting'],
            rls_p0=p['rls_p0'], rls_p_max=p['rls_p_max'])
        return cls(estimator, BaroAltitude(p['baro_reference_samples']),
                   use_cpg_phase=p['rls_use_cpg_phase'], cpg_timeout=p['rls_cpg_timeout'],
                   mag_timeout=p['mag_timeout'])

    def set_parameter(self, name: str, value: Any) -> None:
        """Apply a run-time change of one of :data:`RUNTIME_PARAMETERS` (others are ignored)."""
        if name == 'gain':
            self.estimator.filter.gain = float(value)
        elif name == 'zeta':
            self.estimator.filter.zeta = float(value)
        elif name == 'rls_frequency_hz':
            self.estimator.rls.set_frequency(float(value))
        elif name == 'rls_use_cpg_phase':
            self.use_cpg_phase = bool(value)
        elif name == 'rls_cpg_timeout':
            self.cpg_timeout = float(value)
        elif name == 'mag_timeout':
            self.mag_timeout = float(value)

    # ------------------------------------------------------------------ inputs
    @property
    def cpg(self) -> tuple[float, float, float, bool] | None:
        """The last CPG state accepted: (mean phase [rad], mean rate [rad/s], stamp [s], armed), or None."""
        return self._cpg

    @property
    def mag_field(self) -> tuple[float, float, float] | None:
        """The last magnetometer field received, or None."""
        return self._mag

    def on_mag(self, field: tuple[float, float, float], rx: float) -> None:
        """A magnetometer sample (sensor frame, the message's units) received at ``rx`` [s]."""
        self._mag = field
        self._mag_rx = rx

    def on_cpg(self, phase_left: float, phase_right: float, rate_left: float, rate_right: float,
               stamp: float, armed: bool, rx: float) -> bool:
        """A CPG state (phases [rad], rates [rad/s], header stamp [s]) received at ``rx`` [s].
        False (counted in ``dropped_nonfinite_msgs``) when its mean phase or rate is not finite."""
        phase = 0.5 * (phase_left + phase_right)
        rate = 0.5 * (rate_left + rate_right)
        if not (math.isfinite(phase) and math.isfinite(rate)):
            self.bad_msgs += 1
            return False
        self._cpg = (phase, rate, stamp, bool(armed))
        self._cpg_rx = rx
        return True

    def on_baro(self, pressure_pa: float) -> float | None:
        """The altitude [m above the start-up level] for a static pressure, or None (not yet / rejected)."""
        self.baro_samples += 1
        alt = self.baro.update(pressure_pa)
        if alt is None or not math.isfinite(alt):
            return None
        return alt

    def phase(self, t: float, rx: float) -> float | None:
        """The RLS regressor phase for an IMU sample stamped ``t`` received at ``rx``, or None (fixed)."""
        cpg = self._cpg
        if cpg is None or not self.use_cpg_phase:
            return None
        timeout = self.cpg_timeout
        if rx - self._cpg_rx > timeout or not cpg[3]:
            return None
        phase, rate, stamp, _ = cpg
        lead = min(max(t - stamp, -timeout), timeout)   # extrapolate to the IMU stamp (bounded)
        self.cpg_used += 1
        return phase + rate * lead

    def mag(self, rx: float) -> tuple[float, float, float] | None:
        """The magnetometer field to use with an IMU sample received at ``rx``, or None (6-axis)."""
        if self.estimator.use_mag and self._mag is not None and rx - self._mag_rx <= self.mag_timeout:
            return self._mag
        return None

    def on_imu(self, t: float, gyro, accel, rx: float) -> bool:
        """One IMU sample stamped ``t`` [s] (gyro rad/s, accel m/s^2, sensor frame) received at ``rx``.
        True when it produced an estimate (read it from :attr:`estimator`)."""
        return self.estimator.update(t, gyro, accel, self.mag(rx), self.phase(t, rx), rx)

    @property
    def counters(self) -> dict[str, int]:
        """The estimator's input-policy counters, cpg_phase_used, baro_rejected, dropped_nonfinite_msgs."""
        c = self.estimator.counters
        c['cpg_phase_used'] = self.cpg_used
        c['baro_rejected'] = self.baro.rejected
        c['dropped_nonfinite_msgs'] = self.bad_msgs
        return c
