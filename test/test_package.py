"""Packaging checks: package.xml, setup.py entry points, the .venv, and a real colcon build/test.

The colcon part copies the package sources into a temporary directory and runs the
venv's `colcon build` and `colcon test` there (restricted to test/test_smoke_colcon.py,
so the suite never recurses into itself).
"""
import ast
import re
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


ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / '.venv'
PKG = 'servo_sim'
NESTED_ENV = 'SERVO_SIM_INSIDE_COLCON_TEST'
SOURCE_ITEMS = ('package.xml', 'setup.py', 'setup.cfg', 'README.md', 'resource', PKG,
                'config', 'launch', 'examples', 'test')
LAUNCHED_NODES = {'plant', 'encoder', 'step_reference', 'p_controller', 'lead_compensator',
                  'friction_compensator', 'recorder'}
REQUIRED_EXECUTABLES = LAUNCHED_NODES | {'replay', 'experiment', 'report', 'reindex',
                                         'verify', 'servo_benchmark'}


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
    assert sorted(p.name for p in (share / 'examples').glob('*.py')) == \
        _source_files('examples/*.py') == ['pid_controller.py']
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


def _printed_strings():
    """(module, line, text) of every string the package can print: string constants that
    are not docstrings, and the first docstring line of the modules of executables (their
    --help)."""
    out = []
    for path in sorted((ROOT / PKG).rglob('*.py')):
        tree = ast.parse(path.read_text())
        bare = {id(node.value) for node in ast.walk(tree) if isinstance(node, ast.Expr)}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and id(node) not in bare and not node.value.startswith('<!--')):
                out.append((path.name, node.lineno, node.value))
        doc = ast.get_docstring(tree)
        if doc and path.parent.name in ('nodes', 'cli'):
            out.append((path.name, 1, doc.splitlines()[0]))
    return out


def test_nothing_printed_refers_to_documents_outside_the_package():
    """An installed package has no SPEC, README or docs/ to refer to."""
    strings = _printed_strings()
    assert len(strings) > 500  # the scan sees the package's messages
    found = [s for s in strings if re.search(r'SPEC|README|docs/', s[2])]
    assert not found, found
