"""Layer 4: the package as ROS tools see it: package.xml, colcon build, `ros2 run` lookup."""

import configparser
import os
import re
import shutil
import signal
import subprocess
import sys

from catkin_pkg.package import parse_package
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Every executable `ros2 run avo_ismc <name>` must find.
EXECUTABLES = ['simulate', 'guidance_node', 'velocity_controller_node',
               'plant_simulator_node', 'obstacle_publisher_node', 'lockstep_stepper',
               'vehicle_process', 'orchestrator', 'analyze', 'px4_bridge_node']
# the arguments an executable needs to start (vehicle_process: the vehicle's id)
START_ARGS = {'vehicle_process': ['v00']}
# the start-up lines of each node executable, started bare: each node's own, in realtime
START_LINES = {'guidance_node': ['] [guidance]: realtime guidance for ismc'],
               'velocity_controller_node': ['] [velocity_controller]: realtime ismc controller'],
               'plant_simulator_node': ['] [plant_simulator]: realtime plant, dt 0.01 s'],
               'obstacle_publisher_node': ['] [obstacle_publisher]: 45 obstacles from paper '
                                           'scenario, realtime'],
               'lockstep_stepper': ['] [lockstep_stepper]: lockstep stepper of'],
               'vehicle_process': ['] [v00.guidance]: ', '] [v00.velocity_controller]: ',
                                   '] [v00.plant_simulator]: '],
               'px4_bridge_node': ['] [px4_bridge]: PX4 bridge: /fmu/out/vehicle_odometry']}
CLI_EXECUTABLES = {'simulate', 'orchestrator', 'analyze'}
# a node that needs px4_msgs, which the PyPI wheels lack: without it, it says so and exits 2
PX4_BRIDGE = 'px4_bridge_node'
ROS_DEPENDENCIES = {'rclpy', 'nav_msgs', 'geometry_msgs', 'rosgraph_msgs', 'visualization_msgs',
                    'python3-numpy'}


def test_package_xml_is_valid_for_catkin_pkg():
    pkg = parse_package(os.path.join(REPO, 'package.xml'))
    pkg.validate()      # raises on an invalid maintainer e-mail, missing license, ...
    assert pkg.package_format == 3
    assert pkg.name == 'avo_ismc'
    assert pkg.get_build_type() == 'ament_python'
    assert pkg.licenses and pkg.maintainers and pkg.maintainers[0].email
    assert ROS_DEPENDENCIES <= {d.name for d in pkg.exec_depends}


def test_setup_cfg_installs_scripts_where_ros2_run_looks():
    cfg = configparser.ConfigParser()
    cfg.read(os.path.join(REPO, 'setup.cfg'))
    assert cfg['develop']['script_dir'] == '$base/lib/avo_ismc'
    assert cfg['install']['install_scripts'] == '$base/lib/avo_ismc'


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """A fresh `colcon build` of the package into a temporary install base."""
    colcon = shutil.which('colcon')
    assert colcon, 'colcon is not on PATH (run the tests through scripts/env.sh)'
    base = tmp_path_factory.mktemp('colcon')
    # build a copy of the sources, as a user's workspace would hold them
    src = base / 'src' / 'avo_ismc'
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        '.venv', 'build', 'install', 'log', '.git', '__pycache__', '*.egg-info', 'runs'))
    # its install would compile the decision kernel (setup.py, 25 s here): the source tree's
    # cache is copied in instead; test_a_plain_colcon_build_starts_a_node_without_compiling
    # checks the compile of the build itself, on the workspace's own install
    proc = subprocess.run(
        [colcon, '--log-base', str(base / 'log'), 'build', '--base-paths', str(base / 'src'),
         '--build-base', str(base / 'build'), '--install-base', str(base / 'install')],
        cwd=base, capture_output=True, text=True, timeout=600,
        env=dict(os.environ, AVO_ISMC_SKIP_KERNEL_BUILD='1'))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'avo_ismc' in proc.stdout
    _copy_kernel_cache(base / 'install')
    return base / 'install'


def _copy_kernel_cache(install):
    """
    Give the install numba's cache of the source tree's kernel, as scripts/setup.sh does.

    numba keys its cache on the source file's time and size, which the copy and the build keep;
    without it each node of the install would compile the kernel (about a minute) at start.
    """
    cache = os.path.join(REPO, 'avo_ismc', 'core', 'avo', '__pycache__')
    site = (install / 'avo_ismc' / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}'
            / 'site-packages' / 'avo_ismc' / 'core' / 'avo' / '__pycache__')
    site.mkdir(parents=True, exist_ok=True)
    for name in os.listdir(cache) if os.path.isdir(cache) else ():
        if name.startswith('kernel.') and name.endswith(('.nbi', '.nbc')):
            shutil.copy2(os.path.join(cache, name), site / name)


def _env_with_prefix(install):
    env = dict(os.environ)
    underlay = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                if p and not p.startswith(REPO + os.sep + 'install')]
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(install / 'avo_ismc')] + underlay)
    site = install / 'avo_ismc' / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}'
    env['PYTHONPATH'] = str(site / 'site-packages')
    return env


def test_ros2_run_lookup_finds_every_executable(colcon_install):
    """What `ros2 run avo_ismc <exe>` does: ament index -> <prefix>/lib/avo_ismc/<exe>."""
    env = _env_with_prefix(colcon_install)
    code = ('import os, sys\n'
            'from ament_index_python.packages import get_package_prefix\n'
            'prefix = get_package_prefix("avo_ismc")\n'
            'for exe in sys.argv[1:]:\n'
            '    path = os.path.join(prefix, "lib", "avo_ismc", exe)\n'
            '    assert os.path.isfile(path) and os.access(path, os.X_OK), path\n'
            '    print(path)\n')
    proc = subprocess.run([sys.executable, '-c', code] + EXECUTABLES, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    paths = proc.stdout.split()
    assert len(paths) == len(EXECUTABLES)
    px4_msgs = subprocess.run([sys.executable, '-c', 'import px4_msgs'], env=env,
                              capture_output=True, timeout=60).returncode == 0
    assert all(path.startswith(str(colcon_install)) for path in paths)
    # every executable at once: the commands print their usage, the nodes start and stop
    from ros_helpers import IsolatedDomain, LineReader
    started, domains = {}, []
    try:
        for path in paths:
            name = os.path.basename(path)
            if name in CLI_EXECUTABLES:
                started[name] = subprocess.Popen([path, '--help'], env=env, text=True,
                                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
                continue
            domains.append(IsolatedDomain())
            node_env = dict(env, ROS_DOMAIN_ID=str(domains[-1].domain_id),
                            ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
            proc = subprocess.Popen([path] + START_ARGS.get(name, []), env=node_env, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            started[name] = (proc, LineReader(proc.stdout))
        for name, item in started.items():
            if name in CLI_EXECUTABLES:
                out, err = item.communicate(timeout=120)
                assert item.returncode == 0 and 'usage:' in out, (name, err)
            elif name == PX4_BRIDGE and not px4_msgs:
                assert item[0].wait(timeout=120) == 2, item[1].text(5.0)
                assert 'px4_bridge_node needs px4_msgs' in item[1].text(5.0)
            else:
                for line in START_LINES[name]:      # the node's own start-up log lines
                    item[1].wait_for(line, 120)
                item[0].send_signal(signal.SIGINT)
        for name, item in started.items():
            if name not in CLI_EXECUTABLES and (name != PX4_BRIDGE or px4_msgs):
                assert item[0].wait(timeout=30) == 0, (name, item[1].text(5.0))
    finally:
        for item in started.values():
            proc = item if isinstance(item, subprocess.Popen) else item[0]
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
        for domain in domains:
            domain.release()


def test_a_plain_colcon_build_starts_a_node_without_compiling():
    """
    The workspace's install (``colcon build`` in scripts/setup.sh, which only runs colcon for
    it): its install step compiled the decision kernel (setup.py), so guidance_node loads every
    kernel function from numba's cache and compiles none (numba's own cache log says so).
    """
    from ros_helpers import IsolatedDomain, LineReader
    site = os.path.join(REPO, 'install', 'avo_ismc', 'lib',
                        f'python{sys.version_info[0]}.{sys.version_info[1]}', 'site-packages')
    cache = os.path.join(site, 'avo_ismc', 'core', 'avo', '__pycache__')
    assert any(name.startswith('kernel.') and name.endswith('.nbc')
               for name in os.listdir(cache)), cache
    domain = IsolatedDomain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain.domain_id), NUMBA_DEBUG_CACHE='1',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(['bash', os.path.join(REPO, 'scripts', 'ros2_run.sh'), 'avo_ismc',
                             'guidance_node'], env=env, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        lines = LineReader(proc.stdout)
        lines.wait_for('realtime guidance for ismc', 120)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
        log = lines.text(5.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        domain.release()
    assert 'kernel compiled' in log and 'data loaded from' in log, log
    loaded = [line for line in log.splitlines() if 'data loaded from' in line]
    assert all(site in line for line in loaded), loaded[:3]
    assert 'data saved to' not in log, [line for line in log.splitlines() if 'saved' in line]


def test_installed_share_holds_package_xml_and_config(colcon_install):
    env = _env_with_prefix(colcon_install)
    code = ('from ament_index_python.packages import get_package_share_directory as g\n'
            'import os\n'
            'share = g("avo_ismc")\n'
            'print(os.path.isfile(os.path.join(share, "package.xml")))\n'
            'print(os.path.isfile(os.path.join(share, "config", "paper_scenario.yaml")))\n')
    proc = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.stdout.split() == ['True', 'True'], proc.stderr


def test_console_scripts_are_the_executables_listed_here():
    import ast
    tree = ast.parse(open(os.path.join(REPO, 'setup.py')).read())
    scripts = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
               and isinstance(n.value, str) and ' = avo_ismc.' in n.value]
    assert sorted(s.split(' = ')[0] for s in scripts) == sorted(EXECUTABLES)


def test_ros2_run_script_of_the_readme():
    """scripts/ros2_run.sh, the README's stand-in for `ros2 run`, uses the same lookup."""
    proc = subprocess.run(['bash', os.path.join(REPO, 'scripts', 'ros2_run.sh'), 'avo_ismc',
                           'simulate', '--help'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert 'usage: simulate' in proc.stdout
    bad = subprocess.run(['bash', os.path.join(REPO, 'scripts', 'ros2_run.sh'), 'avo_ismc',
                          'no_such_exe'], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and 'no executable no_such_exe' in bad.stderr


def _project_imports(path, package):
    """Yield ``(module, at_top)`` for every import of ``avo_ismc`` in a source file."""
    import ast
    with open(path, encoding='utf-8') as f:
        tree = ast.parse(f.read())
    parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')[:len(package.split('.')) - node.level + 1]
                name = '.'.join(base + ([node.module] if node.module else []))
                names = [name] + [f'{name}.{alias.name}' for alias in node.names]
            else:
                names = [node.module] + [f'{node.module}.{alias.name}' for alias in node.names]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        else:
            continue
        scope = parents.get(node)
        while scope is not None and not isinstance(
                scope, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Module)):
            scope = parents.get(scope)
        for name in names:
            if name and name.split('.')[0] == 'avo_ismc':
                yield name, isinstance(scope, ast.Module)


def _modules():
    """Return ``{module name: file}`` of every module of the package."""
    out = {}
    for folder, _, files in os.walk(os.path.join(REPO, 'avo_ismc')):
        for name in files:
            if name.endswith('.py'):
                rel = os.path.relpath(os.path.join(folder, name), REPO)[:-3].split(os.sep)
                if rel[-1] == '__init__':
                    rel = rel[:-1]
                out['.'.join(rel)] = os.path.join(folder, name)
    return out


def _graph(modules):
    """Return ``({module: imported project modules}, [imports inside a function of core/])``."""
    graph, inside = {}, []
    for name, path in modules.items():
        package = name if path.endswith('__init__.py') else name.rpartition('.')[0]
        edges = set()
        for target, at_top in _project_imports(path, package):
            if target in modules and target != name:
                edges.add(target)
                if not at_top and name.startswith('avo_ismc.core'):
                    inside.append(f'{name} imports {target} inside a function')
        graph[name] = edges
    return graph, inside


def test_the_import_graph_has_no_cycle_and_the_core_imports_at_the_top():
    graph, inside = _graph(_modules())
    assert not inside, '\n'.join(inside)
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = 'open'
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 'open':
                cycles.append(' -> '.join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 'done'

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert len(graph) > 40
    assert not cycles, '\n'.join(cycles)


#: the packages of avo_ismc, each allowed to import only those listed after it (and itself)
LAYERS = ('avo_ismc.cli', 'avo_ismc.campaign', 'avo_ismc.ros.orchestration', 'avo_ismc.ros.nodes',
          'avo_ismc.flight_report', 'avo_ismc.bag', 'avo_ismc.analysis', 'avo_ismc.ros.inputs',
          'avo_ismc.ros.wire', 'avo_ismc.core')


def _layer(module):
    return next((i for i, layer in enumerate(LAYERS)
                 if module == layer or module.startswith(layer + '.')), None)


def test_the_packages_depend_one_way_and_no_folder_is_crowded():
    modules = _modules()
    graph, _ = _graph(modules)
    upward = [f'{name} imports {target}' for name, targets in graph.items()
              for target in targets
              if _layer(name) is not None and _layer(target) is not None
              and _layer(target) < _layer(name)]
    assert not upward, '\n'.join(upward)
    outside = [name for name in modules if name not in ('avo_ismc', 'avo_ismc.ros')
               and _layer(name) is None]
    assert not outside, f'in no package of LAYERS: {outside}'
    folders = {}
    for path in modules.values():
        if not path.endswith('__init__.py'):
            folders.setdefault(os.path.dirname(path), []).append(path)
    crowded = {os.path.relpath(f, REPO): len(m) for f, m in folders.items() if len(m) > 10}
    assert not crowded, crowded
    assert not [name for name in modules if name.rpartition('.')[2].startswith('fleet_')]


def _anchor(heading):
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r'[^\w\- ]', '', heading.strip().lower())
    return text.replace(' ', '-')


def test_every_link_of_the_readme_and_docs_resolves():
    """Relative links point at files of the repository, and their #anchors at headings."""
    pages = [os.path.join(REPO, 'README.md')] + sorted(
        os.path.join(REPO, 'docs', name) for name in os.listdir(os.path.join(REPO, 'docs'))
        if name.endswith('.md'))
    broken = []
    for page in pages:
        with open(page, encoding='utf-8') as f:
            text = f.read()
        for target in re.findall(r'\]\(([^)\s]+)\)', text):
            if re.match(r'[a-z]+://', target):
                continue
            path, _, anchor = target.partition('#')
            file = os.path.normpath(os.path.join(os.path.dirname(page), path)) if path else page
            if not os.path.exists(file):
                broken.append(f'{os.path.relpath(page, REPO)}: {target} (no such file)')
                continue
            if anchor and file.endswith('.md'):
                with open(file, encoding='utf-8') as f:
                    headings = {_anchor(h) for h in re.findall(r'^#+ (.+)$', f.read(), re.M)}
                if anchor not in headings:
                    broken.append(f'{os.path.relpath(page, REPO)}: {target} (no such heading)')
    assert pages[1:], 'docs/ has no pages'
    assert not broken, '\n'.join(broken)


def test_the_readme_stays_a_users_page():
    with open(os.path.join(REPO, 'README.md'), encoding='utf-8') as f:
        lines = f.read().splitlines()
    assert len(lines) <= 250, f'README.md has {len(lines)} lines: move reference to docs/'


def test_ci_runs_exactly_the_readme_test_command():
    with open(os.path.join(REPO, 'README.md'), encoding='utf-8') as f:
        readme = f.read()
    block = re.search(r'Run the tests:\s*```bash\n(.+?)\n```', readme, re.S)
    assert block, 'the README has no "Run the tests:" command'
    with open(os.path.join(REPO, '.ci', 'run'), encoding='utf-8') as f:
        lines = [line for line in f.read().splitlines() if line and not line.startswith('#')]
    assert lines[-1] == block.group(1).strip()
