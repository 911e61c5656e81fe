"""The plant's measured data tables: where they are found, how they are read (ROS-free).

Two tables, both measured on the real robot and published by the paper's
authors (``data/README.md`` beside this module gives the sources and formats):

- ``inertia_vs_flap_angle.csv``: whole-robot CG and body-frame inertia over the
  flap angle (paper appendix "Mass and inertial properties", table "Variation of
  CG and Moments of Inertia with Flap Angle"), read by :class:`InertiaTable`;
- ``aero_forces_phase_4vein_full_wing.csv``: the phase-resolved rig force of the
  four-vein full wing over one wingbeat (paper Fig. 2F-H, Methods
  "Characterization of compliant wings"), read by :class:`AeroProfile`.

They ship as package data of ``airpulse_bridge`` (``sim/data/``), so a venv
install, a colcon install and a source checkout all find them beside this
module; a colcon install also has them in the package's ament share directory.
``$AIRPULSE_DATA`` points the plant at another folder holding files of the same
names and formats (a different robot). A missing or malformed table raises
:class:`TableError` naming the file and the problem.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

INERTIA_FILE = 'inertia_vs_flap_angle.csv'
AERO_FILE = 'aero_forces_phase_4vein_full_wing.csv'
DATA_ENV = 'AIRPULSE_DATA'


class TableError(ValueError):
    """A data table of the plant is missing or malformed (the message names the file)."""


def data_dir() -> Path:
    """The folder the plant reads its tables from.

    ``$AIRPULSE_DATA`` if set; else ``sim/data`` beside this module (package
    data: source checkout, editable and regular installs); else the ament share
    directory ``share/airpulse_bridge/data`` of a colcon install.
    """
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent / 'data'
    if (here / INERTIA_FILE).is_file():
        return here
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        return here
    try:
        return Path(get_package_share_directory('airpulse_bridge')) / 'data'
    except PackageNotFoundError:
        return here


def _read_csv(path: Path, columns: tuple[str, ...], min_rows: int) -> dict[str, np.ndarray]:
    """The named float columns of a CSV with a header row, checked: every column present,
    every cell a finite number, at least ``min_rows`` rows."""
    if not path.is_file():
        hint = f' (${DATA_ENV} is set to {os.environ[DATA_ENV]})' if os.environ.get(DATA_ENV) else ''
        raise TableError(f'{path}: data table not found{hint}')
    try:
        with open(path, encoding='utf-8') as f:
            header = f.readline().strip().split(',')
            rows = [line.rstrip('\n').split(',') for line in f if line.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise TableError(f'{path}: cannot read the table: {exc}') from None
    if header == ['']:
        raise TableError(f'{path}: empty file (no header row)')
    missing = [c for c in columns if c not in header]
    if missing:
        raise TableError(f'{path}: missing column(s) {", ".join(missing)} (header: {",".join(header)})')
    if len(rows) < min_rows:
        raise TableError(f'{path}: {len(rows)} data rows, at least {min_rows} needed')
    out = {}
    for name in columns:
        j = header.index(name)
        values = []
        for n, row in enumerate(rows, start=2):
            try:
                v = float(row[j])
            except (IndexError, ValueError):
                cell = row[j] if j < len(row) else '<missing>'
                raise TableError(f'{path}: line {n}, column {name}: {cell!r} is not a number') from None
            if not np.isfinite(v):
                raise TableError(f'{path}: line {n}, column {name}: {v} is not finite')
            values.append(v)
        out[name] = np.asarray(values)
    return out


class InertiaTable:
    """Polynomial fits (degree 6 in phi [rad]) of the appendix table.

    Quantities in SI: CG [m] and inertia [kg m^2] about the CG in body axes.
    Columns ``FlapAngle`` [deg], ``Mass`` [g], ``CG_X, CG_Y, CG_Z`` [mm],
    ``Lxx, Lxz, Lyy, Lzz`` [g mm^2] (``Lxy``, ``Lyz`` are read by nobody).
    """

    COLUMNS = ('CG_X', 'CG_Z', 'Lxx', 'Lxz', 'Lyy', 'Lzz')

    def __init__(self, csv_path: Path):
        raw = _read_csv(Path(csv_path), ('FlapAngle', 'Mass', 'CG_Y') + self.COLUMNS, min_rows=7)
        phi = np.radians(raw['FlapAngle'])
        self.mass = float(np.mean(raw['Mass'])) * 1e-3
        self.cg_y = float(np.mean(raw['CG_Y'])) * 1e-3
        scale = {'CG_X': 1e-3, 'CG_Z': 1e-3}
        self.coeffs = {}
        self.dcoeffs = {}
        self.max_fit_error = {}
        for name in self.COLUMNS:
            y = raw[name] * scale.get(name, 1e-9)
            c = np.polyfit(phi, y, 6)
            self.coeffs[name] = [float(v) for v in c]
            self.dcoeffs[name] = [float(v) for v in np.polyder(c)]
            self.max_fit_error[name] = float(np.max(np.abs(np.polyval(c, phi) - y)))
        self.phi_range = (float(phi.min()), float(phi.max()))

    def value(self, name: str, phi: float) -> float:
        acc = 0.0
        for c in self.coeffs[name]:
            acc = acc * phi + c
        return acc


class AeroProfile:
    """The phase-resolved rig force (both wings, N) as a lookup over the stroke phase.

    Columns ``normalized_time`` (0..1, the last row repeating the first phase)
    and ``Fx, Fy, Fz`` [N]. The paper does not state where the profile's phase
    origin lies in the stroke; it is aligned so that the Fz maximum is at
    mid-downstroke (an upward force when the wings beat down). ``tau_top`` is
    then the profile phase of the top stroke reversal (start of the downstroke).
    """

    def __init__(self, csv_path: Path):
        raw = _read_csv(Path(csv_path), ('normalized_time', 'Fx', 'Fy', 'Fz'), min_rows=3)
        self.tau = raw['normalized_time']
        if np.any(np.diff(self.tau) <= 0) or self.tau[0] < 0 or self.tau[-1] > 1:
            raise TableError(f'{csv_path}: normalized_time must increase within 0..1')
        self.force = np.column_stack([raw['Fx'], raw['Fy'], raw['Fz']])   # both wings [N]
        self.mean_force = self.force.mean(axis=0)
        n = len(self.tau) - 1             # last point repeats the first phase
        self.n = n
        self.fx = [float(v) for v in self.force[:n, 0]]
        self.fz = [float(v) for v in self.force[:n, 2]]
        tau_peak = float(self.tau[int(np.argmax(self.force[:n, 2]))])
        self.tau_top = (tau_peak - 0.25) % 1.0

    def at(self, tau: float) -> tuple[float, float]:
        """(Fx, Fz) of both wings at profile phase ``tau`` (linear interpolation)."""
        x = (tau % 1.0) * self.n
        i = int(x)
        r = x - i
        j = i + 1 if i + 1 < self.n else 0
        return (self.fx[i] + r * (self.fx[j] - self.fx[i]), self.fz[i] + r * (self.fz[j] - self.fz[i]))
