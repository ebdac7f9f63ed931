"""Layer 4: the linters of the ROS ecosystem (ament_flake8 / ament_pep257 style)."""

import os
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATHS = ['avo_ismc', 'test', 'benchmarks', 'setup.py']


def test_flake8():
    proc = subprocess.run([sys.executable, '-m', 'flake8', '--config',
                           os.path.join(REPO, 'setup.cfg')] + PATHS,
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, 'flake8 found problems:\n' + proc.stdout + proc.stderr


def test_pep257():
    # the conventions of ament_pep257: pep257 minus the checks ROS code does not follow
    ignore = 'D100,D101,D102,D103,D104,D105,D106,D107,D203,D212,D404'
    proc = subprocess.run([sys.executable, '-m', 'pydocstyle', f'--ignore={ignore}'] + PATHS,
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, 'pydocstyle found problems:\n' + proc.stdout + proc.stderr
