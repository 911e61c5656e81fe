"""PID attitude loop of the AirPulse robot (ROS-free core).

Paper, Results "Demonstration of undulatory free flight with attitude
tracking", Eq. ``pid_virtual_modulation``::

    nu_x(t) = Kp e_x(t) + Ki int_0^t e_x dtau + Kd de_x/dt,   e_x = x_ref - x_hat

for x in {theta (pitch), psi (yaw)}. The virtual command ``nu_x`` is then
allocated to one modulation channel (:mod:`airpulse_controller.allocation`,
Eq. ``pid_control_allocation``). Implementation choices (none changes the
paper's control law at steady state):

- Derivative on the measurement: ``Kd de/dt`` is computed as ``-Kd dx_hat/dt``
  so that a reference step gives no derivative kick; the measured rate is the
  finite difference of the feedback passed through a first-order low-pass
  (cutoff ``derivative_cutoff_hz``, default 2 Hz: below the 3.25 Hz wingbeat
  so any harmonic residue leaking through the RLS slow pitch is attenuated).
- Anti-windup by conditional integration: the integrator does not integrate
  while the allocated command is saturated in the direction the error would
  push it (the allocation's limits are handed to :meth:`Pid.update` mapped into
  nu-space). The integral term is also kept inside those limits, and inside
  +-``integral_limit`` when one is given: the board of the paper's flights
  clamps its integral term to about +-1.35 deg of its command, 0.84 deg of
  stroke offset (identified from the real trial's logged command, docs/twin.md
  "The onboard controller").
- Yaw: the error is wrapped to (-pi, pi] and the measurement difference used
  for the derivative is wrapped too (:func:`wrap_pi`).
- The integrator stores the integral *term* ``Ki int e``, so a change of Ki
  does not bump the output; a change of Kp or Kd is absorbed into the
  integral term (bumpless transfer) when Ki > 0. ``reset()`` (on arming)
  clears the integrator and the derivative filter.

Units: the paper's gains act on errors in degrees and give nu in degrees. The
loop is linear, so with errors in radians the same Kp, Ki [1/s] and Kd [s]
give nu in radians with the identical loop gain (deg->deg is rad->rad); the
conversion to the dimensionless STAR parameter A is the allocation's job.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TWO_PI = 2.0 * math.pi


def wrap_pi(angle: float) -> float:
    """Wrap ``angle`` [rad] to the interval (-pi, pi]."""
    return angle - TWO_PI * math.ceil((angle - math.pi) / TWO_PI)


@dataclass(frozen=True)
class PidGains:
    """Gains of one axis; paper units (nu in the error's unit)."""

    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0

    def __post_init__(self):
        for name in ('kp', 'ki', 'kd'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f'PID gain {name} = {v!r} must be a finite number >= 0')


@dataclass(frozen=True)
class PidOutput:
    """Result of one PID step (all in the error's unit, radians here)."""

    error: float          # e = x_ref - x_hat (wrapped for yaw)
    integral: float       # int e dt equivalent of the integral term [rad s] (0 when Ki = 0)
    p_term: float
    i_term: float
    d_term: float
    nu: float             # virtual command before allocation
    saturated: int        # +1 / -1: nu beyond the upper / lower nu-space limit, 0 inside
    integrating: bool     # the integrator advanced this step


class Pid:
    """One PID axis, Eq. ``pid_virtual_modulation``, with the safeguards above.

    ``wrap=True`` makes it an angle loop (yaw): error and measurement
    differences wrapped to (-pi, pi]. ``max_dt`` [s]: a step longer than this
    (or non-positive) is treated as a restart of the derivative and is not
    integrated (e.g. after a gap in the estimates).
    """

    def __init__(self, gains: PidGains, derivative_cutoff_hz: float = 2.0, wrap: bool = False,
                 max_dt: float = 0.2, integral_limit: float = math.inf):
        if not (math.isfinite(derivative_cutoff_hz) and derivative_cutoff_hz > 0.0):
            raise ValueError(f'derivative_cutoff_hz = {derivative_cutoff_hz!r} must be > 0')
        if math.isnan(integral_limit) or integral_limit <= 0.0:
            raise ValueError(f'integral_limit = {integral_limit!r} must be > 0 (inf: unlimited)')
        self.integral_limit = float(integral_limit)
        if not (math.isfinite(max_dt) and max_dt > 0.0):
            raise ValueError(f'max_dt = {max_dt!r} must be > 0')
        self._gains = gains
        self.derivative_cutoff_hz = float(derivative_cutoff_hz)
        self.wrap = bool(wrap)
        self.max_dt = float(max_dt)
        self._i_term = 0.0
        self._prev_meas: float | None = None
        self._rate = 0.0
        self._last_error = 0.0
        self._last_rate = 0.0

    # -- state ---------------------------------------------------------------
    @property
    def gains(self) -> PidGains:
        return self._gains

    @property
    def i_term(self) -> float:
        return self._i_term

    @property
    def integral(self) -> float:
        """int e dt equivalent of the integral term (0 when Ki = 0)."""
        return self._i_term / self._gains.ki if self._gains.ki > 0.0 else 0.0

    @property
    def measurement_rate(self) -> float:
        """Low-pass-filtered measurement rate dx_hat/dt [rad/s]."""
        return self._rate

    def reset(self) -> None:
        """Clear integrator and derivative state (on arming)."""
        self._i_term = 0.0
        self.reset_derivative()

    def reset_derivative(self) -> None:
        """Forget the previous measurement (after a gap or a failsafe)."""
        self._prev_meas = None
        self._rate = 0.0

    def set_gains(self, gains: PidGains) -> None:
        """Change gains bumplessly.

        The integral term ``Ki int e`` is state, so a new Ki leaves the output
        unchanged. The jump that a new Kp or Kd would cause at the last error
        and rate is absorbed into the integral term when the new Ki > 0 (it
        then decays through the integral action); with Ki = 0 there is no
        integrator to absorb it and the output changes with the gain.
        """
        old = self._gains
        self._gains = gains
        if gains.ki > 0.0:
            bump = ((gains.kp - old.kp) * self._last_error
                    - (gains.kd - old.kd) * self._last_rate)
            self._i_term -= bump
        else:
            self._i_term = 0.0

    def set_i_term(self, value: float) -> None:
        """Set the integral term (bumpless channel change); ignored when Ki = 0."""
        if not math.isfinite(value):
            raise ValueError(f'integral term {value!r} must be finite')
        self._i_term = float(value) if self._gains.ki > 0.0 else 0.0

    def hold_output(self, nu: float) -> None:
        """Set the integral term so that the last step's error and rate give ``nu``.

        Bumpless transfer (e.g. a change of channel and gain set): the next
        output continues from ``nu`` instead of jumping. Ignored when Ki = 0.
        """
        g = self._gains
        self.set_i_term(nu - g.kp * self._last_error + g.kd * self._last_rate)

    # -- step ----------------------------------------------------------------
    def error(self, reference: float, measurement: float) -> float:
        e = reference - measurement
        return wrap_pi(e) if self.wrap else e

    def update(self, reference: float, measurement: float, dt: float,
               limits: tuple[float, float] = (-math.inf, math.inf),
               freeze: bool = False) -> PidOutput:
        """One step: returns nu and the terms.

        ``limits`` = (nu_lo, nu_hi): the allocation's bounds mapped into
        nu-space; while nu lies beyond one of them and the error pushes further
        out, the integrator holds (conditional-integration anti-windup).
        ``freeze`` holds the integrator unconditionally (failsafe).
        Raises ValueError on non-finite inputs (the node never passes them).
        """
        if not (math.isfinite(reference) and math.isfinite(measurement) and math.isfinite(dt)):
            raise ValueError(f'non-finite PID input: reference={reference!r}, '
                             f'measurement={measurement!r}, dt={dt!r}')
        lo, hi = limits
        if lo > hi:
            raise ValueError(f'nu limits {limits!r}: lower bound above upper bound')
        g = self._gains
        e = self.error(reference, measurement)
        valid_dt = 0.0 < dt <= self.max_dt

        # Derivative on the measurement through a first-order low-pass.
        if self._prev_meas is None or not valid_dt:
            self._rate = 0.0
        else:
            dm = measurement - self._prev_meas
            if self.wrap:
                dm = wrap_pi(dm)
            alpha = 1.0 - math.exp(-TWO_PI * self.derivative_cutoff_hz * dt)
            self._rate += alpha * (dm / dt - self._rate)
        self._prev_meas = measurement
        d_term = -g.kd * self._rate
        p_term = g.kp * e

        # Conditional integration.
        i_term = self._i_term
        integrating = False
        if valid_dt and not freeze and g.ki > 0.0:
            candidate = i_term + g.ki * e * dt
            nu_candidate = p_term + candidate + d_term
            pushes_up = e > 0.0 and nu_candidate > hi
            pushes_down = e < 0.0 and nu_candidate < lo
            if not (pushes_up or pushes_down):
                i_term = candidate
                integrating = True
        if g.ki > 0.0:
            # the integral term alone never beyond the bounds, nor beyond +-integral_limit
            i_term = min(max(i_term, lo, -self.integral_limit), hi, self.integral_limit)
        else:
            i_term = 0.0
        self._i_term = i_term

        nu = p_term + i_term + d_term
        saturated = 1 if nu > hi else (-1 if nu < lo else 0)
        self._last_error = e
        self._last_rate = self._rate
        return PidOutput(error=e, integral=self.integral, p_term=p_term, i_term=i_term,
                         d_term=d_term, nu=nu, saturated=saturated, integrating=integrating)
