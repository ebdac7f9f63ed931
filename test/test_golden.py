"""
Golden digests: the runs that a refactoring must leave unchanged, bit for bit.

SHA-256 digests of the paper run's time series (both methods), of a 4-vehicle antipodal swap
among obstacles, of ``simulate --json`` (without its wall times) and of a campaign's
``campaign.csv``, taken at the commit that added this file. A change of behaviour must change
them on purpose: run ``NPY_DISABLE_CPU_FEATURES='X86_V4 AVX512_ICL AVX512_SPR' bash
scripts/env.sh python test/test_golden.py``, paste what it prints
into ``GOLDEN``, and say why in the commit. The arrays are hashed as little-endian float64,
each under its name, so that a failure names the series that moved.

numpy's AVX-512 loops (SVML's power, sin, ...) round differently from its other loops, and the
samplers' radii depend on its power: so the digests are computed in a process of their own with
those loops off (``NPY_DISABLE_CPU_FEATURES``, :data:`PORTABLE`), which makes them the same on
every x86-64 machine, with AVX-512 or without. (They were first taken on a machine with
AVX-512 loops; retaken without them at 4ce90c7, where 14c48d7, the commit that added this file,
gives the same digests.)
"""

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

if __name__ == '__main__':      # the source tree's package, not an installed copy
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from avo_ismc import campaign  # noqa: E402
from avo_ismc.cli import simulate  # noqa: E402
from avo_ismc.core.generators import antipodal  # noqa: E402
from avo_ismc.core.scenario import default_scenario_path, load_scenario  # noqa: E402
from avo_ismc.core.simulation import run_reference  # noqa: E402

#: numpy's AVX-512 loops off: the digests of every x86-64 machine (module docstring)
PORTABLE = {'NPY_DISABLE_CPU_FEATURES': 'X86_V4 AVX512_ICL AVX512_SPR'}

SERIES = ('r', 'v', 'u', 'v_bar', 'v_check')

GOLDEN = {
    'paper ismc r': '6e73840aef058382d5df4dad34dc5f6839cf9dc41ba8bf2d7d86d9e7e110fd83',
    'paper ismc v': 'c826adffbcd21491eb991d1e5efd336a432d72815856e05d8b552911d1d0e888',
    'paper ismc u': 'e2d2206bb0ece7ff0c90afafb55086ed89330be9ad7b20a835f6d7a38d016641',
    'paper ismc v_bar': '4a7ac3446f21b9f39fe6f03f180d795daf5d62ddaa9a0db7e0890e8e4189c57c',
    'paper ismc v_check': 'cd374323e5a11529d7fd4fec1ad66a1b77e62e95b6cb207f3143380f6c5b54ac',
    'paper avo r': '96decc47865dc721dc52da1796904189e2a06aade1e473e6fcb954fd9f4f2fe2',
    'paper avo v': 'b1d355163696373e46853c04a623ed2523edd36bf4656cc5c2d827c5ecece202',
    'paper avo u': 'c94c074780c1ee36b4bed948a9db144400241cb000fad5748458c3c25004c62c',
    'paper avo v_bar': '33a9ce12e1ad821ec274ccac634efa447a8ae978b230f4bc4bf0b8e1b6c9c7c8',
    'paper avo v_check': '33a9ce12e1ad821ec274ccac634efa447a8ae978b230f4bc4bf0b8e1b6c9c7c8',
    'antipodal-4 r': '0baeae10f012783723ab41d27c258cd278e0e1327c1962235ff35c31459b3131',
    'antipodal-4 v': 'ad51ff3a9ec63e3255b3670aed5bfa63fd82d1dec55610449581f986ab42645e',
    'antipodal-4 u': 'e7c5b4f3ff7ec09297f99a09378c94b89ce6e03f784365b88a28a5d1c98abb8a',
    'antipodal-4 v_bar': 'd5f4d19c74fa626789a39568d5701c25e72a05b63150e47b98c0ceb17773986e',
    'antipodal-4 v_check': 'd83aa4c0be6329d22dd49e5832f54c8b26c61ff858ee85530d050793beb126da',
    'simulate --json': '8f3128a2a0a68e03cf4440ecc9211e17bc3e77f03e468dc65571100e4fa256c4',
    'campaign.csv': '7f2cb2d4e16b511941e50ade8b9d4e75669d46481362fc4fbd36d32c02daf90c',
}


def digest_arrays(result, names=SERIES):
    """
    Return ``{name: sha256}`` of the named series of a run, as little-endian float64.

    A per-step series is hashed without its final row, which is NaN (no step follows t_K):
    the K rows that were taken.
    """
    def rows(name):
        value = getattr(result, name)
        return value if name in ('r', 'v') else value[:result.steps]
    return {name: hashlib.sha256(np.ascontiguousarray(rows(name), dtype='<f8')
                                 .tobytes()).hexdigest() for name in names}


def digest_bytes(data: bytes) -> str:
    """Return the SHA-256 hex digest of ``data``."""
    return hashlib.sha256(data).hexdigest()


def paper_runs():
    """Return the paper run's digests, per method."""
    scenario = load_scenario(default_scenario_path())
    return {f'paper {method} {name}': value for method in ('ismc', 'avo')
            for name, value in digest_arrays(run_reference(scenario, method)).items()}


def fleet_run():
    """Return the digests of a 4-vehicle antipodal swap among obstacles, its first 6 s."""
    result = run_reference(antipodal(4, with_obstacles=True), 'ismc', t_final_s=6.0)
    return {f'antipodal-4 {name}': value for name, value in digest_arrays(result).items()}


def simulate_json(tmp_dir):
    """Return the digest of ``simulate --json`` without its wall times (the rest is exact)."""
    path = os.path.join(tmp_dir, 'simulate.json')
    assert simulate.main(['--json', path]) == 0
    with open(path, encoding='utf-8') as f:
        record = json.load(f)
    for run in record['runs']:
        run.pop('wall_time_s')
    record['scenario'] = os.path.basename(record['scenario'])
    return {'simulate --json': digest_bytes(json.dumps(record, sort_keys=True).encode())}


def campaign_csv(tmp_dir):
    """Return the digest of the ``campaign.csv`` of seeds 3 and 4, both methods, 2 s each."""
    result = campaign.run_campaign(2, first_seed=3, jobs=1, time_limit=2.0, progress=None)
    path = os.path.join(tmp_dir, 'campaign.csv')
    campaign.write_csv(result.rows, path)
    with open(path, 'rb') as f:
        return {'campaign.csv': digest_bytes(f.read())}


def all_digests():
    """Return every digest of :data:`GOLDEN`, computed in this process."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        return {**paper_runs(), **fleet_run(), **simulate_json(tmp), **campaign_csv(tmp)}


@pytest.fixture(scope='module')
def found():
    """The digests, from a process with numpy's AVX-512 loops off (:data:`PORTABLE`)."""
    proc = subprocess.run([sys.executable, os.path.abspath(__file__), '--json'],
                          env={**os.environ, **PORTABLE}, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.splitlines()[-1])


def _check(found, prefix):
    mine = {key: value for key, value in found.items() if key.startswith(prefix)}
    assert mine, f'no digest named {prefix}*'
    expected = {key: GOLDEN.get(key) for key in mine}
    assert mine == expected, 'moved: ' + ', '.join(
        key for key in mine if mine[key] != expected[key])


def test_the_paper_run_is_unchanged(found):
    _check(found, 'paper ')


def test_a_four_vehicle_swap_among_obstacles_is_unchanged(found):
    _check(found, 'antipodal-4 ')


def test_simulate_json_is_unchanged(found):
    _check(found, 'simulate --json')


def test_a_campaign_csv_is_unchanged(found):
    _check(found, 'campaign.csv')


def test_every_digest_is_computed(found):
    assert sorted(found) == sorted(GOLDEN)


if __name__ == '__main__':
    # the digests of this tree: --json for the test's fixture, else lines to paste into GOLDEN
    for var, value in PORTABLE.items():
        if os.environ.get(var) != value:
            sys.exit(f'run with {var}="{value}" (the module docstring says why)')
    out = all_digests()
    if '--json' in sys.argv[1:]:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f'    {key!r}: {value!r},')
    sys.exit(0 if out else 1)
