"""The plant's data tables: shipped with the package, found without the repo around it,
and a missing or malformed table named in one line (sim/tables.py, sim/data/README.md)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from airpulse_bridge.sim import tables
from airpulse_bridge.sim.plant import Plant
from tests.conftest import allocate_domain_id, graph_env

DATA = tables.data_dir()


def test_tables_ship_beside_the_module():
    assert DATA == tables.Path(tables.__file__).resolve().parent / 'data'
    for name in (tables.INERTIA_FILE, tables.AERO_FILE, 'README.md'):
        assert (DATA / name).is_file(), name


def test_tables_read_as_the_paper_gives_them():
    inertia = tables.InertiaTable(DATA / tables.INERTIA_FILE)
    assert inertia.mass == pytest.approx(0.02618)
    assert inertia.phi_range == pytest.approx((-1.2217, 1.2217), abs=1e-4)      # +-70 deg
    assert max(inertia.max_fit_error.values()) < 1e-3
    aero = tables.AeroProfile(DATA / tables.AERO_FILE)
    assert aero.n == 199 and 0.0 <= aero.tau_top < 1.0


def test_environment_variable_points_the_plant_elsewhere(tmp_path, monkeypatch):
    for name in (tables.INERTIA_FILE, tables.AERO_FILE):
        shutil.copy(DATA / name, tmp_path / name)
    monkeypatch.setenv(tables.DATA_ENV, str(tmp_path))
    assert tables.data_dir() == tmp_path
    assert Plant()._data_dir == tmp_path


@pytest.mark.parametrize('edit, message', [
    (lambda t: '', 'empty file'),
    (lambda t: t.splitlines()[0] + '\n', '0 data rows, at least 7 needed'),
    (lambda t: t.replace('Lyy', 'Lqq', 1), 'missing column(s) Lyy'),
    (lambda t: t.replace('26.18', 'heavy', 1), "line 2, column Mass: 'heavy' is not a number"),
    (lambda t: t.replace('26.18', 'nan', 1), 'line 2, column Mass: nan is not finite'),
])
def test_malformed_inertia_table_is_named(tmp_path, edit, message):
    path = tmp_path / tables.INERTIA_FILE
    path.write_text(edit((DATA / tables.INERTIA_FILE).read_text()))
    with pytest.raises(tables.TableError, match=r'^' + str(path).replace('.', r'\.')) as err:
        tables.InertiaTable(path)
    assert message in str(err.value)


def test_missing_table_names_the_file_and_the_variable(tmp_path, monkeypatch):
    monkeypatch.setenv(tables.DATA_ENV, str(tmp_path))
    with pytest.raises(tables.TableError, match='inertia_vs_flap_angle.csv: data table not found') as err:
        Plant()
    assert 'AIRPULSE_DATA' in str(err.value)


def test_aero_phase_must_increase(tmp_path):
    path = tmp_path / tables.AERO_FILE
    lines = (DATA / tables.AERO_FILE).read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(tables.TableError, match='normalized_time must increase'):
        tables.AeroProfile(path)


def test_sim_board_with_a_missing_table_exits_with_one_line(tmp_path):
    """A new user's mistake (a wrong $AIRPULSE_DATA) stops sim_board with one clear line."""
    env = graph_env(allocate_domain_id(), {tables.DATA_ENV: str(tmp_path / 'nowhere')})
    exe = os.path.join(os.path.dirname(sys.executable), 'sim_board')
    out = subprocess.run([exe], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert lines == [f'[FATAL] {tmp_path / "nowhere" / tables.INERTIA_FILE}: data table not found '
                     f'(${tables.DATA_ENV} is set to {tmp_path / "nowhere"})'], out.stderr
    assert 'Traceback' not in out.stderr
