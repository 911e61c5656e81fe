"""Physics plant of the AirPulse robot for the simulated board (ROS-free).

Everything here is plain Python/numpy: the ``sim_board`` node and the tests
drive :class:`Plant` directly. One call to :meth:`Plant.step` advances the
robot by ``PlantParams.dt`` (2 ms by default; 1 ms or less for a 1 kHz IMU).
Units SI, angles in radians, body frame FLU (x forward, y left, z up), world
frame ENU, REP 103 Euler angles: **positive pitch = nose down**. Stroke
angles are positive = wing up (the stack's convention, ``Modulation.msg``).

Modelling choices and their sources
===================================

Servos (Methods "Fabrication": BlueArrow D30T MG HV at 8.2 V)
    Each servo maps its PWM pulse to a target stroke angle through
    :class:`ServoPair` (neutral 1400 / 1600 us, 896 us/rad, mirrored
    directions left +1 / right -1: the inverse of the CPG's default
    calibration ``airpulse_cpg.servo``, itself from the flight log's
    pwm1/pwm2); a parameter of the node. The horn follows
    the target through a first-order lag (``servo_tau`` 15 ms, ASSUMED) and
    a rate limit (``servo_rate_max`` 25 rad/s = 0.042 s/60 deg, ASSUMED for a
    D30T-class HV servo at 8.2 V; the paper gives no number), clamped to
    +-80 deg (ASSUMED). The wing assembly follows the horn through a second
    lag (``wing_tau`` 8 ms, ASSUMED: arm/connector compliance), which keeps
    the wing acceleration finite under the CPG's 100 Hz command steps. A
    transport delay ``servo_delay`` (0 by default) holds each command back
    before the servo sees it: a servo under aerodynamic load or a filter on
    the board (the real body motion trails the logged command by ~0.1 s more
    than the twin's, docs/twin.md).

Wing geometry and the 50 deg dihedral (Results "Design", appendix table)
    The paper: the servo axes are canted relative to the longitudinal
    symmetry plane, giving a fixed 50 deg V. Each hinge axis is modelled as
    the body x axis rotated by ``cant`` = 25 deg (half the V) in the x-y
    plane, converging ahead; the span direction at phi = 0 is swept forward
    by the same angle. The inertia table supports this: its CG_X is even in
    the flap angle (most forward at 0 deg), which an x-axis hinge cannot
    give; fitting CG_X and CG_Z with this geometry gives a cant of ~27 deg
    and a wing first mass moment m_w r_w = M x 26.8 mm; with the 38 %
    wing-assembly mass fraction (Results "Design") over two wings,
    m_w = 4.97 g, r_w = 71 mm. Hinges at (0, +-10, 0) mm (ASSUMED).

Mass, CG and inertia (appendix "Mass and inertial properties",
``inertia_vs_flap_angle.csv``)
    The whole-robot CG and body-frame inertia about the CG at symmetric flap
    angles, each column fitted by a degree-6 polynomial in phi. Unequal wing
    angles use (T(phi_L) + T(phi_R)) / 2, exact for the quantities additive
    over the two mirror-image wings (CG_X, CG_Z, Ixx, Iyy, Izz, Ixz); CG_Y
    from the wing geometry; Ixy, Iyz (< 30 g mm^2) neglected. Mass 26.18 g
    (the CSV; the appendix caption prints 25.7 g). The IMU is at the table's
    body origin (the paper: mounted near the CG). Tabulated per wing on a
    0.0005 rad grid for speed.

Rotational dynamics (Results "Wing-body inertial coupling")
    The state is the total angular momentum about the instantaneous CG,
    H = I_G(t) omega + h_rel(t), integrated in the body frame as
    dH/dt = tau_ext - omega x H, omega = I_G^-1 (H - h_rel): the paper's full
    balance (its pitch row is tau_y = I_yy q' + I_yy' q + h_rel,y' + ...),
    with no derivative of the table needed. h_rel = sum_w phi_w' [J_w a_w +
    m_w (H_w - G) x (a_w x (c_w - H_w))], the wing's spin about its hinge
    axis a_w (J_w = m_w k^2, k = 85 mm ASSUMED) plus the transport of its
    CG. With canted hinges, symmetric flapping has a pitch h_rel: this
    exchange drives most of the wingbeat-synchronous pitch undulation.

Flapping forces (Methods "Characterization of compliant wings",
``aero_forces_phase_4vein_full_wing.csv``)
    Each wing applies half the measured phase-resolved force (Fx, Fz) at its
    own stroke phase, tracked from its actual motion (:class:`StrokeTracker`:
    reversals, extremes, half-stroke durations), scaled by (U/U_0)^2 with
    U = 2 zeta_hat / T_half, proportional to Phi f within each half stroke
    (Methods, U_ref = 2 Phi f r_2). A STAR stroke therefore stretches and
    scales the two halves of the profile. The paper does not give the
    profile's phase origin: its Fz maximum is put at mid-downstroke (ASSUMED);
    ``aero_phase`` (cycles, 0 by default) moves the profile later over the
    wing's rigid motion (the compliant wing's aerodynamic lag, Methods
    "Characterization of compliant wings": bending up to 14 deg).
    In free flight the profile is scaled by ``force_scale`` 0.72, CALIBRATED on
    the real trial's acceleration magnitude and its servo power together with
    ``hinge_aero_coeff`` (``airpulse calibrate LOG --params
    force_scale,hinge_aero_coeff --terms accel_mean,accel_std,power``,
    config/plant_calibrated_trial2.yaml, docs/twin.md): the rig's estimate
    (full wing minus the membrane-removed baseline, on a clamped body) gives
    |a| 2.0 +- 0.9 g in flight where the log has 1.59 +- 0.80 g; the clamped-body
    pitch moment over delta_s = +-15 deg stays ~21 mN m (23.5 at scale 1).
    Fy (mean -0.018 N, rig asymmetry) is not used. The force acts at the
    wing's centre of pressure H_w + r_2 e_w(phi) + (cp_chord_x, 0, 0),
    r_2 = 0.128 m (Methods), cp_chord_x = -30 mm (ASSUMED), so a symmetric
    offset up raises the centres of pressure and gives a nose-down moment
    and amplitude/frequency change mostly the body-x force.

Calibrated control moments (Results "Mapping forces and torques", appendix
"Experimental force-torque mapping")
    The rigid centre-of-pressure model alone does not reproduce the measured
    pitch authority of STAR (the mechanism is not resolved by the paper), so
    stroke-averaged moments linear in the tracked per-wing offset and
    timing asymmetry (A_hat = pi/4 (T_up - T_down) / T, inverting Methods
    "(ii) Linear stroke asymmetry") are added, ``effectiveness`` =
    (My/delta_s 0.03, My/A_s -0.03, Mx/delta_d 0.015, Mz/delta_d -0.004,
    Mx/A_d -0.025, Mz/A_d 0) N m per rad / per unit A. Totals on a clamped
    body (:meth:`Plant.cycle_average_wrench`, as the rig; at ``force_scale``
    0.72): ~21 mN m over delta_s = +-15 deg (paper ~21; 23.5 at scale 1),
    ~16 mN m over A_s = +-0.3 (paper ~15); the amplitude and frequency totals
    scale with ``force_scale`` (paper ~3.5 and ~2.1 mN m over amplitude 40-70
    deg and frequency 2.5-4 Hz). Signs: delta_s up -> nose down; A_s > 0 -> nose up. The
    paper gives no sign for the differential channels; as the controller's
    allocation infers: delta_d > 0 (right wing higher, less force) -> right
    roll and a clockwise turn; A_d > 0 (right wing faster downstroke) -> left
    roll, counter-clockwise.

Support, drag, damping (ASSUMED reduced-order forms)
    The rig profile's cycle-mean vertical force is ~0 N, so in flight the
    weight is carried by the wings' reaction to the airflow, which the rig
    cannot show. It is modelled stroke-averaged: a support force of
    magnitude k m g sigma - c_v v_z (sigma = mean (U/U_0)^2 of the flapping
    wings, 0 when parked, so a parked robot falls; ``vertical_damping`` c_v
    0.3 N s/m; ``support_gain`` k = 1.06 makes up for the drag's and the
    intra-stroke correlations' mean downward force, so that the nominal
    rhythm holds altitude within a few cm/s) along the world vertical tilted by half the body roll
    (``support_roll_follow``: a banked, not pitched, lift vector), acting at
    the aerodynamic centre ``ac`` = (19, 0, 40) mm, ~50 mm above and ~30 mm
    ahead of the CG. Above the CG it is the pendulum stiffness (~13 mN m/rad)
    that gives the robot its trim attitude (~-20 deg, nose up, at the nominal
    rhythm; ahead of the CG as the paper's static test suggests); its roll
    tilt makes a bank produce a side force and a turn. Drag -0.1 N s/m on
    the body-x/y airspeed at ``drag_point`` 60 mm behind the CG gives the
    weathercock that turns the heading into the velocity. Rotational damping
    -D H / I_mean (D = 3e-3, 4e-3, 3e-3 N m s) acts on the total angular
    momentum, i.e. on the stroke-averaged body rate (flapping counter-torque);
    the intra-stroke wing-body exchange is left undamped. A flat ground at
    z = 0 stops a fall. :meth:`Plant.hold` clamps the body (a hand holding the
    robot before a hand launch; the IMU then feels gravity only).

Translation and the IMU (Results "Demonstration of undulatory free flight")
    The CG moves under the aerodynamic forces and gravity (g = 9.81 m/s^2).
    The IMU (body origin) is at rho = -c(phi) from the CG, so its specific
    force includes the fuselage's reaction to the wings:
    f = F/m + omega' x rho + omega x (omega x rho) + 2 omega x rho' + rho''.

Calibration result (``airpulse bench plant``, 20 s open loop at the nominal
rhythm 3.25 Hz, zeta 45 deg, delta 0; accelerometer through the IMU model at
100 Hz), against the paper and the real flight ``pitch_offset_trial2.csv``:
pitch undulation 69 deg peak to peak at 3.27 Hz (paper: approaching 70 deg;
log 73 deg at 3.27 Hz), pitch std 23.7 deg (log 24.4), mean -22.5 deg (log
-22.5); |accel| 1.66 +- 0.79 g, peak 3.5 g (paper 1.594 +- 0.816 g, peak
5.475 g; log 1.41 +- 0.76 g over the whole log, 1.59 +- 0.80 g in flight);
servo power 6.0 W (paper 5.87-6.04 W). Known difference: the mean forward
specific force is -0.10 g (paper +0.32 g): in the closed-loop replay the
Coriolis term -2 omega x c' of the CG moving in the body while the body
pitches in phase with the wings alone gives -0.49 g (docs/twin.md).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airpulse_bridge.sim.tables import AERO_FILE, INERTIA_FILE, AeroProfile, InertiaTable, data_dir
from airpulse_cpg.servo import LEFT_DEFAULT, RIGHT_DEFAULT, ServoCalibration
from airpulse_estimator.madgwick import euler_to_quat, quat_to_euler

G0 = 9.81
RHO_AIR = 1.225

#: Nominal rhythm of the paper's flights and rig (Results, Methods).
NOMINAL_FREQUENCY_HZ = 3.25
NOMINAL_AMPLITUDE_RAD = math.radians(45.0)   # zeta: Phi = 90 deg peak to peak


@dataclass(frozen=True)
class ServoPair:
    """Pulse <-> stroke angle of the two servos (index 0 left, 1 right): the CPG's own
    :class:`airpulse_cpg.servo.ServoCalibration` per servo, so the simulated board inverts
    exactly what the CPG commands (defaults ``LEFT_DEFAULT``/``RIGHT_DEFAULT``, from the legacy
    log: neutral 1400 / 1600 us, 896 us/rad, mirrored directions +1 / -1).
    ``pulse = neutral_us + direction * us_per_rad * angle``.
    """

    left: ServoCalibration = LEFT_DEFAULT
    right: ServoCalibration = RIGHT_DEFAULT

    @property
    def neutral_us(self) -> tuple[float, float]:
        return (self.left.neutral_us, self.right.neutral_us)

    @property
    def us_per_rad(self) -> float:
        """The pulse scale, the same on both servos (the sim board refuses two)."""
        return self.left.us_per_rad

    @property
    def direction(self) -> tuple[int, int]:
        return (self.left.direction, self.right.direction)

    def side(self, index: int) -> ServoCalibration:
        return self.left if index == 0 else self.right

    def pulse_to_angle(self, pulse_us: float, index: int) -> float:
        return self.side(index).pulse_to_angle(float(pulse_us))

    def angle_to_pulse(self, angle: float, index: int) -> float:
        """The exact (unrounded, unlimited) pulse of a stroke angle: a test signal for the plant."""
        c = self.side(index)
        return c.neutral_us + c.direction * c.us_per_rad * angle


@dataclass
class PlantParams:
    """Every tunable of the plant; see the module docstring for sources."""

    dt: float = 0.002
    mass: float = 0.02618
    # servo
    servo_tau: float = 0.015
    servo_rate_max: float = 25.0
    servo_limit: float = math.radians(80.0)
    wing_tau: float = 0.008
    # transport delay of the servo command under load [s] (0 = the lag and rate limit only)
    servo_delay: float = 0.0
    # wing geometry
    cant: float = math.radians(25.0)
    hinge: tuple[float, float, float] = (0.0, 0.010, 0.0)
    wing_mass: float = 0.00497
    wing_cg_radius: float = 0.071
    wing_gyration_radius: float = 0.085
    r2: float = 0.128
    cp_chord_x: float = -0.030
    lateral_fraction: float = 0.0
    # phase of the rig's force profile behind the wing's rigid motion [cycles] (the compliant
    # wing's aerodynamic lag; the profile's phase origin is ASSUMED)
    aero_phase: float = 0.0
    # airspeed aerodynamics and damping (body axes)
    # stroke-averaged support (lift) at the aerodynamic centre, damping, drag
    ac: tuple[float, float, float] = (0.019, 0.0, 0.040)
    support_roll_follow: float = 0.5
    vertical_damping: float = 0.30
    support_gain: float = 1.06
    drag: tuple[float, float] = (0.10, 0.10)
    drag_point: tuple[float, float, float] = (-0.060, 0.0, -0.010)
    rot_damping: tuple[float, float, float] = (3.0e-3, 4.0e-3, 3.0e-3)
    # share of the pitch damping that acts on the body rate (intra-stroke, the fuselage and wings
    # rotating through the air) instead of on the stroke-averaged rate H / I_mean (0..1)
    pitch_damping_on_rate: float = 0.0
    ground: bool = True
    # servo load: aerodynamic hinge moment k phi'|phi'| [N m s^2] (ASSUMED: half the rig's
    # force amplitude, ~0.25 N per wing, at r_2 at the nominal peak stroke rate)
    # (CALIBRATED on the real trial with force_scale: its servo power, docs/twin.md)
    hinge_aero_coeff: float = 1.17e-4
    # the rig's phase-resolved force in free flight (CALIBRATED: the trial's |a|, docs/twin.md)
    force_scale: float = 0.72
    # calibrated stroke-averaged moments [N m per rad or per unit A]:
    # (My/delta_s, My/A_s, Mx/delta_d, Mz/delta_d, Mx/A_d, Mz/A_d)
    effectiveness: tuple[float, ...] = (0.03, -0.03, 0.015, -0.004, -0.025, 0.0)
    # IMU position in the body frame relative to the inertia table's origin [m] (the paper: "near
    # the CG"); its lever arm adds w' x r + w x (w x r) to the measured specific force
    imu_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    data_dir: Path | None = None
    servo_calibration: ServoPair = field(default_factory=ServoPair)


class StrokeTracker:
    """Half-stroke timing and extremes of one wing from its actual motion.

    A reversal is detected when the stroke rate changes sign (with a small
    hysteresis). It yields the last downstroke and upstroke durations, the
    stroke extremes, hence the stroke offset delta_hat = (max + min) / 2,
    amplitude zeta_hat = (max - min) / 2, timing asymmetry
    A_hat = pi/4 (T_up - T_down) / (T_up + T_down) (inverting the paper's
    Methods "(ii) Linear stroke asymmetry"), and the phase within the
    current half stroke.
    """

    HYST = 0.3  # rad/s

    def __init__(self):
        self.reset()

    def reset(self):
        self.going_up = True
        self.t_rev = 0.0
        self.T_down = 0.5 / NOMINAL_FREQUENCY_HZ
        self.T_up = 0.5 / NOMINAL_FREQUENCY_HZ
        self.top = 0.0
        self.bottom = 0.0
        self.ext = 0.0
        self.active = False
        self.reversals = 0

    def update(self, t: float, phi: float, dphi: float) -> None:
        if self.going_up:
            if phi > self.ext:
                self.ext = phi
            if dphi < -self.HYST:
                self.going_up = False
                self.top = self.ext
                self.T_up = max(0.02, t - self.t_rev)
                self.t_rev = t
                self.reversals += 1
                self.ext = phi
        else:
            if phi < self.ext:
                self.ext = phi
            if dphi > self.HYST:
                self.going_up = True
                self.bottom = self.ext
                self.T_down = max(0.02, t - self.t_rev)
                self.t_rev = t
                self.reversals += 1
                self.ext = phi
        # flapping only while reversals keep coming
        self.active = (self.reversals >= 3 and self.amplitude > 0.05
                       and (t - self.t_rev) < 1.5 * max(self.T_up, self.T_down))

    @property
    def offset(self) -> float:
        return 0.5 * (self.top + self.bottom)

    @property
    def amplitude(self) -> float:
        return 0.5 * (self.top - self.bottom)

    @property
    def asymmetry(self) -> float:
        return math.pi / 4 * (self.T_up - self.T_down) / (self.T_up + self.T_down)

    def half_phase(self, t: float) -> float:
        """Fraction (0..1) of the current half stroke elapsed, from the last one's duration."""
        T = self.T_down if not self.going_up else self.T_up
        return min(1.0, (t - self.t_rev) / T)


def servo_step(angle: float, rate: float, target: float, p: PlantParams, dt: float) -> tuple[float, float]:
    """One step of the servo: first-order lag toward ``target`` with a rate limit.

    Returns (angle, rate). The lag is discretised exactly; the resulting rate
    is clipped to ``servo_rate_max``.
    """
    target = max(-p.servo_limit, min(p.servo_limit, target))
    new = target + (angle - target) * math.exp(-dt / p.servo_tau)
    delta = new - angle
    lim = p.servo_rate_max * dt
    if delta > lim:
        delta = lim
    elif delta < -lim:
        delta = -lim
    return angle + delta, delta / dt


# ----------------------------------------------------------------------------
# small vector helpers on tuples (faster than numpy for 3-vectors)


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rot(q):
    """Rotation matrix rows (body -> world) of quaternion q."""
    w, x, y, z = q
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


@dataclass
class PlantState:
    """Snapshot of the plant (all SI; world ENU, body FLU)."""

    t: float
    position: tuple[float, float, float]        # CG in world [m]
    velocity: tuple[float, float, float]        # CG velocity in world [m/s]
    quaternion: tuple[float, float, float, float]   # body -> world (w, x, y, z)
    omega: tuple[float, float, float]           # body rates [rad/s]
    euler: tuple[float, float, float]           # roll, pitch, yaw [rad]
    wing_angle: tuple[float, float]             # after servo dynamics [rad]
    wing_rate: tuple[float, float]
    specific_force: tuple[float, float, float]  # at the IMU, body axes [m/s^2]
    pitch_moment: float                         # external moment about CG, body y [N m]
    imu_position: tuple[float, float, float]    # IMU (body origin) in world [m]


_TABLE_CACHE: dict = {}


def nominal_wing_amplitude(p: PlantParams, command_rate_hz: float = 100.0) -> float:
    """Actual stroke amplitude [rad] of the servo+wing model under the nominal command.

    The rig profile belongs to the real wing motion at the nominal command,
    so U_0 (flapping force scale, support) is normalised with this amplitude:
    the nominal rhythm reproduces the profile and sigma = 1 exactly.
    """
    key = ('zeta', p.dt, p.servo_tau, p.servo_rate_max, p.servo_limit, p.wing_tau, command_rate_hz)
    if key in _TABLE_CACHE:
        return _TABLE_CACHE[key]
    horn = hrate = phi = 0.0
    lo = hi = 0.0
    target = 0.0
    n_cmd = max(1, int(round(1.0 / (command_rate_hz * p.dt))))
    steps = int(round(8.0 / NOMINAL_FREQUENCY_HZ / p.dt))
    for k in range(steps):
        if k % n_cmd == 0:
            target = -NOMINAL_AMPLITUDE_RAD * math.sin(2 * math.pi * NOMINAL_FREQUENCY_HZ * k * p.dt)
        horn, hrate = servo_step(horn, hrate, target, p, p.dt)
        phi += (p.dt / p.wing_tau) * (horn - phi)
        if k > steps // 2:
            lo, hi = min(lo, phi), max(hi, phi)
    _TABLE_CACHE[key] = 0.5 * (hi - lo)
    return _TABLE_CACHE[key]


class Plant:
    """The AirPulse robot: two servo-driven wings on a body with moving CG.

    Drive it with :meth:`set_servo_pulses` (PWM, as SERVO_CMD carries) or
    :meth:`set_wing_targets` (angles) and advance with :meth:`step`. The
    per-wing mass properties, angular-momentum coefficients and centres of
    pressure are tabulated over the flap angle at construction (0.0005 rad
    grid, nearest row) so that a step costs a few tens of us.
    """

    GRID_LO, GRID_HI, GRID_N = -1.6, 1.6, 6401

    def __init__(self, params: PlantParams | None = None):
        self.p = params or PlantParams()
        data = Path(self.p.data_dir) if self.p.data_dir else data_dir()
        self._data_dir = data
        self.inertia = InertiaTable(data / INERTIA_FILE)
        self.aero = AeroProfile(data / AERO_FILE)
        self.trackers = (StrokeTracker(), StrokeTracker())
        self.calibration = self.p.servo_calibration
        p = self.p
        c, s = math.cos(p.cant), math.sin(p.cant)
        # hinge axes a, span direction at phi = 0 (s0); up is a x s0 = +z for both
        self._axis = ((c, -s, 0.0), (-c, -s, 0.0))
        self._span0 = ((s, c, 0.0), (s, -c, 0.0))
        hx, hy, hz = p.hinge
        self._hinge = ((hx, abs(hy), hz), (hx, -abs(hy), hz))
        self._jw = p.wing_mass * p.wing_gyration_radius ** 2
        self._tables = (self._build_table(0), self._build_table(1))
        self._nominal_zeta = nominal_wing_amplitude(p)
        self._inv_h = (self.GRID_N - 1) / (self.GRID_HI - self.GRID_LO)
        # stroke-averaged inertia over the nominal sine stroke
        grid = NOMINAL_AMPLITUDE_RAD * np.sin(np.linspace(0.0, 2 * np.pi, 72, endpoint=False))
        self._inertia_mean = tuple(float(np.mean([self.inertia.value(n, g) for g in grid]))
                                   for n in ('Lxx', 'Lyy', 'Lzz'))
        self.reset()

    def _build_table(self, i: int) -> list[tuple[float, ...]]:
        """Per-wing rows over the flap-angle grid (see :meth:`_wing_row`), cached per geometry."""
        p = self.p
        key = (i, p.cant, p.hinge, p.wing_mass, p.wing_cg_radius, p.wing_gyration_radius, p.r2,
               p.cp_chord_x, p.mass, str(self._data_dir))
        tab = _TABLE_CACHE.get(key)
        if tab is None:
            tab = [self._wing_row(i, float(ph))
                   for ph in np.linspace(self.GRID_LO, self.GRID_HI, self.GRID_N)]
            _TABLE_CACHE[key] = tab
        return tab

    def _wing_row(self, i: int, ph: float) -> tuple[float, ...]:
        """One wing's share at flap angle ``ph``.

        0-5: half the table's CG_X, CG_Z, Ixx, Iyy, Izz, Ixz; 6-7: their
        phi-derivatives for CG_X, CG_Z; 8-9: the wing's CG_Y share and its
        derivative; 10-12: J a + m_w H x v, 13-15: m_w v (v = a x (c_w - H),
        the wing CG velocity per unit rate), so h_rel = sum phi' (A - G x V);
        16-18: centre of pressure in body coordinates.
        """
        p = self.p
        tb = self.inertia
        half = [0.5 * tb.value(n, ph) for n in ('CG_X', 'CG_Z', 'Lxx', 'Lyy', 'Lzz', 'Lxz')]
        d = []
        for n in ('CG_X', 'CG_Z'):
            acc = 0.0
            for cc in tb.dcoeffs[n]:
                acc = acc * ph + cc
            d.append(0.5 * acc)
        fm = p.wing_mass * p.wing_cg_radius * math.cos(p.cant) / p.mass
        sign = 1.0 if i == 0 else -1.0
        cgy = 0.5 * tb.cg_y + sign * fm * math.cos(ph)
        dcgy = -sign * fm * math.sin(ph)
        a = self._axis[i]
        s0 = self._span0[i]
        e = (math.cos(ph) * s0[0], math.cos(ph) * s0[1], math.cos(ph) * s0[2] + math.sin(ph))
        h = self._hinge[i]
        v = _cross(a, (p.wing_cg_radius * e[0], p.wing_cg_radius * e[1], p.wing_cg_radius * e[2]))
        hv = _cross(h, v)
        A = tuple(self._jw * a[k] + p.wing_mass * hv[k] for k in range(3))
        V = tuple(p.wing_mass * v[k] for k in range(3))
        cp = (h[0] + p.r2 * e[0] + p.cp_chord_x, h[1] + p.r2 * e[1], h[2] + p.r2 * e[2])
        return (*half, *d, cgy, dcgy, *A, *V, *cp)

    def _lookup(self, i: int, ph: float) -> tuple[float, ...]:
        """Nearest grid row (grid step 0.0005 rad = 0.03 deg)."""
        k = int((ph - self.GRID_LO) * self._inv_h + 0.5)
        if k < 0:
            k = 0
        elif k >= self.GRID_N:
            k = self.GRID_N - 1
        return self._tables[i][k]

    # -- state ---------------------------------------------------------------

    def reset(self, roll: float = 0.0, pitch: float = math.radians(-20.0), yaw: float = 0.0,
              position=(0.0, 0.0, 2.0), velocity=(0.0, 0.0, 0.0)) -> None:
        """Start at attitude ``roll/pitch/yaw`` [rad], wings neutral, body at rest."""
        self.t = 0.0
        self.q = euler_to_quat(roll, pitch, yaw)
        self.pos: tuple[float, float, float] = (float(position[0]), float(position[1]), float(position[2]))
        self.vel: tuple[float, float, float] = (float(velocity[0]), float(velocity[1]), float(velocity[2]))
        self.H = (0.0, 0.0, 0.0)
        self.phi = [0.0, 0.0]
        self.dphi = [0.0, 0.0]
        self.horn = [0.0, 0.0]
        self.horn_rate = [0.0, 0.0]
        self.target = [0.0, 0.0]
        self._pending: deque = deque()    # (due time, left, right): targets within servo_delay
        self.servo_work = [0.0, 0.0]      # cumulative |mechanical work| per servo [J]
        for tr in self.trackers:
            tr.reset()
        self._prev_cdot: tuple[float, float, float] | None = None
        self._prev_omega = None
        self.omega = (0.0, 0.0, 0.0)
        self.specific_force = (0.0, 0.0, G0)
        self.pitch_moment = 0.0
        self.force_body = (0.0, 0.0, 0.0)
        self.torque_body = (0.0, 0.0, 0.0)
        self.flap_force = (0.0, 0.0, 0.0)
        self.flap_torque = (0.0, 0.0, 0.0)
        self.fixed_body = False
        self._kinematics()

    def hold(self) -> None:
        """Clamp the body where it is (a hand holding the robot before the launch).

        The wings keep moving; the body neither rotates nor translates and the
        IMU feels gravity only. ``fixed_body = False`` releases it at rest.
        """
        self.fixed_body = True
        self.vel = (0.0, 0.0, 0.0)
        self.H = self.h_rel
        self.omega = (0.0, 0.0, 0.0)

    def set_servo_pulses(self, left_us: float, right_us: float) -> None:
        """Servo targets from PWM pulse widths [us] (SERVO_CMD)."""
        cal = self.calibration
        self.set_wing_targets(cal.pulse_to_angle(left_us, 0), cal.pulse_to_angle(right_us, 1))

    def set_wing_targets(self, left: float, right: float) -> None:
        """Servo targets as stroke angles [rad] (phi > 0 = wing up); they reach the servos
        ``servo_delay`` later (the next step when 0)."""
        if self.p.servo_delay > 0.0:
            self._pending.append((self.t + self.p.servo_delay, float(left), float(right)))
        else:
            self.target = [float(left), float(right)]

    # -- kinematics: mass properties, h_rel, omega -------------------------------

    def _kinematics(self):
        """CG, inertia, h_rel and omega = I^-1 (H - h_rel) for the current wing state."""
        L = self._lookup(0, self.phi[0])
        R = self._lookup(1, self.phi[1])
        self._rows = (L, R)
        cg = (L[0] + R[0], L[8] + R[8], L[1] + R[1])
        ixx, iyy, izz, ixz = L[2] + R[2], L[3] + R[3], L[4] + R[4], L[5] + R[5]
        dl, dr = self.dphi
        hx = hy = hz = 0.0
        for row, dph in ((L, dl), (R, dr)):
            if dph == 0.0:
                continue
            gv = _cross(cg, (row[13], row[14], row[15]))
            hx += dph * (row[10] - gv[0])
            hy += dph * (row[11] - gv[1])
            hz += dph * (row[12] - gv[2])
        self.h_rel = (hx, hy, hz)
        self.cg = cg
        Hx, Hy, Hz = self.H[0] - hx, self.H[1] - hy, self.H[2] - hz
        det = ixx * izz - ixz * ixz
        self.omega = ((izz * Hx - ixz * Hz) / det, Hy / iyy, (ixx * Hz - ixz * Hx) / det)

    # -- aerodynamics ----------------------------------------------------------

    def flapping_wrench(self, cg):
        """Flapping force (body) and its moment about ``cg`` from both wings.

        Each wing contributes half the rig profile at its own stroke phase,
        scaled by (U / U_0)^2 with U the half-stroke mean stroke speed
        2 zeta_hat / T_half (nominal 4 zeta_0 f_0), applied at its centre of
        pressure; plus the calibrated stroke-averaged control moments.
        """
        p = self.p
        prof = self.aero
        fx = fy = fz = 0.0
        mx = my = mz = 0.0
        u0 = 4.0 * self._nominal_zeta * NOMINAL_FREQUENCY_HZ
        for i in (0, 1):
            tr = self.trackers[i]
            if not tr.active:
                continue
            half = tr.half_phase(self.t)
            if tr.going_up:
                tau = prof.tau_top + 0.5 + 0.5 * half - p.aero_phase
                T_half = tr.T_up
            else:
                tau = prof.tau_top + 0.5 * half - p.aero_phase
                T_half = tr.T_down
            u = min(2.5, 2.0 * tr.amplitude / T_half / u0)
            scale = 0.5 * p.force_scale * u * u
            pfx, pfz = prof.at(tau)
            wx, wz = scale * pfx, scale * pfz
            wy = p.lateral_fraction * wz * (1.0 if i == 0 else -1.0)
            row = self._rows[i]
            rx, ry, rz = row[16] - cg[0], row[17] - cg[1], row[18] - cg[2]
            fx += wx
            fy += wy
            fz += wz
            mx += ry * wz - rz * wy
            my += rz * wx - rx * wz
            mz += rx * wy - ry * wx
        # calibrated stroke-averaged control moments from the tracked kinematics
        tl, trr = self.trackers
        if tl.active or trr.active:
            d_s = 0.5 * (tl.offset + trr.offset)
            d_d = 0.5 * (trr.offset - tl.offset)
            a_s = 0.5 * (tl.asymmetry + trr.asymmetry)
            a_d = 0.5 * (trr.asymmetry - tl.asymmetry)
            k = p.effectiveness
            mx += k[2] * d_d + k[4] * a_d
            my += k[0] * d_s + k[1] * a_s
            mz += k[3] * d_d + k[5] * a_d
        return (fx, fy, fz), (mx, my, mz)

    def _support_sigma(self) -> float:
        sig = 0.0
        u0 = 2.0 * self._nominal_zeta * NOMINAL_FREQUENCY_HZ
        for tr in self.trackers:
            if tr.active:
                u = min(2.5, 2.0 * tr.amplitude / (tr.T_up + tr.T_down) / u0)
                sig += 0.5 * u * u
        return sig

    def _air_wrench(self, R, v_body, cg):
        """Stroke-averaged support, drag and damping (body force, moment about ``cg``).

        Support: magnitude ``m g sigma - c_v v_z`` (sigma = mean (U/U_0)^2 of
        the flapping wings, 0 when parked), direction the world vertical tilted
        by ``support_roll_follow`` times the body roll (banked, not pitched
        lift), acting at the aerodynamic centre ``ac``. Drag: ``-drag * v``
        on the body x and y airspeed at ``drag_point``. Damping: ``-D H /
        I_mean`` on the total angular momentum, i.e. on the stroke-averaged
        body rate (the intra-stroke wing-body exchange is undamped).
        """
        p = self.p
        w, x, y, z = self.q
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        mag = p.support_gain * p.mass * G0 * self._support_sigma() - p.vertical_damping * self.vel[2]
        rr = p.support_roll_follow * roll
        srr = math.sin(rr)
        nw0, nw1, nw2 = math.sin(yaw) * srr, -math.cos(yaw) * srr, math.cos(rr)
        fs0 = mag * (R[0][0] * nw0 + R[1][0] * nw1 + R[2][0] * nw2)
        fs1 = mag * (R[0][1] * nw0 + R[1][1] * nw1 + R[2][1] * nw2)
        fs2 = mag * (R[0][2] * nw0 + R[1][2] * nw1 + R[2][2] * nw2)
        rx, ry, rz = p.ac[0] - cg[0], p.ac[1] - cg[1], p.ac[2] - cg[2]
        fd0, fd1 = -p.drag[0] * v_body[0], -p.drag[1] * v_body[1]
        dx, dy, dz = p.drag_point[0] - cg[0], p.drag_point[1] - cg[1], p.drag_point[2] - cg[2]
        d = p.rot_damping
        Im = self._inertia_mean
        H = self.H
        kr = p.pitch_damping_on_rate
        f = (fs0 + fd0, fs1 + fd1, fs2)
        m = (ry * fs2 - rz * fs1 - dz * fd1 - d[0] * H[0] / Im[0],
             rz * fs0 - rx * fs2 + dz * fd0 - (1.0 - kr) * d[1] * H[1] / Im[1] - kr * d[1] * self.omega[1],
             rx * fs1 - ry * fs0 + dx * fd1 - dy * fd0 - d[2] * H[2] / Im[2])
        return f, m

    # -- integration -----------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps of ``params.dt`` (explicit, momentum form)."""
        p = self.p
        dt = p.dt
        m = p.mass
        k_wing = dt / p.wing_tau
        trackers = self.trackers
        pending = self._pending
        for _ in range(n):
            while pending and pending[0][0] <= self.t + 1e-9:
                _, tl, tr_ = pending.popleft()
                self.target = [tl, tr_]
            # servos (lag + rate limit), then the wing assembly on its arm (lag)
            for i in (0, 1):
                self.horn[i], self.horn_rate[i] = servo_step(self.horn[i], self.horn_rate[i],
                                                             self.target[i], p, dt)
                rate = (self.horn[i] - self.phi[i]) / p.wing_tau
                # servo shaft load: wing inertia about the hinge + aerodynamic hinge moment
                torque = self._jw * (rate - self.dphi[i]) / dt + p.hinge_aero_coeff * rate * abs(rate)
                self.servo_work[i] += abs(torque * rate) * dt
                self.dphi[i] = rate
                self.phi[i] += k_wing * (self.horn[i] - self.phi[i])
                trackers[i].update(self.t, self.phi[i], rate)
            omega_old = self.omega
            self._kinematics()
            omega = self.omega
            cg = self.cg
            R = _rot(self.q)
            vel = self.vel
            v_body = (R[0][0] * vel[0] + R[1][0] * vel[1] + R[2][0] * vel[2],
                      R[0][1] * vel[0] + R[1][1] * vel[1] + R[2][1] * vel[2],
                      R[0][2] * vel[0] + R[1][2] * vel[1] + R[2][2] * vel[2])
            ff, fm = self.flapping_wrench(cg)
            af, am = self._air_wrench(R, v_body, cg)
            F = (ff[0] + af[0], ff[1] + af[1], ff[2] + af[2])
            M = (fm[0] + am[0], fm[1] + am[1], fm[2] + am[2])
            self.force_body = F
            self.torque_body = M
            self.flap_force = ff
            self.flap_torque = fm
            self.pitch_moment = M[1]
            self.t += dt
            if self.fixed_body:
                self.H = self.h_rel  # body clamped: no rotation, no translation
                self.omega = (0.0, 0.0, 0.0)
                self.vel = (0.0, 0.0, 0.0)
                # the IMU of a body held still feels gravity only: R^T (0, 0, g)
                self.specific_force = (G0 * R[2][0], G0 * R[2][1], G0 * R[2][2])
                self._prev_cdot = None
                continue
            # angular momentum about the CG, body frame: dH/dt = tau - omega x H
            H = self.H
            wx, wy, wz = omega
            self.H = (H[0] + dt * (M[0] - (wy * H[2] - wz * H[1])),
                      H[1] + dt * (M[1] - (wz * H[0] - wx * H[2])),
                      H[2] + dt * (M[2] - (wx * H[1] - wy * H[0])))
            # translation of the CG (world)
            ax = (R[0][0] * F[0] + R[0][1] * F[1] + R[0][2] * F[2]) / m
            ay = (R[1][0] * F[0] + R[1][1] * F[1] + R[1][2] * F[2]) / m
            az = (R[2][0] * F[0] + R[2][1] * F[1] + R[2][2] * F[2]) / m - G0
            if p.ground and self.pos[2] <= 0.0 and az <= 0.0:
                # resting on the flat ground at z = 0: its reaction (world up) stops the fall
                # and the horizontal motion, and the accelerometer feels it
                n_up = -az * m
                F = (F[0] + n_up * R[2][0], F[1] + n_up * R[2][1], F[2] + n_up * R[2][2])
                ax = ay = az = 0.0
                vel = (0.0, 0.0, 0.0)
            vel = (vel[0] + dt * ax, vel[1] + dt * ay, vel[2] + dt * az)
            pos = (self.pos[0] + dt * vel[0], self.pos[1] + dt * vel[1], self.pos[2] + dt * vel[2])
            if p.ground and pos[2] < 0.0:     # flat ground at z = 0: no penetration
                pos = (pos[0], pos[1], 0.0)
                vel = (vel[0], vel[1], max(0.0, vel[2]))
            self.vel = vel
            self.pos = pos
            # attitude
            qw, qx, qy, qz = self.q
            hdt = 0.5 * dt
            qw, qx, qy, qz = (qw + hdt * (-qx * wx - qy * wy - qz * wz),
                              qx + hdt * (qw * wx + qy * wz - qz * wy),
                              qy + hdt * (qw * wy - qx * wz + qz * wx),
                              qz + hdt * (qw * wz + qx * wy - qy * wx))
            nq = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            self.q = (qw * nq, qx * nq, qy * nq, qz * nq)
            # specific force at the IMU, rho = imu_offset - c (c the CG in the body):
            # f = F/m + w' x rho + w x (w x rho) + 2 w x rho' + rho'', rho' = -c'
            # (tests/cores/test_plant.py checks it against the IMU point's kinematics)
            L, Rr = self._rows
            dl, dr = self.dphi
            cdot = (L[6] * dl + Rr[6] * dr, L[9] * dl + Rr[9] * dr, L[7] * dl + Rr[7] * dr)
            pc = self._prev_cdot
            self._prev_cdot = cdot
            if pc is None:
                self.specific_force = (F[0] / m, F[1] / m, F[2] / m)
                continue
            inv = 1.0 / dt
            cdd = ((cdot[0] - pc[0]) * inv, (cdot[1] - pc[1]) * inv, (cdot[2] - pc[2]) * inv)
            wd = ((wx - omega_old[0]) * inv, (wy - omega_old[1]) * inv, (wz - omega_old[2]) * inv)
            io = p.imu_offset
            rho = (io[0] - cg[0], io[1] - cg[1], io[2] - cg[2])
            t1 = _cross(wd, rho)
            t2 = _cross(omega, _cross(omega, rho))
            t3 = _cross(omega, cdot)      # rho' = -cdot
            self.specific_force = (F[0] / m + t1[0] + t2[0] - 2 * t3[0] - cdd[0],
                                   F[1] / m + t1[1] + t2[1] - 2 * t3[1] - cdd[1],
                                   F[2] / m + t1[2] + t2[2] - 2 * t3[2] - cdd[2])

    # -- outputs -----------------------------------------------------------------

    @property
    def pitch(self) -> float:
        """Body pitch [rad] (REP 103, positive nose down)."""
        w, x, y, z = self.q
        return math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))

    def servo_power_estimate(self) -> float:
        """Mean servo power [W] of the sim_sensors power model over the last cycle."""
        from airpulse_bridge.sim.sensors import PowerModel
        return PowerModel().mean_power_of(self)

    def state(self) -> PlantState:
        R = _rot(self.q)
        c = self.cg
        imu = tuple(self.pos[k] - (R[k][0] * c[0] + R[k][1] * c[1] + R[k][2] * c[2]) for k in range(3))
        return PlantState(
            t=self.t, position=self.pos, velocity=self.vel, quaternion=self.q, omega=self.omega,
            euler=quat_to_euler(*self.q), wing_angle=(self.phi[0], self.phi[1]),
            wing_rate=(self.dphi[0], self.dphi[1]), specific_force=self.specific_force,
            pitch_moment=self.pitch_moment, imu_position=imu)

    def cycle_average_wrench(self, left_cmd, right_cmd, frequency_hz: float = NOMINAL_FREQUENCY_HZ,
                             cycles: int = 4, command_rate_hz: float = 100.0):
        """Cycle-averaged (force, moment about the CG) on a clamped body, as the rig.

        ``left_cmd(t)``/``right_cmd(t)`` give each wing's commanded angle [rad];
        they are sampled at ``command_rate_hz``. The first cycle is discarded.
        """
        import copy
        saved = copy.deepcopy((self.fixed_body, self.t, self.phi, self.dphi, self.horn, self.horn_rate,
                               self.H, self.vel, self.trackers, self.target, self._pending))
        self.fixed_body = True
        self.vel = (0.0, 0.0, 0.0)
        dt = self.p.dt
        T = 1.0 / frequency_hz
        t = 0.0
        next_cmd = 0.0
        acc_f = np.zeros(3)
        acc_m = np.zeros(3)
        n = 0
        while t < (cycles + 2) * T:
            if t >= next_cmd - 1e-12:
                self.set_wing_targets(left_cmd(t), right_cmd(t))
                next_cmd += 1.0 / command_rate_hz
            self.step()
            t += dt
            if t >= 2 * T:
                acc_f += self.flap_force
                acc_m += self.flap_torque
                n += 1
        (self.fixed_body, self.t, self.phi, self.dphi, self.horn, self.horn_rate,
         self.H, self.vel, self.trackers, self.target, self._pending) = saved
        self._kinematics()
        return acc_f / n, acc_m / n


def star_phase_command(zeta: float, delta: float, A: float, f: float):
    """A reference STAR command in up-positive angles, ``y = delta - zeta sin(omega)``.

    ``omega' = pi f / (0.5 - A cos omega)`` (paper Eq. S3M; omega = 0 at
    mid-downstroke, so A > 0 = faster downstroke), written with the stack's
    up-positive sign as ``airpulse_cpg.star`` does; exact phase for constant
    A on a fine grid. Returns a function of time. For tests and calibration.
    """
    n = 4000
    om = np.linspace(0.0, 2 * np.pi, n + 1)
    p = 0.5 - A * np.cos(om)
    dt_dom = p / (np.pi * f)
    tt = np.concatenate([[0.0], np.cumsum(0.5 * (dt_dom[1:] + dt_dom[:-1]) * (om[1] - om[0]))])
    T = tt[-1]

    def cmd(t: float) -> float:
        k, r = divmod(t, T)
        w = float(np.interp(r, tt, om))
        return delta - zeta * math.sin(w)
    return cmd
