"""
Setuptools entry for the avo_ismc ament_python package.

``install`` and ``develop`` (what ``colcon build`` and ``colcon build --symlink-install`` run)
end by compiling the decision kernel (numba) where it was installed: numba caches it next to
the installed ``kernel.py``, keyed by that file, so that no node compiles it at start-up (35 s
on a 2-core host). Without numba, or if it cannot compile, the build says so and goes on: numpy
decides then, as the nodes' first warning says.
"""

from glob import glob
import os
import subprocess
import sys

from setuptools import find_packages, setup
from setuptools.command.develop import develop
from setuptools.command.install import install

PACKAGE = 'avo_ismc'
#: compile the kernel in a fresh interpreter, from the tree ``sys.argv[1]`` only
COMPILE = ('import sys; sys.path.insert(0, sys.argv[1]); '
           'from avo_ismc.core.avo import kernel; why = kernel.load() or kernel.load_fleet(); '
           'print(why or "compiled the decision kernel (numba) into " + kernel.__file__)')


def compile_kernel(tree):
    """Compile (or load) the decision kernel of the package under ``tree``; never fail."""
    if os.environ.get('AVO_ISMC_SKIP_KERNEL_BUILD'):
        return
    try:
        proc = subprocess.run([sys.executable, '-c', COMPILE, tree], capture_output=True,
                              text=True, timeout=900, cwd=tree)
        print(f'{PACKAGE}: {(proc.stdout or proc.stderr).strip().splitlines()[-1]}')
    except (OSError, subprocess.SubprocessError, IndexError) as exc:
        print(f'{PACKAGE}: the decision kernel was not compiled ({exc}); the first node '
              'compiles it, or numpy decides')


class InstallWithKernel(install):
    """``install``, then the kernel compiled in the installed tree."""

    def run(self):
        super().run()
        compile_kernel(os.path.abspath(self.install_lib))


class DevelopWithKernel(develop):
    """``develop`` (a symlink install), then the kernel compiled next to the sources."""

    def run(self):
        super().run()
        compile_kernel(os.path.dirname(os.path.abspath(__file__)))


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
    zip_safe=False,
    cmdclass={'install': InstallWithKernel, 'develop': DevelopWithKernel},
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
            'px4_bridge_node = avo_ismc.ros.nodes.px4_bridge_node:main',
        ],
    },
)
