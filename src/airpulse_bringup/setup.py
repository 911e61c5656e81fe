from glob import glob

from setuptools import find_packages, setup

package_name = 'airpulse_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='AirPulse developers',
    maintainer_email='dev@airpulse.invalid',
    description=(
        'Launch files, the airpulse command, MCAP recording, ground station, reports and identification.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = airpulse_bringup.recording.recorder_node:main',
            'ground_station = airpulse_bringup.ground.ground_station_node:main',
            'airpulse = airpulse_bringup.flight.cli:main',
        ],
    },
)
