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


# the modules whose public functions carry numpydoc sections so far (issue 19: all of core/)
NUMPYDOC = ('avo_ismc/core/guidance.py', 'avo_ismc/core/dynamics.py',
            'avo_ismc/core/avo/hulls.py', 'avo_ismc/core/avo/conservative.py',
            'avo_ismc/core/avo/search.py', 'avo_ismc/core/avo/compiled.py')


def test_public_functions_have_numpydoc_parameters_and_returns():
    import ast
    missing = []
    for rel in NUMPYDOC:
        with open(os.path.join(REPO, rel), encoding='utf-8') as f:
            tree = ast.parse(f.read())
        scopes = [(None, tree)] + [(node.name, node) for node in tree.body
                                   if isinstance(node, ast.ClassDef)
                                   and not node.name.startswith('_')]
        for owner, scope in scopes:
            for node in scope.body:
                if not isinstance(node, ast.FunctionDef) or node.name.startswith('_'):
                    continue
                if any(isinstance(d, ast.Name) and d.id == 'property'
                       for d in node.decorator_list):
                    continue
                doc = ast.get_docstring(node) or ''
                name = f'{rel}: {owner + "." if owner else ""}{node.name}'
                args = [a.arg for a in node.args.args + node.args.kwonlyargs
                        if a.arg not in ('self', 'cls')]
                if args and 'Parameters\n----------' not in doc:
                    missing.append(f'{name}: no Parameters section')
                returns = any(isinstance(n, ast.Return) and n.value is not None
                              for n in ast.walk(node)
                              if not isinstance(n, ast.FunctionDef) or n is node)
                if returns and 'Returns\n-------' not in doc:
                    missing.append(f'{name}: no Returns section')
    assert not missing, '\n'.join(missing)
