"""The `simulate` executable: output, JSON and errors."""

import json
import subprocess
import sys

from ros_helpers import repo_env


def _simulate(*args):
    return subprocess.run([sys.executable, '-m', 'avo_ismc.cli.simulate', *args], env=repo_env(),
                          capture_output=True, text=True, timeout=300)


def test_simulate_prints_a_summary_per_method_and_writes_json(tmp_path):
    out = tmp_path / 'summary.json'
    proc = _simulate('--time-limit', '1.0', '--json', str(out))
    assert proc.returncode == 0, proc.stderr
    for needle in ('== ismc', '== avo', 'reached target', 'min clearance', 'steps in collision',
                   'max |v|', 'max |s| after t = 0'):
        assert needle in proc.stdout
    data = json.loads(out.read_text())
    assert [r['method'] for r in data['runs']] == ['ismc', 'avo']
    assert all(r['steps'] == 100 and r['reached'] is False for r in data['runs'])
    assert data['scenario'].endswith('paper_scenario.yaml')


def test_simulate_rejects_bad_input_with_a_clear_message(tmp_path):
    proc = _simulate('--scenario', str(tmp_path / 'nope.yaml'))
    assert proc.returncode == 2
    assert 'nope.yaml: cannot read' in proc.stderr
    proc = _simulate('--time-limit', '-3')
    assert proc.returncode == 2 and '--time-limit must be > 0' in proc.stderr
    proc = _simulate('--method', 'pid')
    assert proc.returncode == 2 and 'invalid choice' in proc.stderr
