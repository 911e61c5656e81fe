"""``airpulse bench firmware``: the board firmware's per-cycle cost, MicroPython VM beside CPython.

One 100 Hz cycle of the portable core (firmware/airpulse_fw): decode one
SERVO_CMD (a host HEARTBEAT every 20th cycle), the behaviours (watchdog tick,
arming rule, HEARTBEAT/RC when due) and encode one IMU frame
(firmware/tests/bench_cycle.py), in process CPU time, on the real MicroPython
1.27 VM (WebAssembly in Node.js, installed by scripts/setup.sh) and on this
CPython. Then the ESP32-S3's budget: the 10 ms cycle at 100 Hz, and what the
bus transfers of each sensor take of it (from the bus clocks of
airpulse_fw/config.py); the core's own time on the board is what its loop
reports in TEXT (firmware/README.md).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

CYCLE_US = 10_000            # 100 Hz: the paper's servo loop and the firmware's default IMU rate


def firmware_dir() -> Path | None:
    """firmware/ of the source checkout the installed airpulse_fw comes from (None: none)."""
    try:
        import airpulse_fw
    except ImportError:
        return None
    d = Path(airpulse_fw.__file__).resolve().parent.parent
    return d if (d / 'tests' / 'bench_cycle.py').is_file() else None


def vm_modules() -> Path:
    env = os.environ.get('AIRPULSE_NODE_MODULES')
    return Path(env) if env else Path(sys.prefix) / 'node' / 'node_modules'


def _bench_line(out: str) -> dict:
    for line in out.splitlines():
        if line.startswith('BENCH '):
            return json.loads(line[6:])
    raise RuntimeError(out[-2000:])


def run(fw: Path, cycles: int) -> tuple[dict, dict]:
    py = subprocess.run([sys.executable, '-c', f'import sys; sys.path[:0] = [{str(fw)!r}, '
                         f'{str(fw / "tests")!r}]; import bench_cycle; bench_cycle.main({cycles})'],
                        capture_output=True, text=True, timeout=600)
    mp = subprocess.run([shutil.which('node') or 'node', str(fw / 'tests' / 'run_mp.mjs'), '--modules',
                         str(vm_modules()), '--exec', f'import bench_cycle\nbench_cycle.main({cycles})\n'],
                        capture_output=True, text=True, timeout=600)
    return _bench_line(mp.stdout + mp.stderr), _bench_line(py.stdout + py.stderr)


def i2c_us(n_bytes: int, freq: int) -> float:
    """An I2C transfer of ``n_bytes`` (address and register bytes included): 9 clocks per byte."""
    return n_bytes * 9 * 1e6 / freq


def budget_rows(cfg) -> list[tuple[str, float, float, str]]:
    """(what, us in a cycle where it is due, us per 100 Hz cycle on average, note) of each bus
    transfer, from the bus clocks and rates of the config."""
    i2c = cfg.I2C_FREQ
    khz = f'{i2c / 1e3:g} kHz'
    spi = 15 * 8 * 1e6 / cfg.IMU_SPI_BAUD                     # address + 14 data bytes
    fifo = (3 + 10 * 16) * 8 * 1e6 / cfg.IMU_SPI_BAUD         # count + 10 packets
    baro = i2c_us(3 + 1 + 6, i2c)
    mag = i2c_us(3 + 1 + 14, i2c)
    ina = i2c_us(3 * (3 + 1 + 2), i2c)
    return [
        ('ICM-42688-P data registers, SPI', spi, spi, f'15 B at {cfg.IMU_SPI_BAUD / 1e6:g} MHz, every cycle'),
        ('ICM-42688-P FIFO at 1 kHz, SPI', fifo, fifo, '10 packets of 16 B (instead of the row above)'),
        ('BMP390 pressure + temperature, I2C', baro, baro * cfg.BARO_RATE_HZ / 100.0,
         f'10 B at {khz}, {cfg.BARO_RATE_HZ} Hz'),
        ('BMM350 field + temperature, I2C', mag, mag * cfg.MAG_RATE_HZ / 100.0,
         f'18 B (2 dummy) at {khz}, {cfg.MAG_RATE_HZ} Hz'),
        ('2 x INA219 bus voltage + currents, I2C', ina, ina * cfg.POWER_RATE_HZ / 100.0,
         f'3 reads of 6 B at {khz}, {cfg.POWER_RATE_HZ} Hz'),
    ]


def _row(what: str, *cols: str) -> str:
    return f'  {what:<44} ' + ' '.join(cols)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='airpulse bench firmware', description=__doc__.splitlines()[0])
    ap.add_argument('--cycles', type=int, default=2000, help='cycles per measurement (2000)')
    args = ap.parse_args(argv)
    fw = firmware_dir()
    if fw is None:
        print('airpulse bench firmware: needs the source checkout of firmware/ '
              '(firmware/tests/bench_cycle.py beside the installed airpulse_fw)', file=sys.stderr)
        return 2
    if shutil.which('node') is None or not (vm_modules() / '@micropython').is_dir():
        print(f'airpulse bench firmware: the MicroPython VM is missing ({vm_modules()}): '
              'run scripts/setup.sh (needs node and npm)', file=sys.stderr)
        return 2
    try:
        mp, py = run(fw, args.cycles)
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f'airpulse bench firmware: a run failed: {str(exc).splitlines()[-1]}', file=sys.stderr)
        return 1
    print(f'core cycle, process CPU time per cycle (best of 5 x {args.cycles} cycles for the total; '
          'parts timed inside one run)')
    cpython = 'CPython ' + sys.version.split()[0]
    print(_row('part', f'{"MicroPython 1.27 VM":>20}', f'{cpython:>16}', f'{"ratio":>7}'))
    for key, name in (('cycle_us', 'one cycle (decode + behaviours + encode)'),
                      ('decode_us', '  decode SERVO_CMD (+ HEARTBEAT 5 Hz)'),
                      ('behaviours_us', '  behaviours (watchdog, arming, HB/RC)'),
                      ('encode_imu_us', '  encode one IMU frame')):
        ratio = mp[key] / py[key] if py[key] > 0 else float('nan')
        print(_row(name, f'{mp[key]:>17.1f} us', f'{py[key]:>13.1f} us', f'{ratio:>6.1f}x'))
    from airpulse_fw import config
    print(f'\nESP32-S3 budget: {CYCLE_US / 1000:g} ms per cycle at 100 Hz '
          f'(IMU {config.IMU_RATE_HZ} Hz default)')
    print(_row('bus transfer', f'{"when due":>11}', f'{"average":>11}', f'{"share":>6}', '  note'))
    worst = average = 0.0
    for what, due, avg, note in budget_rows(config):
        share = f'{100 * avg / CYCLE_US:>5.1f} %'
        print(_row(what, f'{due:>8.0f} us', f'{avg:>8.0f} us', share, f'  {note}'))
        if 'FIFO' not in what:
            worst += due
            average += avg
    print(_row('all sensors at 100 Hz IMU', f'{worst:>8.0f} us', f'{average:>8.0f} us',
               f'{100 * average / CYCLE_US:>5.1f} %',
               f'  worst cycle (all due): {100 * worst / CYCLE_US:.1f} %'))
    core_us = mp['cycle_us']
    print(_row('core (MicroPython VM on this CPU)', f'{core_us:>8.0f} us', f'{core_us:>8.0f} us',
               f'{100 * core_us / CYCLE_US:>5.1f} %',
               '  the ESP32-S3 runs the same bytecode slower: its loop reports busy mean/max in TEXT'))
    print('  off the CPU, per cycle: the frames out on USB-CDC (43 B IMU + others), the ELRS CRSF bytes in '
          '(420 kbaud, UART FIFO), the servo PWM (LEDC hardware)')
    return 0
