from setuptools import find_packages, setup

package_name = 'airpulse_cpg'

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
    description='STAR phase-domain rhythm generator (CPG) and wing servo calibration.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'star_cpg = airpulse_cpg.cpg_node:main',
        ],
    },
)
