from setuptools import find_packages, setup

package_name = 'airpulse_controller'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='AirPulse developers',
    maintainer_email='dev@airpulse.invalid',
    description=(
        'PID pitch and yaw loops on the measured control channels, allocation, references, '
        'arming and failsafe.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'attitude_controller = airpulse_controller.controller_node:main',
        ],
    },
)
