"""Packaging checks: package.xml, setup.py entry points, the .venv, and a real colcon build/test.

The colcon part copies the package sources into a temporary directory and runs the
venv's `colcon build` and `colcon test` there (restricted to test/test_smoke_colcon.py,
so the suite never recurses into itself).
"""
import ast
import configparser
import importlib
import importlib.metadata
import os
from pathlib import Path
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import pytest

from servo_sim.cli.experiment import SIDE_NODES

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / '.venv'
PKG = 'servo_sim'
NESTED_ENV = 'SERVO_SIM_INSIDE_COLCON_TEST'
SOURCE_ITEMS = ('package.xml', 'setup.py', 'setup.cfg', 'README.md', 'resource', PKG,
                'config', 'launch', 'test')
LAUNCHED_NODES = {'plant', 'encoder', 'step_reference', 'p_controller', 'lead_compensator',
                  'friction_compensator', 'recorder'}
REQUIRED_EXECUTABLES = LAUNCHED_NODES | {'replay', 'experiment', 'report', 'reindex',
                                         'servo_benchmark'}


def _literal(path, name):
    """Return the literal value assigned to the module-level name in a Python file."""
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', None) == name:
            return ast.literal_eval(node.value)
    raise AssertionError(f'{path.name} has no literal {name}')


def console_scripts():
    """Return {executable: 'module:function'} from setup.py's CONSOLE_SCRIPTS."""
    specs = _literal(ROOT / 'setup.py', 'CONSOLE_SCRIPTS')
    scripts = dict(tuple(part.strip() for part in spec.split('=')) for spec in specs)
    assert len(scripts) == len(specs), 'duplicate executable names in CONSOLE_SCRIPTS'
    return scripts


def _source_files(pattern):
    return sorted(p.name for p in ROOT.glob(pattern))


# --- static checks ---------------------------------------------------------------------

def test_package_xml_parses_with_catkin_pkg():
    from catkin_pkg.package import parse_package
    pkg = parse_package(str(ROOT / 'package.xml'))  # validates; raises on errors
    assert pkg.package_format == 3
    assert pkg.name == PKG
    assert pkg.version == '0.1.0'
    assert pkg.get_build_type() == 'ament_python'
    assert [str(lic) for lic in pkg.licenses] == ['Apache-2.0']
    assert pkg.maintainers and all('@' in m.email for m in pkg.maintainers)
    exec_depends = {d.name for d in pkg.exec_depends}
    for dep in ('rclpy', 'std_msgs', 'sensor_msgs', 'rosgraph_msgs', 'builtin_interfaces',
                'diagnostic_msgs', 'rcl_interfaces', 'std_srvs', 'python3-numpy',
                'python3-yaml', 'python3-matplotlib', 'python3-mcap'):
        assert dep in exec_depends, dep
    assert 'python3-pytest' in {d.name for d in pkg.test_depends}


def test_setup_py_names_every_executable_once():
    scripts = console_scripts()
    assert set(scripts) == REQUIRED_EXECUTABLES
    for name, target in scripts.items():
        module, _, func = target.partition(':')
        assert func == 'main', target
        if name in LAUNCHED_NODES or name == 'replay':
            assert module == f'{PKG}.nodes.{name}', target
        else:
            assert module.startswith(f'{PKG}.cli.'), target
    assert scripts['servo_benchmark'] == f'{PKG}.cli.benchmark:main'


def test_setup_cfg_installs_scripts_for_ros2_run():
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.read(ROOT / 'setup.cfg')
    assert cfg['develop']['script_dir'] == '$base/lib/servo_sim'
    assert cfg['install']['install_scripts'] == '$base/lib/servo_sim'
    assert cfg['flake8']['max-line-length'] == '99'
    assert (ROOT / 'resource' / PKG).is_file()


def test_launch_file_is_valid_python_and_starts_every_node():
    path = ROOT / 'launch' / 'servo.launch.py'
    source = path.read_text()
    compile(source, str(path), 'exec')
    assert 'def generate_launch_description' in source
    nodes = set(_literal(path, 'NODE_EXECUTABLES'))
    assert nodes == LAUNCHED_NODES
    assert nodes <= set(console_scripts())
    assert "'preset', default_value='linear'" in source
    assert "'namespace'" in source


def test_readme_scripts_are_executable():
    for rel in ('run_tests.sh', 'run_experiments.sh', 'scripts/bootstrap.sh', '.ci/run'):
        path = ROOT / rel
        assert path.is_file() and os.access(path, os.X_OK), rel


# --- the project's .venv (set up by scripts/bootstrap.sh) ------------------------------

def _in_project_venv():
    return Path(sys.prefix).resolve() == VENV.resolve()


@pytest.mark.skipif(not _in_project_venv(), reason="not running in the project's .venv")
def test_venv_has_every_executable_and_current_entry_points():
    dist = importlib.metadata.distribution(PKG)
    installed = {ep.name: ep.value for ep in dist.entry_points
                 if ep.group == 'console_scripts'}
    assert installed == console_scripts(), 'stale install: run scripts/bootstrap.sh'
    for name in installed:
        exe = VENV / 'bin' / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe


@pytest.mark.parametrize('name', sorted(REQUIRED_EXECUTABLES))
def test_entry_point_resolves_to_a_callable(name):
    target = console_scripts()[name]
    module, _, func = target.partition(':')
    try:
        entry = getattr(importlib.import_module(module), func)
    except (ImportError, AttributeError) as exc:
        pytest.fail(f'executable {name}: {target} does not resolve: {exc!r}')
    assert callable(entry), target


# --- colcon build / colcon test in a temporary copy -------------------------------------

def _colcon_env(tmp):
    env = dict(os.environ)
    env['PATH'] = os.pathsep.join([str(Path(sys.executable).parent), env.get('PATH', '')])
    env['COLCON_HOME'] = str(tmp / 'colcon_home')  # ignore any user colcon configuration
    env.pop('PYTEST_ADDOPTS', None)
    env[NESTED_ENV] = '1'
    return env


def _run(cmd, tmp, env, timeout=240):
    proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, (
        f'{" ".join(map(str, cmd))} failed ({proc.returncode}):\n'
        f'{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}')
    return proc


@pytest.fixture(scope='module')
def colcon_ws(tmp_path_factory):
    if os.environ.get(NESTED_ENV):
        pytest.skip('already inside the colcon test of test_package.py')
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        colcon = shutil.which('colcon')
    if not colcon:
        pytest.skip('colcon is not installed')
    tmp = tmp_path_factory.mktemp('colcon')
    src = tmp / 'src' / PKG
    src.mkdir(parents=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.egg-info', '.pytest_cache')
    for item in SOURCE_ITEMS:
        path = ROOT / item
        if path.is_dir():
            shutil.copytree(path, src / item, ignore=ignore)
        elif path.is_file():
            shutil.copy2(path, src / item)
    (src / 'config').mkdir(exist_ok=True)
    env = _colcon_env(tmp)
    common = ['--base-paths', str(src), '--build-base', str(tmp / 'build'),
              '--install-base', str(tmp / 'install')]
    _run([str(colcon), '--log-base', str(tmp / 'log'), 'build', *common], tmp, env)
    return {'tmp': tmp, 'src': src, 'colcon': str(colcon), 'common': common, 'env': env,
            'prefix': tmp / 'install' / PKG}


def test_colcon_build_installs_ament_layout(colcon_ws):
    prefix = colcon_ws['prefix']
    for name in console_scripts():
        exe = prefix / 'lib' / PKG / name
        assert exe.is_file() and os.access(exe, os.X_OK), f'{exe} missing (ros2 run)'
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    assert (prefix / 'share' / PKG / 'package.xml').is_file()
    share = prefix / 'share' / PKG
    assert sorted(p.name for p in (share / 'config').glob('*.yaml')) == \
        _source_files('config/*.yaml')
    assert sorted(p.name for p in (share / 'launch').glob('*.launch.py')) == \
        _source_files('launch/*.launch.py')
    assert _source_files('launch/*.launch.py'), 'no launch file in the source tree'
    pyver = f'python{sys.version_info.major}.{sys.version_info.minor}'
    assert (prefix / 'lib' / pyver / 'site-packages' / PKG / '__init__.py').is_file()
    assert not (prefix / 'lib' / pyver / 'site-packages' / 'test').exists()


def test_colcon_test_runs_the_pytest_suite(colcon_ws):
    env = dict(colcon_ws['env'])
    env['SERVO_SIM_EXPECT_WORKSPACE'] = str(colcon_ws['tmp'])
    _run([colcon_ws['colcon'], '--log-base', str(colcon_ws['tmp'] / 'log'), 'test',
          *colcon_ws['common'], '--return-code-on-test-failure',
          '--pytest-args', 'test/test_smoke_colcon.py'], colcon_ws['tmp'], env)
    junit = colcon_ws['tmp'] / 'build' / PKG / 'pytest.xml'
    root = ElementTree.parse(junit).getroot()
    suite = root if root.tag == 'testsuite' else root.find('testsuite')
    tests = int(suite.get('tests'))
    bad = int(suite.get('failures')) + int(suite.get('errors'))
    assert tests >= 1 and bad == 0, ElementTree.tostring(root, encoding='unicode')[:2000]
    names = {case.get('name') for case in suite.iter('testcase')}
    assert 'test_package_imports' in names, names


def _load_launch_file_with_stubs(monkeypatch):
    """The launch file with stand-ins for launch/launch_ros (not on PyPI) that record what it
    builds: Node(...) keyword arguments and LaunchConfiguration names."""
    import types

    def module(name, **attrs):
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, mod)
        return mod

    class Config:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    class Node:
        def __init__(self, **kwargs):
            self.kwargs = kwargs

    module('launch', LaunchDescription=list)
    module('launch.actions', DeclareLaunchArgument=lambda *a, **k: (a, k),
           OpaqueFunction=lambda function: function)
    module('launch.substitutions', LaunchConfiguration=Config)
    module('launch_ros')
    module('launch_ros.actions', Node=Node)
    module('ament_index_python')
    module('ament_index_python.packages', get_package_share_directory=lambda pkg: str(ROOT))
    namespace: dict = {}
    path = ROOT / 'launch' / 'servo.launch.py'
    exec(compile(path.read_text(), str(path), 'exec'), namespace)
    return namespace


def _launch(monkeypatch, tmp_path, **given):
    """Run the launch file's ``launch_nodes`` with launch arguments ``given`` (the others at
    their defaults); return the launch namespace and the Node stand-ins."""
    launch = _load_launch_file_with_stubs(monkeypatch)
    declared = {a[0][0]: a[1]['default_value']
                for a in launch['generate_launch_description']()[:-1]}
    assert set(given) <= set(declared)
    context = {**declared, 'output': str(tmp_path / 'bag'), **given}
    return launch, launch['launch_nodes'](context)


@pytest.mark.parametrize('relay_cpus, side_cpus', [('', ''), ('1', '0'), ('2-3', '0,1')])
def test_launch_file_pins_like_the_runner(relay_cpus, side_cpus, monkeypatch, tmp_path):
    launch, nodes = _launch(monkeypatch, tmp_path, preset='full_kp30', namespace='ns',
                            relay_cpus=relay_cpus, side_cpus=side_cpus)
    args = [a[0][0] for a in launch['generate_launch_description']()[:-1]]
    assert args == ['preset', 'namespace', 'duration', 'mode', 'output', 'relay_cpus',
                    'side_cpus']
    assert set(launch['SIDE_NODES']) == SIDE_NODES
    assert [n.kwargs['executable'] for n in nodes] == list(_literal(
        ROOT / 'launch' / 'servo.launch.py', 'NODE_EXECUTABLES'))
    for node in nodes:
        side = node.kwargs['executable'] in launch['SIDE_NODES']
        cpus = side_cpus if side else relay_cpus
        assert node.kwargs['prefix'] == (f'taskset -c {cpus}' if cpus else None)


@pytest.mark.parametrize('given, duration, mode', [
    ({}, None, None),                                       # the preset's duration and mode
    ({'duration': '2.5'}, 2.5, None),
    ({'duration': '1', 'mode': 'realtime'}, 1.0, 'realtime'),
])
def test_launch_file_configures_the_nodes_as_the_runner_does(given, duration, mode,
                                                             monkeypatch, tmp_path):
    """Every node gets the run file the runner would write for the same preset, duration
    and mode (run duration, recorder output, stop_after_ticks, embedded config), except that
    the plant starts by itself."""
    from servo_sim.cli.experiment import Runner
    from servo_sim.params import load_config
    from servo_sim.presets import load
    _, nodes = _launch(monkeypatch, tmp_path, preset='friction_compensated', **given)
    run_file = tmp_path / 'bag' / 'params.yaml'
    assert {tuple(n.kwargs['parameters']) for n in nodes} == {(str(run_file),)}
    name, config = load('friction_compensated')
    expected = Runner(name=name, config=config, out=tmp_path / 'bag', duration=duration,
                      mode=mode).config
    expected['plant']['autostart'] = True
    got = load_config(run_file)
    assert got == expected
    seconds = duration or config['experiment']['duration']
    assert (got['plant']['duration'], got['plant']['hold_at_tick']) == (seconds, 0)
    assert got['recorder']['output'] == str(tmp_path / 'bag')
    assert expected['recorder']['config_file'] == str(run_file)
    assert expected['recorder']['stop_after_ticks'] == (
        0 if mode == 'realtime' else round((duration or config['experiment']['duration'])
                                           * 1000) + 1)


@pytest.mark.parametrize('namespace, remapped', [('', []), ('joint2', ['/joint2/clock']),
                                                 ('/a/b/', ['/a/b/clock'])])
def test_launch_file_gives_a_namespaced_graph_its_own_clock(namespace, remapped, monkeypatch,
                                                            tmp_path):
    _, nodes = _launch(monkeypatch, tmp_path, namespace=namespace)
    for node in nodes:
        assert node.kwargs['namespace'] == ('/' + namespace.strip('/') if namespace else '')
        assert node.kwargs['remappings'] == [('/clock', to) for to in remapped]


@pytest.mark.parametrize('given, fragment', [
    ({'preset': 'nope'}, "unknown preset 'nope'"),
    ({'duration': 'inf'}, '--duration must be a finite number > 0 s, not inf'),
    ({'duration': '0'}, '--duration must be a finite number > 0 s, not 0.0'),
    ({'duration': 'soon'}, "--duration must be a finite number > 0 s, not 'soon'"),
    ({'duration': '0.0001'}, '--duration 0.0001 s is less than one tick (0.001 s)'),
    ({'namespace': '1bad'}, "--namespace '1bad': Invalid namespace"),
])
def test_launch_file_refuses_bad_arguments_with_one_line(given, fragment, monkeypatch,
                                                         tmp_path):
    with pytest.raises(RuntimeError) as info:
        _launch(monkeypatch, tmp_path, **given)
    assert str(info.value).startswith(f'servo.launch.py: {fragment}'), str(info.value)
    assert '\n' not in str(info.value)
    assert not (tmp_path / 'bag').exists()  # refused before any run file is written
