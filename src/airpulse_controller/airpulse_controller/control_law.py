"""The attitude control law: two PID loops feeding the channel allocation (ROS-free core).

Paper, Results "Demonstration of undulatory free flight with attitude tracking": Eq.
``pid_virtual_modulation`` (the PID on each axis gives the virtual modulation nu) feeding Eq.
``pid_control_allocation`` (:mod:`airpulse_controller.allocation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from airpulse_controller.allocation import AllocationConfig, Allocator, Channel, WingCommand
from airpulse_controller.pid import Pid, PidGains, PidOutput


@dataclass(frozen=True)
class ControlStep:
    """One step of :class:`AttitudeControlLaw`."""

    command: WingCommand
    pitch: PidOutput
    yaw: PidOutput | None       # None when the yaw loop is not tracking


class AttitudeControlLaw:
    """The two PID loops of Eq. pid_virtual_modulation feeding Eq. pid_control_allocation.

    The PIDs integrate only while the allocated command is not saturated in the
    error's direction (limits from :meth:`Allocator.nu_limits`); pitch is
    allocated first, yaw gets the remaining per-wing headroom.
    """

    def __init__(self, pitch_gains: PidGains, yaw_gains: PidGains,
                 allocation: AllocationConfig | None = None, derivative_cutoff_hz: float = 2.0,
                 max_dt: float = 0.2, pitch_integral_limit: float = math.inf):
        self.allocator = Allocator(allocation)
        self.pitch = Pid(pitch_gains, derivative_cutoff_hz, wrap=False, max_dt=max_dt,
                         integral_limit=pitch_integral_limit)
        self.yaw = Pid(yaw_gains, derivative_cutoff_hz, wrap=True, max_dt=max_dt)
        self._last_nu = (0.0, 0.0)

    def reset(self) -> None:
        """Integrators and derivative filters cleared (on arming)."""
        self.pitch.reset()
        self.yaw.reset()
        self._last_nu = (0.0, 0.0)

    def reset_derivative(self) -> None:
        self.pitch.reset_derivative()
        self.yaw.reset_derivative()

    def set_gains(self, pitch_gains: PidGains | None = None, yaw_gains: PidGains | None = None) -> None:
        """Bumpless gain change (see :meth:`Pid.set_gains`)."""
        if pitch_gains is not None:
            self.pitch.set_gains(pitch_gains)
        if yaw_gains is not None:
            self.yaw.set_gains(yaw_gains)

    def set_channel(self, channel: Channel | str, pitch_gains: PidGains, yaw_gains: PidGains) -> None:
        """Switch channel and gain set bumplessly: nu continues from its last value.

        nu is a virtual modulation in the paper's (sign-free) units, so keeping
        it continuous keeps the direction of the commanded moment; the old
        channel's command returns to zero and the new one starts from g nu.
        """
        nu_p, nu_y = self._last_nu
        self.allocator.reconfigure(channel=Channel.parse(channel))
        self.pitch.set_gains(pitch_gains)
        self.yaw.set_gains(yaw_gains)
        self.pitch.hold_output(nu_p)
        self.yaw.hold_output(nu_y)

    def step(self, pitch_ref: float, pitch_meas: float, yaw_ref: float, yaw_meas: float,
             dt: float, track_yaw: bool = True, freeze: bool = False) -> ControlStep:
        pitch = self.pitch.update(pitch_ref, pitch_meas, dt, self.allocator.nu_limits('pitch'), freeze)
        u_p = self.allocator.allocate(pitch.nu, 0.0).pitch_command
        if track_yaw:
            yaw = self.yaw.update(yaw_ref, yaw_meas, dt, self.allocator.nu_limits('yaw', u_p), freeze)
            nu_y = yaw.nu
        else:
            self.yaw.reset()
            yaw, nu_y = None, 0.0
        self._last_nu = (pitch.nu, nu_y)
        return ControlStep(self.allocator.allocate(pitch.nu, nu_y), pitch, yaw)
