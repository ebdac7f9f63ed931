"""Setuptools entry for the avo_ismc ament_python package."""

from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE = 'avo_ismc'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        (os.path.join('share', PACKAGE), ['package.xml']),
        (os.path.join('share', PACKAGE, 'config'),
         sorted(glob('config/*.yaml') + glob('config/*.xml'))),
    ],
    install_requires=['setuptools', 'numpy', 'PyYAML'],
    zip_safe=True,
    maintainer='avo_ismc maintainers',
    maintainer_email='maintainers@avo-ismc.org',
    description='AVO guidance with integral sliding mode control for fully actuated multirotors.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'simulate = avo_ismc.cli.simulate:main',
            'guidance_node = avo_ismc.ros.nodes.guidance_node:main',
            'velocity_controller_node = avo_ismc.ros.nodes.velocity_controller_node:main',
            'plant_simulator_node = avo_ismc.ros.nodes.plant_simulator_node:main',
            'obstacle_publisher_node = avo_ismc.ros.nodes.obstacle_publisher_node:main',
            'lockstep_stepper = avo_ismc.ros.nodes.lockstep_stepper_node:main',
            'vehicle_process = avo_ismc.ros.nodes.vehicle_process:main',
            'orchestrator = avo_ismc.ros.orchestration.orchestrator:main',
            'analyze = avo_ismc.cli.analyze:main',
        ],
    },
)
