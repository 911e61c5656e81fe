"""Reader for the robot's legacy ground-station CSV (no ROS, no pandas).

The paper's ground station (paper Results "Demonstration of undulatory free
flight"; a real log ships as ``examples/flight_logs/``) wrote one CSV per flight in
which every signal ``NAME`` is a pair of columns ``NAME_x`` (receive time,
milliseconds since the Unix epoch) and ``NAME_y`` (the value, in the units the
board logged). Rows are ~10 ms apart, some cells are blank, and the first row
is a start-up artefact. See ``examples/flight_logs/README.md``. A log
compressed with gzip (``*.csv.gz``) is read as it is.

The board is mounted rotated in the body. This module keeps the raw signals
untouched in :attr:`LegacyLog.signals` and offers helpers that apply the
documented mounting and convert to SI / REP 103 (body FLU, radians). The
mapping is spelled out in :data:`MOUNTING_NOTE`, which importers print.

Mounting (from the authors' own analysis script, checked on the data):

* accelerometer and gyro body axes: forward = -``ay``, left = ``ax``,
  up = ``az``; i.e. the board's x axis points to the body's left and its y
  axis to the body's rear (a +90 deg yaw of the board relative to the body).
* ``roll_6`` (the board's roll, a right-handed rotation about its x axis =
  body left) IS the body pitch, sign unchanged (positive = nose down, REP 103).
* ``pitch_6`` (the board's pitch, a right-handed rotation about its y axis =
  body rear) is MINUS the body roll: a right-handed rotation about body +x
  (forward) is a rotation about the board's -y. Checked on
  ``pitch_offset_trial2.csv``: the accelerometer roll ``atan2(ax, az)``
  follows ``-pitch_6``. Hence ``body_roll = -pitch_6``.
* ``LRS_pitch`` is the board's RLS slow body pitch (sign unchanged);
  ``LRS_roll`` is minus the slow body roll (the board ran RLS on
  ``pitch_6``), hence ``rls_roll = -LRS_roll``.
"""

from __future__ import annotations

import csv
import gzip
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airpulse_bringup.analysis.errors import AnalysisError

G0 = 9.80665
"""Standard gravity (m/s^2) used to convert the logged accelerometer (g)."""

GYRO_SATURATION_DEG_S = 327.0
"""The legacy telemetry encodes the gyro as int16/100, so it clips near
+-327.67 deg/s although the IMU measures +-2000 deg/s. Samples at or beyond
this magnitude are reported by :meth:`LegacyLog.gyro_saturated`."""

GYRO_WRAP_DEG_S = 655.36
"""Period of the legacy gyro telemetry's int16 wrap-around (2**16 centi-deg/s)."""

IMU_SIGNALS = ('ax', 'ay', 'az', 'wx', 'wy', 'wz')

PARKED_US = (1400.0, 1600.0)
"""The legacy servos' parked (neutral) pulses ``pwm1``/``pwm2`` [us] (airpulse_cpg.servo defaults)."""

FLAPPING_US = 50.0
"""A pulse this far from its parked value [us]: the wings are driven."""

MOUNTING_NOTE = (
    'legacy mounting applied (examples/flight_logs/README.md): body forward = -ay, left = ax, up = az '
    '(accel g -> m/s^2, gyro deg/s -> rad/s; legacy gyro telemetry is limited to +-327 deg/s and '
    'wraps modulo 655.36 deg/s beyond it); '
    'body pitch = roll_6 (REP 103, + = nose down, unchanged); body roll = -pitch_6; '
    'slow pitch = LRS_pitch; slow roll = -LRS_roll; degrees -> radians.'
)


@dataclass
class LegacyLog:
    """A parsed legacy ground-station log.

    ``signals[name] = (t_s, y)``: receive time in seconds since the Unix epoch
    and the value as logged (float64 arrays), blanks dropped per signal and
    the first (start-up) row dropped. ``names`` lists the signal names in
    file order. The raw table is kept row-aligned in ``_times``/``_values``
    (NaN for a blank) so that the IMU helpers return samples of the same rows.
    """

    path: Path
    names: list[str]
    signals: dict[str, tuple[np.ndarray, np.ndarray]]
    _times: np.ndarray = field(repr=False)   # (rows, signals) ms, NaN = blank
    _values: np.ndarray = field(repr=False)  # (rows, signals) as logged, NaN = blank
    _nonfinite: np.ndarray | None = field(default=None, repr=False)  # (rows, signals) a NaN/inf cell
    first_line: int = 2
    """File line number (1-based) of the first kept data row."""

    # ------------------------------------------------------------------ raw access
    def flapping_interval(self) -> tuple[float, float]:
        """(first, last) receive time [s] of a servo pulse away from its parked value: the flight.
        AnalysisError if the servos never leave them."""
        t1, p1 = self.signal('pwm1')
        t2, p2 = self.signal('pwm2')
        active = np.r_[t1[np.abs(p1 - PARKED_US[0]) > FLAPPING_US],
                       t2[np.abs(p2 - PARKED_US[1]) > FLAPPING_US]]
        if not len(active):
            raise AnalysisError(f'{self.path}: the servos never leave their parked pulses: no flight')
        return float(active.min()), float(active.max())

    def signal(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, y)`` of one signal; a clear KeyError if the log lacks it."""
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f'{self.path}: no signal {name!r} (has: {", ".join(self.names)})') from None

    def _col(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f'{self.path}: no signal {name!r} (has: {", ".join(self.names)})') from None

    def imu_row_mask(self) -> np.ndarray:
        """Boolean mask over kept rows: True where all of ax..wz are present."""
        cols = [self._col(n) for n in IMU_SIGNALS]
        return np.all(np.isfinite(self._values[:, cols]), axis=1) & np.isfinite(self._times[:, cols[0]])

    def nonfinite_cells(self) -> dict[str, int]:
        """NaN/inf value cells per signal (kept rows; treated as blanks), only the non-zero ones."""
        if self._nonfinite is None:
            return {}
        counts = np.count_nonzero(self._nonfinite, axis=0)
        return {name: int(n) for name, n in zip(self.names, counts, strict=True) if n}

    def imu_rows_nonfinite(self) -> int:
        """Rows whose IMU sample is incomplete because of a NaN/inf cell (not a blank)."""
        if self._nonfinite is None:
            return 0
        cols = [self._col(n) for n in IMU_SIGNALS]
        return int(np.count_nonzero(np.any(self._nonfinite[:, cols], axis=1)))

    @property
    def rows(self) -> int:
        """Number of complete IMU rows (all of ax, ay, az, wx, wy, wz present)."""
        return int(np.count_nonzero(self.imu_row_mask()))

    def _imu(self, names: tuple[str, str, str]) -> tuple[np.ndarray, np.ndarray]:
        mask = self.imu_row_mask()
        t_s = self._times[mask, self._col(names[0])] / 1000.0
        raw = self._values[np.ix_(mask, np.array([self._col(n) for n in names]))]
        return t_s, raw

    # ------------------------------------------------------------------ body-frame helpers
    def imu_time_s(self) -> np.ndarray:
        """Receive time (s since epoch) of each complete IMU row (``ax_x``)."""
        return self._imu(('ax', 'ay', 'az'))[0]

    def body_accel_mps2(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, a)``: accelerometer in body FLU, m/s^2, shape (N, 3), complete IMU rows.

        forward = -ay, left = ax, up = az (at rest level: about (0, 0, +9.81)).
        """
        t_s, raw = self._imu(('ax', 'ay', 'az'))
        return t_s, np.column_stack((-raw[:, 1], raw[:, 0], raw[:, 2])) * G0

    def body_gyro_rad_s(self, unwrap: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, w)``: gyro in body FLU, rad/s, shape (N, 3), same rows as the accel.

        Same axis mapping as the accelerometer. The flight-log README says the
        legacy telemetry saturates the gyro near +-327 deg/s; on
        ``pitch_offset_trial2.csv`` it actually WRAPS (int16 overflow of
        centi-deg/s, period :data:`GYRO_WRAP_DEG_S` = 655.36 deg/s): the
        body-pitch rate (``wx``) jumps by ~655 deg/s 250+ times in 20 s while
        ``roll_6`` moves smoothly, and unwrapping raises its correlation with
        d(roll_6)/dt from 0.15 to 0.98. With ``unwrap=True`` each sample is
        moved by the multiple of 655.36 deg/s that brings it closest to the
        time derivative of the onboard 6-axis angle about the same body axis
        (pitch: ``roll_6``, roll: ``-pitch_6``, yaw: ``yaw_6``); without it the
        values are as logged (mapped and converted only).
        """
        t_s, raw = self._imu(('wx', 'wy', 'wz'))
        body = np.column_stack((-raw[:, 1], raw[:, 0], raw[:, 2]))
        if unwrap:
            body = body.copy()
            for axis, (name, sign) in enumerate((('pitch_6', -1.0), ('roll_6', 1.0), ('yaw_6', 1.0))):
                tt, angle = self.signal(name)
                if len(tt) < 2 or len(t_s) < 2:
                    continue
                angle = np.unwrap(sign * angle, period=360.0)
                rate = np.gradient(np.interp(t_s, tt, angle), t_s)
                body[:, axis] += GYRO_WRAP_DEG_S * np.round((rate - body[:, axis]) / GYRO_WRAP_DEG_S)
        return t_s, np.radians(body)

    def gyro_saturated(self) -> np.ndarray:
        """Boolean per complete IMU row: any gyro axis at or beyond the telemetry limit."""
        _, raw = self._imu(('wx', 'wy', 'wz'))
        return np.any(np.abs(raw) >= GYRO_SATURATION_DEG_S, axis=1)

    def _deg_signal(self, name: str, sign: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        t_s, y = self.signal(name)
        return t_s, sign * np.radians(y)

    def body_pitch_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """Onboard 6-axis body pitch (rad, + = nose down, REP 103) = ``roll_6``."""
        return self._deg_signal('roll_6')

    def body_roll_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """Onboard 6-axis body roll (rad, REP 103 about body +x) = ``-pitch_6``.

        The board's pitch is a right-handed rotation about its y axis, which
        points to the body's rear, so body roll is its negative (matches the
        accelerometer roll ``atan2(ax, az)`` on the example flight log).
        """
        return self._deg_signal('pitch_6', -1.0)

    def rls_pitch_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """The board's RLS slow body pitch (rad) = ``LRS_pitch``."""
        return self._deg_signal('LRS_pitch')

    def rls_roll_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """The board's RLS slow body roll (rad) = ``-LRS_roll``."""
        return self._deg_signal('LRS_roll', -1.0)


def is_legacy_csv(path: str | Path) -> bool:
    """Whether ``path`` names a legacy log file (``*.csv``, or gzip-compressed ``*.csv.gz``)."""
    name = Path(path).name.lower()
    return name.endswith('.csv') or name.endswith('.csv.gz')


def example_log() -> Path:
    """The real flight log shipped with the repository (paper Fig. 5F; see
    ``examples/flight_logs/README.md``): offset channel, pitch steps, ~20 s."""
    return Path(__file__).resolve().parents[4] / 'examples' / 'flight_logs' / 'pitch_offset_trial2.csv.gz'


def _parse_float(text: str, path: Path, line: int, column: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise AnalysisError(f'{path}:{line}: column {column!r}: not a number: {text!r}') from None


def read_legacy_csv(path: str | Path, drop_first_row: bool = True) -> LegacyLog:
    """Parse a legacy ground-station CSV into a :class:`LegacyLog`.

    Rules (each violation raises :class:`AnalysisError` naming the line):
    the header is ``NAME_x, NAME_y`` pairs; every data row has the header's
    number of fields (an entirely blank line is skipped); a cell is blank or
    a number; in a pair both cells are blank or both present; times are
    finite. A non-finite value (``nan``/``inf``) is treated as a blank and
    counted (:meth:`LegacyLog.nonfinite_cells`).
    The first data row (the start-up artefact) is dropped unless
    ``drop_first_row`` is False.
    """
    path = Path(path)
    try:
        if path.suffix == '.gz':
            handle = gzip.open(path, 'rt', newline='', encoding='utf-8-sig')
        else:
            handle = open(path, newline='', encoding='utf-8-sig')
    except OSError as exc:
        raise AnalysisError(f'{path}: cannot open: {exc.strerror}') from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = next(reader)
        except StopIteration:
            raise AnalysisError(f'{path}:1: empty file (no header)') from None
        except csv.Error as exc:
            raise AnalysisError(f'{path}:1: {exc}') from None
        except (OSError, EOFError, UnicodeDecodeError) as exc:   # a corrupt .gz, not text
            raise AnalysisError(f'{path}: cannot read: {exc}') from None
        header = [h.strip() for h in header]
        if len(header) < 2 or len(header) % 2:
            raise AnalysisError(f'{path}:1: header must be NAME_x,NAME_y pairs; got {len(header)} columns')
        names: list[str] = []
        for i in range(0, len(header), 2):
            hx, hy = header[i], header[i + 1]
            if not (hx.endswith('_x') and hy.endswith('_y') and hx[:-2] == hy[:-2] and hx[:-2]):
                raise AnalysisError(
                    f'{path}:1: columns {i + 1},{i + 2} must be a NAME_x,NAME_y pair; got {hx!r},{hy!r}')
            names.append(hx[:-2])
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise AnalysisError(f'{path}:1: duplicate signal names {dup}')

        width = len(header)
        nan = math.nan
        times: list[list[float]] = []
        values: list[list[float]] = []
        nonfinite: list[list[bool]] = []
        line_numbers: list[int] = []
        try:
            for row in reader:
                line = reader.line_num
                if all(not c.strip() for c in row):  # an entirely empty line or row
                    continue
                if len(row) != width:
                    raise AnalysisError(f'{path}:{line}: {len(row)} fields, header has {width}')
                trow = [nan] * len(names)
                vrow = [nan] * len(names)
                frow = [False] * len(names)
                for k, name in enumerate(names):
                    cx, cy = row[2 * k].strip(), row[2 * k + 1].strip()
                    if not cx and not cy:
                        continue
                    if not cx or not cy:
                        missing = f'{name}_x' if not cx else f'{name}_y'
                        raise AnalysisError(
                            f'{path}:{line}: signal {name!r}: {missing} blank but not its pair')
                    tx = _parse_float(cx, path, line, f'{name}_x')
                    vy = _parse_float(cy, path, line, f'{name}_y')
                    if not math.isfinite(tx):
                        raise AnalysisError(f'{path}:{line}: signal {name!r}: time {cx!r} is not finite')
                    if math.isfinite(vy):
                        trow[k] = tx
                        vrow[k] = vy
                    else:
                        frow[k] = True
                times.append(trow)
                values.append(vrow)
                nonfinite.append(frow)
                line_numbers.append(line)
        except csv.Error as exc:
            raise AnalysisError(f'{path}:{reader.line_num}: {exc}') from None
        except (OSError, EOFError, UnicodeDecodeError) as exc:   # a corrupt or truncated .gz, not text
            raise AnalysisError(f'{path}: cannot read: {exc}') from None

    if drop_first_row and times:
        times, values, line_numbers, nonfinite = times[1:], values[1:], line_numbers[1:], nonfinite[1:]
    if not times:
        raise AnalysisError(f'{path}: no data rows after the header')
    t_arr = np.asarray(times, dtype=np.float64)
    v_arr = np.asarray(values, dtype=np.float64)
    signals: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for k, name in enumerate(names):
        keep = np.isfinite(v_arr[:, k])
        signals[name] = (t_arr[keep, k] / 1000.0, v_arr[keep, k].copy())
    return LegacyLog(path=path, names=names, signals=signals, _times=t_arr, _values=v_arr,
                     _nonfinite=np.asarray(nonfinite, dtype=bool), first_line=line_numbers[0])
