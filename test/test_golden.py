"""
Golden digests: the runs that a refactoring must leave unchanged, bit for bit.

SHA-256 digests of the paper run's time series (both methods), of a 4-vehicle antipodal swap
among obstacles, of ``simulate --json`` (without its wall times) and of a campaign's
``campaign.csv``, taken at the commit that added this file. A change of behaviour must change
them on purpose: run ``bash scripts/env.sh python test/test_golden.py``, paste what it prints
into ``GOLDEN``, and say why in the commit. The arrays are hashed as little-endian float64,
each under its name, so that a failure names the series that moved.

The digests hold on x86-64 with numpy's AVX-512 loops (this machine and CI): numpy's SIMD
power, on which the samplers' radii depend, rounds differently on other CPUs.
"""

import hashlib
import json
import os
import sys

import numpy as np

if __name__ == '__main__':      # the source tree's package, not an installed copy
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from avo_ismc import campaign  # noqa: E402
from avo_ismc.cli import simulate  # noqa: E402
from avo_ismc.core.generators import antipodal  # noqa: E402
from avo_ismc.core.scenario import default_scenario_path, load_scenario  # noqa: E402
from avo_ismc.core.simulation import run_reference  # noqa: E402

SERIES = ('r', 'v', 'u', 'v_bar', 'v_check')

GOLDEN = {
    'paper ismc r': 'bc4214216c05698d3a061a086f37e5921a3405fd5990d78eb51d052b104ec086',
    'paper ismc v': '92f54dad27fc5b1e42c9ebea94e8998d568d0dc00200c6d79a94b69e3b558757',
    'paper ismc u': 'f58fac29b6389b29e8d472f09f0e175c063b287941f26cf84b73ac81aeb20f92',
    'paper ismc v_bar': '9b299b1e5097057b8509488099f8fba60fd59a221475d230a0840baa6107d34c',
    'paper ismc v_check': 'cb1f9495d4f2f58a53640f1b7f0eb964afca38704a799d7083328cbbe8d5554f',
    'paper avo r': 'e428c6b7065cf0f4c7b4ad317df2e156fbf5997e88d2fb7a33c91a3a292826c4',
    'paper avo v': '3dfe327ffabb595f944a51c0d7966b85100db479d328f77d12a52e49c63ffc56',
    'paper avo u': 'ca07b41193cdc351db4f03b18be881eca56c0e7e0d2afb3bfc55e8a025f79cfe',
    'paper avo v_bar': 'f1f10b0c42ae4ac24b6fc852a4cbb35511a7775ce665c6065d2c91e214136dc1',
    'paper avo v_check': 'f1f10b0c42ae4ac24b6fc852a4cbb35511a7775ce665c6065d2c91e214136dc1',
    'antipodal-4 r': '84f7cec6e1a98eca193b9cff3afa78a1bccb19bd325dedd8c5a839f63925f58e',
    'antipodal-4 v': '76ce42a7635eecd953fce073710a9af94d8cafb590e6e17ef866b8bc54b6e446',
    'antipodal-4 u': '3d7535df579e5074c9550b571918ddf83b162af3b2fb7583f58918a8d13e6667',
    'antipodal-4 v_bar': '6a77ca6b6c881ca12ff54578611da21f5ace3714a408d12917c7a69c958c629c',
    'antipodal-4 v_check': 'd02bd55a8872f54c69001507eb8a281121e96415d42f20f096066f8a8cde4ee8',
    'simulate --json': '8f3128a2a0a68e03cf4440ecc9211e17bc3e77f03e468dc65571100e4fa256c4',
    'campaign.csv': 'a99ed2be84ede616e2047dd7aea05661fbc21e1c24a701195ba9bd6b1abc3038',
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


def _check(found):
    expected = {key: GOLDEN.get(key) for key in found}
    assert found == expected, 'moved: ' + ', '.join(
        key for key in found if found[key] != expected[key])


def test_the_paper_run_is_unchanged():
    _check(paper_runs())


def test_a_four_vehicle_swap_among_obstacles_is_unchanged():
    _check(fleet_run())


def test_simulate_json_is_unchanged(tmp_path, capsys):
    _check(simulate_json(str(tmp_path)))


def test_a_campaign_csv_is_unchanged(tmp_path):
    _check(campaign_csv(str(tmp_path)))


if __name__ == '__main__':   # print the digests of this tree, to paste into GOLDEN
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        out = {**paper_runs(), **fleet_run(), **simulate_json(tmp), **campaign_csv(tmp)}
    for key, value in out.items():
        print(f'    {key!r}: {value!r},')
    sys.exit(0 if out else 1)
