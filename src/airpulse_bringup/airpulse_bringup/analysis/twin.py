"""The simulated flight in-process, without ROS: the twin that ``airpulse calibrate`` fits.

One closed loop per 10 ms, as the ``airpulse sim`` graph runs it in lockstep (config/sim.yaml):
the plant (:class:`~airpulse_bridge.sim.plant.Plant`, 2 ms steps) and its IMU model
(:class:`~airpulse_bridge.sim.sensors.Imu`, 100 Hz) -> the estimator core
(:class:`~airpulse_estimator.madgwick.AttitudeEstimator`: Madgwick gain 0.1, RLS at 3.25 Hz with
forgetting 0.97 on the CPG phase) -> the attitude control law
(:class:`~airpulse_controller.control_law.AttitudeControlLaw`, the trial's gains, derivative
cutoff 2 Hz) -> the STAR CPG (:class:`~airpulse_cpg.star.StarCpg`, extended law, 100 Hz) ->
servo pulses (the CPG's default calibration) -> the plant, whose command reaches it one IMU
period after the sample it reflects. Hand launch as the simulated board: the robot is held at the
initial pitch, the estimator settles for ``settle_s`` with the wings parked, the controller arms
at t = 0 and the body is released ``launch_delay_s`` (0.5 s) later.

:data:`PARAMETERS` names the plant's uncertain parameters with their physical bounds; a
parameter dict maps some of them to values (the rest keep the plant's defaults).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from airpulse_bridge.sim.plant import Plant, PlantParams
from airpulse_bridge.sim.sensors import Imu, PowerModel

__all__ = ['PARAMETERS', 'Parameter', 'TwinFlight', 'fly', 'plant_params']

DT = 0.01


@dataclass(frozen=True)
class Parameter:
    """One uncertain parameter of the plant: name, meaning and unit, physical bounds."""

    name: str
    meaning: str
    low: float
    high: float

    def default(self, p: PlantParams) -> float:
        return _get(p, self.name)


#: The calibrated parameters (module docstring of airpulse_bridge.sim.plant for their models).
PARAMETERS: tuple[Parameter, ...] = (
    Parameter('eff_pitch_offset', 'stroke-averaged pitch moment per symmetric offset My/delta_s [N m/rad] '
              '(rig: ~21 mN m over +-15 deg, i.e. ~0.04)', 0.005, 0.08),
    Parameter('eff_pitch_star', 'pitch moment per symmetric STAR My/A_s [N m] '
              '(rig: ~15 mN m over +-0.3)', -0.08, -0.005),
    Parameter('rot_damping_pitch', 'body pitch damping on the stroke-averaged rate D_y [N m s]',
              1.0e-3, 1.5e-2),
    Parameter('servo_tau', 'servo first-order lag [s] (D30T-class: 5..60 ms)', 0.005, 0.06),
    Parameter('servo_rate_max', 'servo rate limit [rad/s] (no-load 0.042 s/60 deg = 25; loaded 8..40)',
              8.0, 40.0),
    Parameter('cg_offset_x', 'CG ahead of its tabulated position, relative to the support point [m] '
              '(+-20 mm: battery and board placement)', -0.02, 0.02),
    Parameter('cg_offset_z', 'CG above its tabulated position, relative to the support point [m] '
              '(+-15 mm: battery and board height; sets the pendulum stiffness m g h)', -0.015, 0.015),
    Parameter('hinge_aero_coeff', 'aerodynamic hinge moment k phi\'|phi\'| of the servo load [N m s^2]',
              0.4e-4, 3.0e-4),
    Parameter('force_scale', 'flapping force over the clamped rig\'s profile [-] (free body: the '
              'undulating fuselage changes the wings\' airflow; 0.5..1.2)', 0.5, 1.2),
    Parameter('imu_offset_x', 'IMU ahead of the inertia table\'s origin [m] (board placement: +-30 mm)',
              -0.03, 0.03),
    Parameter('imu_offset_z', 'IMU above the inertia table\'s origin [m] (+-30 mm)', -0.03, 0.03),
    Parameter('imu_mount_pitch_deg', 'IMU board pitched on the body about y [deg] (mounting)', -10.0, 10.0),
    Parameter('accel_bias_x', 'accelerometer x offset [m/s^2] (ICM-42688-P: +-50 mg)', -0.5, 0.5),
    Parameter('servo_delay_s', 'transport delay of the servo command under aerodynamic load [s] (0..150 ms: '
              'the real body motion trails the logged command by ~0.1 s more than the twin\'s)', 0.0, 0.15),
    Parameter('aero_phase', 'the rig\'s force profile behind the wing\'s rigid motion [cycles] (compliant '
              'wing; the profile\'s phase origin is assumed: +-0.25)', -0.25, 0.25),
    Parameter('pitch_damping_on_rate', 'share of the pitch damping D_y on the body rate (intra-stroke) '
              'instead of the stroke-averaged rate H/I [-]', 0.0, 1.0),
    Parameter('release_delay_s', 'the hand lets go this long after the first flapping pulse [s] '
              '(the replay\'s alignment, not the plant)', 0.0, 0.5),
)
BY_NAME = {p.name: p for p in PARAMETERS}
_SENSOR = ('imu_mount_pitch_deg', 'accel_bias_x', 'release_delay_s')
_SENSOR_DEFAULTS = {'release_delay_s': 0.5}


def _get(p: PlantParams | None, name: str) -> float:
    if name in _SENSOR:
        return _SENSOR_DEFAULTS.get(name, 0.0)
    p = p or PlantParams()
    return {'eff_pitch_offset': p.effectiveness[0], 'eff_pitch_star': p.effectiveness[1],
            'rot_damping_pitch': p.rot_damping[1], 'servo_tau': p.servo_tau,
            'servo_rate_max': p.servo_rate_max, 'cg_offset_x': -p.ac[0] + PlantParams().ac[0],
            'cg_offset_z': -p.ac[2] + PlantParams().ac[2],
            'hinge_aero_coeff': p.hinge_aero_coeff, 'force_scale': p.force_scale,
            'servo_delay_s': p.servo_delay, 'aero_phase': p.aero_phase,
            'pitch_damping_on_rate': p.pitch_damping_on_rate,
            'imu_offset_x': p.imu_offset[0],
            'imu_offset_z': p.imu_offset[2]}[name]


def plant_params(values: dict[str, float], base: PlantParams | None = None) -> PlantParams:
    """``base`` (the plant's defaults) with the named plant parameters of ``values`` set.

    A CG ahead by ``cg_offset_x`` is the support point (``ac``) and drag point that much behind
    it, the CG-relative geometry of the support moment (the inertia table stays as measured).
    """
    p = base or PlantParams()
    for name, v in values.items():
        if name not in BY_NAME:
            raise ValueError(f'unknown parameter {name!r}; known: {", ".join(BY_NAME)}')
        b = BY_NAME[name]
        if not (b.low <= v <= b.high) or not math.isfinite(v):
            raise ValueError(f'{name} = {v!r} outside its physical bounds [{b.low}, {b.high}]')
    eff = list(p.effectiveness)
    rot = list(p.rot_damping)
    kw = {}
    if 'eff_pitch_offset' in values:
        eff[0] = values['eff_pitch_offset']
    if 'eff_pitch_star' in values:
        eff[1] = values['eff_pitch_star']
    if 'rot_damping_pitch' in values:
        rot[1] = values['rot_damping_pitch']
    for name in ('servo_tau', 'servo_rate_max', 'hinge_aero_coeff', 'force_scale', 'aero_phase',
                 'pitch_damping_on_rate'):
        if name in values:
            kw[name] = float(values[name])
    if 'servo_delay_s' in values:
        kw['servo_delay'] = float(values['servo_delay_s'])
    if 'imu_offset_x' in values or 'imu_offset_z' in values:
        kw['imu_offset'] = (float(values.get('imu_offset_x', p.imu_offset[0])), p.imu_offset[1],
                            float(values.get('imu_offset_z', p.imu_offset[2])))
    dx = float(values['cg_offset_x']) - _get(p, 'cg_offset_x') if 'cg_offset_x' in values else 0.0
    dz = float(values['cg_offset_z']) - _get(p, 'cg_offset_z') if 'cg_offset_z' in values else 0.0
    if dx or dz:
        kw['ac'] = (p.ac[0] - dx, p.ac[1], p.ac[2] - dz)
        kw['drag_point'] = (p.drag_point[0] - dx, p.drag_point[1], p.drag_point[2] - dz)
    return replace(p, effectiveness=tuple(eff), rot_damping=tuple(rot), **kw)


@dataclass
class TwinFlight:
    """The twin's flight on a 100 Hz grid, t from arming [s]; what the board would log."""

    t: np.ndarray
    pitch_ref: np.ndarray      # [rad]
    pitch: np.ndarray          # Madgwick pitch [rad] (REP 103)
    pitch_slow: np.ndarray     # RLS slow pitch [rad]
    true_pitch: np.ndarray     # the plant's [rad]
    accel: np.ndarray          # measured body specific force [m/s^2] (N, 3)
    power: np.ndarray          # electrical servo power [W] (held at 20 Hz)
    command: np.ndarray        # pitch command (delta_s [rad] or A_s)
    servo_left: np.ndarray     # left stroke command [rad], up positive (the wingbeat's clock)


def fly(reference, duration_s: float, *, channel: str = 'offset', gains=(0.6, 0.45, 0.05),
        values: dict[str, float] | None = None, initial_pitch_deg: float = -34.0, settle_s: float = 1.0,
        launch_delay_s: float = 0.5, seed: int = 0, base: PlantParams | None = None,
        integral_limit_deg: float = 0.0, delta_s_max_deg: float = 15.0) -> TwinFlight:
    """Fly ``reference(t) -> pitch [rad]`` for ``duration_s`` after arming (module docstring)."""
    from airpulse_controller.allocation import AllocationConfig, Bounds
    from airpulse_controller.control_law import AttitudeControlLaw
    from airpulse_controller.pid import PidGains
    from airpulse_cpg import servo
    from airpulse_cpg.star import StarCpg
    from airpulse_estimator.madgwick import AttitudeEstimator

    values = dict(values or {})
    plant = Plant(plant_params({k: v for k, v in values.items() if k not in _SENSOR}, base))
    mount = math.radians(values.get('imu_mount_pitch_deg', 0.0))
    cm, sm = math.cos(mount), math.sin(mount)
    bias_x = values.get('accel_bias_x', 0.0)
    launch_delay_s = values.get('release_delay_s', launch_delay_s)
    plant.reset(pitch=math.radians(initial_pitch_deg))
    imu = Imu(100.0, seed=seed)
    power_model = PowerModel(seed=seed)
    est = AttitudeEstimator(gain=0.1, constant_dt=DT, rls_frequency_hz=3.25, rls_forgetting=0.97)
    star_a_per_deg = 0.015
    law = AttitudeControlLaw(PidGains(*gains), PidGains(0.15, 0.0, 0.0),
                             AllocationConfig(channel=channel, star_a_per_deg=star_a_per_deg,
                                              bounds=Bounds(delta_s=(-math.radians(delta_s_max_deg),
                                                                     math.radians(delta_s_max_deg)))),
                             derivative_cutoff_hz=2.0,
                             pitch_integral_limit=math.radians(integral_limit_deg) if integral_limit_deg > 0
                             else math.inf)
    cpg = StarCpg(100.0, 3.25, 0.0, law='extended', cutoff_hz=2.0, offset_rate_max=math.pi,
                  amplitude_rate_max=math.pi, frequency_rate_max=5.0)
    left_cal, right_cal = servo.LEFT_DEFAULT, servo.RIGHT_DEFAULT
    per = max(1, int(round(DT / plant.p.dt)))
    n_settle, n = int(round(settle_s / DT)), int(round(duration_s / DT))
    rows = np.empty((n, 7))
    accel = np.empty((n, 3))
    power = np.empty(n)
    watts = 2 * power_model.idle_current * power_model.rail_voltage
    pulses = (left_cal.neutral_us, right_cal.neutral_us)
    for k in range(-n_settle, n):
        t = k * DT
        armed = k >= 0
        if not armed or t < launch_delay_s - 1e-9:
            plant.hold()
        else:
            plant.fixed_body = False
        plant.set_servo_pulses(*pulses)
        for _ in range(per):
            plant.step()
            imu.accumulate(plant.specific_force, plant.omega)
        s = imu.sample(plant.t)
        ax, ay, az = s.accel
        gx, gy, gz = s.gyro
        a = (cm * ax - sm * az + bias_x, ay, sm * ax + cm * az)     # the board pitched by `mount`
        g = (cm * gx - sm * gz, gy, sm * gx + cm * gz)
        est.update(plant.t, g, a, phase=cpg.left.phase if armed else None)
        if power_model.due(plant.t):
            v, cur = power_model.sample(plant.t, plant.servo_work)
            watts = v * (cur[0] + cur[1])
        if not armed:
            continue
        ref = reference(t)
        step = law.step(ref, est.pitch_slow, 0.0, 0.0, DT, track_yaw=False)
        c = step.command
        cpg.set(delta_left=c.delta_left, delta_right=c.delta_right, a_left=c.a_left, a_right=c.a_right,
                amplitude_rad=c.amplitude, frequency_hz=c.frequency)
        yl, yr = cpg.step()
        pulses = (left_cal.angle_to_pulse(yl)[0], right_cal.angle_to_pulse(yr)[0])
        rows[k] = (t, ref, est.pitch, est.pitch_slow, plant.pitch, c.pitch_command, yl)
        accel[k] = a
        power[k] = watts
    return TwinFlight(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4], accel, power, rows[:, 5],
                      rows[:, 6])
