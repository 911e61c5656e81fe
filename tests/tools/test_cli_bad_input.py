"""Every `airpulse` command on bad files: one line naming the file and the problem, exit 2, never a
traceback (the dispatcher, airpulse_bringup/flight/cli.py, is the one place that turns the
subpackages' error classes into that line).

The commands run in this process through the real dispatcher, so an exception that escapes it
fails the test with its traceback; one case runs the installed `airpulse` as a user would.
"""

from __future__ import annotations

import gzip
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from airpulse_bringup.flight.cli import main as airpulse

AIRPULSE = str(Path(sys.executable).parent / 'airpulse')


def one_line_error(capsys, *names: str) -> str:
    err = capsys.readouterr().err.strip()
    assert err and '\n' not in err and 'Traceback' not in err, err
    for name in names:
        assert name in err, (name, err)
    return err


@pytest.fixture(scope='module')
def good_bag(flight_log, tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp('good') / 'bag'
    assert airpulse(['import-csv', str(flight_log), str(bag)]) == 0
    return bag


@pytest.fixture(scope='module')
def log_text(flight_log) -> list[str]:
    with gzip.open(flight_log, 'rt') as fh:
        return fh.read().splitlines()


BAG_COMMANDS = [
    ['report', '{p}', '--out', '{tmp}/report'],
    ['identify', '{p}'],
    ['phase-average', '{p}', '--topic', 'legacy/attitude', '--field', 'pitch'],
    ['estimate', '{p}', '-o', '{tmp}/est.csv'],
    ['bag', 'info', '{p}'],
    ['bag', 'repair', '{p}'],
]


def _args(cmd, p, tmp):
    return [a.format(p=p, tmp=tmp) for a in cmd]


@pytest.mark.parametrize('kind', ['not_a_bag', 'empty_dir', 'missing', 'random_mcap'])
@pytest.mark.parametrize('cmd', BAG_COMMANDS, ids=lambda c: '-'.join(c[:2]).replace('-{p}', ''))
def test_bag_commands_on_what_is_not_a_bag(tmp_path, capsys, kind, cmd):
    p = tmp_path / kind
    if kind == 'not_a_bag':
        p.mkdir()
        (p / 'notes.txt').write_text('not a bag\n')
    elif kind == 'empty_dir':
        p.mkdir()
    elif kind == 'random_mcap':
        p = tmp_path / 'random.mcap'
        p.write_bytes(random.Random(5).randbytes(50_000))
    code = airpulse(_args(cmd, p, tmp_path))
    if kind == 'random_mcap' and cmd[0] == 'bag' and cmd[1] == 'repair':
        assert code == 2
    assert code == 2, cmd
    one_line_error(capsys, p.name)


def test_bag_info_exits_non_zero_on_a_non_bag_directory_as_installed(tmp_path):
    (tmp_path / 'dir').mkdir()
    (tmp_path / 'dir' / 'x.txt').write_text('hi')
    res = subprocess.run([AIRPULSE, 'bag', 'info', str(tmp_path / 'dir')], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2
    assert 'Traceback' not in res.stderr and res.stderr.strip().count('\n') == 0
    assert str(tmp_path / 'dir') in res.stderr


@pytest.mark.parametrize('content', [
    random.Random(7).randbytes(3000),          # not text at all (was a UnicodeDecodeError)
    b'rosbag2_bagfile_information: [1, 2\n',   # broken YAML
    b'- 1\n- 2\n',                             # YAML, not a mapping
    b'rosbag2_bagfile_information: {version: 5}\n',   # a mapping without the fields
    b'',
], ids=['binary', 'bad_yaml', 'list', 'no_fields', 'empty'])
def test_bag_info_on_a_garbage_metadata_yaml(good_bag, tmp_path, capsys, content):
    bag = tmp_path / 'bag'
    shutil.copytree(good_bag, bag)
    (bag / 'metadata.yaml').write_bytes(content)
    assert airpulse(['bag', 'info', str(bag)]) == 2
    one_line_error(capsys, 'metadata.yaml')


def _cut_points(n: int) -> list[int]:
    """Every 5 % of the file, plus the header's and the footer's edges."""
    return sorted({int(n * k / 20) for k in range(1, 20)} | {8, 20, n - 5, n - 1})


@pytest.mark.slow
def test_truncated_mcap_every_cut_point(good_bag, tmp_path, capsys):
    """A recording cut anywhere (dir or file): the readers keep what is complete or say what is wrong."""
    data = (good_bag / 'bag_0.mcap').read_bytes()
    outcomes = {0: 0, 2: 0}
    for i, cut in enumerate(_cut_points(len(data))):
        d = tmp_path / f'cut{cut}'
        d.mkdir()
        (d / 'bag_0.mcap').write_bytes(data[:cut])
        cmds = [['bag', 'info', str(d)], ['bag', 'info', str(d / 'bag_0.mcap')],
                ['phase-average', str(d), '--topic', 'legacy/attitude', '--field', 'pitch'],
                ['phase-average', str(d / 'bag_0.mcap'), '--topic', 'legacy/attitude', '--field', 'pitch']]
        if i % 4 == 0:   # the identification fit and the report's figures take a while: a sample
            quick = ['--orders', '2/1', '--starts', '1', '--delays-per-order', '0', '--end', '4']
            cmds += [['identify', str(d), *quick], ['identify', str(d / 'bag_0.mcap'), *quick],
                     ['report', str(d / 'bag_0.mcap'), '--out', str(d / 'r')]]
        for cmd in cmds:
            code = airpulse(cmd)
            assert code in (0, 2), (cut, cmd)
            if code == 2:
                one_line_error(capsys, f'cut{cut}')
            else:
                capsys.readouterr()
            outcomes[code] += 1
    assert outcomes[2] > 0 and outcomes[0] > 0   # both: refused when too little is left, read otherwise


def test_import_csv_of_random_bytes(tmp_path, capsys):
    bad = tmp_path / 'random.csv'
    bad.write_bytes(random.Random(11).randbytes(2_000_000))
    assert airpulse(['import-csv', str(bad), str(tmp_path / 'bag')]) == 2
    one_line_error(capsys, 'random.csv')
    assert not (tmp_path / 'bag').exists()


def test_import_csv_of_random_values_under_the_real_header(log_text, tmp_path, capsys):
    """The right header over rows of random numbers, huge, tiny, negative, integers beyond int64:
    imported or refused in one line, never a traceback (was a struct.error)."""
    r = random.Random(13)
    header = log_text[0].split(',')
    cells = [lambda: f'{r.uniform(-1e3, 1e3)}', lambda: f'{r.uniform(-1e300, 1e300)}', lambda: '-1e39',
             lambda: str(r.randrange(-2**70, 2**70)), lambda: f'{r.random()}', lambda: 'nan', lambda: 'inf']
    rows = [','.join(f'{0.01 * i + 1.7e12}' if h.endswith('_x') else r.choice(cells)() for h in header)
            for i in range(3000)]
    path = tmp_path / 'values.csv'
    path.write_text('\n'.join([log_text[0], *rows]) + '\n')
    code = airpulse(['import-csv', str(path), str(tmp_path / 'bag')])
    err = capsys.readouterr().err
    assert 'Traceback' not in err
    assert code in (0, 2)
    if code == 0:
        assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
        assert 'NaN/inf cells not imported' in err


def test_import_csv_reports_rows_with_nan_or_inf_cells(log_text, tmp_path, capsys):
    header = log_text[0].split(',')
    j = header.index('ax_y')
    lines = list(log_text)
    hit = 0
    for i in range(3, len(lines)):   # after the start-up row (line 2, dropped)
        c = lines[i].split(',')
        if i % 4 == 0 and c[j].strip():
            c[j] = 'nan' if hit % 2 else 'inf'
            lines[i] = ','.join(c)
            hit += 1
    path = tmp_path / 'nan.csv'
    path.write_text('\n'.join(lines) + '\n')
    assert airpulse(['import-csv', str(path), str(tmp_path / 'bag')]) == 0
    out, err = capsys.readouterr()
    assert hit > 400
    assert f'{hit} NaN/inf cells not imported (ax {hit})' in err
    assert f'{hit} IMU rows with one are not IMU samples' in err
    assert f'{1983 - hit} complete IMU rows' in out


@pytest.mark.parametrize('variable, value', [('AIRPULSE_DOMAIN_PROBE_S', 'soon'),
                                             ('AIRPULSE_DOMAIN_PROBE_S', '-1'),
                                             ('AIRPULSE_DOMAIN_PROBE_S', 'nan'),
                                             ('AIRPULSE_TEST_DOMAINS', '40')])
def test_malformed_domain_variable_is_one_line_before_any_node(capsys, monkeypatch, variable, value):
    """A malformed domain variable stops `airpulse sim` with one line naming it, exit 2, before a
    node starts (it was a traceback from the domain picker)."""
    monkeypatch.setenv(variable, value)
    monkeypatch.delenv('AIRPULSE_DOMAIN_PROBE_S' if variable != 'AIRPULSE_DOMAIN_PROBE_S'
                       else 'AIRPULSE_TEST_DOMAINS', raising=False)
    assert airpulse(['sim', '--duration', '1', '--no-record']) == 2
    one_line_error(capsys, variable, repr(value))
