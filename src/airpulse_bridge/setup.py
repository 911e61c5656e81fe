import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'airpulse_bridge'
# The board firmware's portable core (firmware/airpulse_fw at the repo top, firmware/README.md)
# installs with this package as the importable package airpulse_fw: sim_board runs it, and
# `airpulse firmware deploy` copies it (with its drivers) onto the board.
FIRMWARE_CORE = os.path.join('..', '..', 'firmware', 'airpulse_fw')

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']) + ['airpulse_fw', 'airpulse_fw.drivers'],
    package_dir={'airpulse_fw': FIRMWARE_CORE, 'airpulse_fw.drivers': os.path.join(FIRMWARE_CORE, 'drivers')},
    # the plant's measured tables (sim/data/README.md): beside the module, and in the ament share
    package_data={package_name: ['sim/data/*.csv', 'sim/data/README.md']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/data', glob('airpulse_bridge/sim/data/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='AirPulse developers',
    maintainer_email='dev@airpulse.invalid',
    description=(
        'Board link: wire protocol codec, board_bridge node, simulated board and its physics plant, '
        'legacy-log import.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'board_bridge = airpulse_bridge.link.bridge_node:main',
            'sim_board = airpulse_bridge.sim.sim_board_node:main',
        ],
    },
)
