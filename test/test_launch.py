"""launch/servo.launch.py and servo_sim.launch_support, without a ROS install.

``launch`` and ``launch_ros`` are not on PyPI, so the launch file runs here against
stand-ins that record what it builds (the actions, each Node's keyword arguments and its
on_exit callable).  The checks are structural: every argument is declared and validated
before any node exists, every node has an on_exit, and the end conditions (a complete
lockstep run, a node that dies, a shutdown) do what the docs say.  The same launch file was
run with a real ``ros2 launch`` by hand (docs/packaging.md says how and what it showed).
"""
from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest

from servo_sim import launch_support as L
from servo_sim.cli.experiment import SIDE_NODES
from servo_sim.errors import ServoSimError
from servo_sim.presets import run_nodes

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILE = ROOT / 'launch' / 'servo.launch.py'


class Recorded:
    """A stand-in action: its class name and constructor arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub(kind: str) -> type:
    return type(kind, (Recorded,), {})


@pytest.fixture
def launch_file(monkeypatch):
    """The launch file's namespace, loaded against stand-ins of launch and launch_ros."""
    def module(name, **attrs):
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, mod)

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context.configurations[self.name]

    module('launch', LaunchDescription=lambda entities: list(entities))
    module('launch.actions', DeclareLaunchArgument=_stub('DeclareLaunchArgument'),
           LogInfo=_stub('LogInfo'), OpaqueFunction=_stub('OpaqueFunction'),
           Shutdown=_stub('Shutdown'))
    module('launch.substitutions', LaunchConfiguration=LaunchConfiguration)
    module('launch_ros')
    module('launch_ros.actions', Node=_stub('Node'))
    namespace: dict = {}
    exec(compile(LAUNCH_FILE.read_text(), str(LAUNCH_FILE), 'exec'), namespace)
    return namespace


class Context:
    """A stand-in LaunchContext: launch configurations and the shutdown flag."""

    def __init__(self, configurations, is_shutdown=False):
        self.configurations = configurations
        self.is_shutdown = is_shutdown


def _run(launch_file, tmp_path, **given):
    """generate_launch_description(), then its OpaqueFunction with ``given`` (the rest at
    their declared defaults); returns (declared arguments, the actions it returns)."""
    entities = launch_file['generate_launch_description']()
    declared = {e.args[0]: e.kwargs['default_value'] for e in entities
                if type(e).__name__ == 'DeclareLaunchArgument'}
    opaque = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    assert len(opaque) == 1 and entities[-1] is opaque[0]   # arguments first, then nodes
    assert set(given) <= set(declared), set(given) - set(declared)
    context = Context({**declared, 'output': str(tmp_path / 'bag'), **given})
    return declared, opaque[0].kwargs['function'](context)


def _nodes(actions):
    return [a for a in actions if type(a).__name__ == 'Node']


def test_every_argument_is_declared_with_a_description(launch_file, tmp_path):
    declared, _ = _run(launch_file, tmp_path)
    assert list(declared) == [a.name for a in L.ARGUMENTS]
    assert list(declared) == ['preset', 'namespace', 'duration', 'mode', 'use_sim_time',
                              'output', 'overwrite', 'relay_cpus', 'side_cpus']
    for entity in launch_file['generate_launch_description']()[:-1]:
        assert entity.kwargs['description'].strip()


def test_it_starts_every_node_of_the_graph_each_with_on_exit(launch_file, tmp_path):
    _, actions = _run(launch_file, tmp_path)
    nodes = _nodes(actions)
    assert [n.kwargs['executable'] for n in nodes] == list(run_nodes())
    for node in nodes:
        assert node.kwargs['name'] == node.kwargs['executable']
        assert node.kwargs['package'] == 'servo_sim'
        assert callable(node.kwargs['on_exit'])


@pytest.mark.parametrize('given, fragment', [
    ({'preset': 'nope'}, "preset:='nope': unknown preset 'nope'"),
    ({'duration': 'inf'}, 'duration:= must be a finite number > 0 s, not inf'),
    ({'duration': '0'}, 'duration:= must be a finite number > 0 s, not 0.0'),
    ({'duration': 'soon'}, "duration:= must be a finite number > 0 s, not 'soon'"),
    ({'duration': '0.0001'}, 'duration:= 0.0001 s is less than one tick (0.001 s)'),
    ({'namespace': '1bad'}, "namespace:='1bad': Invalid namespace"),
    ({'mode': 'fast'}, "mode:='fast': expected lockstep or realtime"),
    ({'use_sim_time': 'maybe'}, "use_sim_time:='maybe': expected true or false"),
    ({'use_sim_time': 'true', 'mode': 'realtime'}, 'use_sim_time:=true with mode realtime'),
    ({'overwrite': 'yes please'}, "overwrite:='yes please': expected true or false"),
    ({'relay_cpus': 'one'}, "relay_cpus:='one': expected a taskset CPU list"),
    ({'side_cpus': '999'}, "side_cpus:='999': CPU(s) [999] are not available here"),
])
def test_a_bad_argument_ends_the_launch_before_anything_starts(launch_file, tmp_path,
                                                               given, fragment):
    with pytest.raises(RuntimeError) as info:
        _run(launch_file, tmp_path, **given)
    msg = str(info.value)
    assert msg.startswith(f'servo.launch.py: {fragment}'), msg
    assert '\n' not in msg
    assert not (tmp_path / 'bag').exists()  # refused before any run file is written


def test_an_existing_bag_is_refused_unless_overwrite(launch_file, tmp_path, faults):
    bag = tmp_path / 'bag'
    _run(launch_file, tmp_path)   # writes the run file only
    (bag / 'bag_0.mcap').write_bytes(b'an earlier recording')
    (bag / 'metrics.json').write_text('{}')
    with pytest.raises(RuntimeError) as info:
        _run(launch_file, tmp_path)
    msg = str(info.value)
    assert msg.startswith(f'servo.launch.py: {bag}: already holds a bag (bag_0.mcap)'), msg
    assert msg.endswith('or replace it with overwrite:=true') and '\n' not in msg
    assert (bag / 'bag_0.mcap').read_bytes() == b'an earlier recording'
    _run(launch_file, tmp_path, overwrite='true')
    assert sorted(p.name for p in bag.iterdir()) == ['params.yaml']   # the new run file
    faults.add('no data lost by the tools', 'launch into an existing bag', refused=1)


def test_a_bad_parameter_in_the_preset_file_is_one_line(launch_file, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('plant:\n  ros__parameters:\n    gear_ratio: 50\n')
    with pytest.raises(RuntimeError, match=r"bad.yaml:3: parameter 'plant.gear_ratio': 50 "
                       r'\(integer\) is not allowed'):
        _run(launch_file, tmp_path, preset=str(bad))


def _on_exit(nodes, name):
    return next(n.kwargs['on_exit'] for n in nodes if n.kwargs['executable'] == name)


def _event(returncode):
    return types.SimpleNamespace(returncode=returncode)


def test_a_complete_lockstep_run_ends_the_launch(launch_file, tmp_path):
    """The recorder exits 0 once it holds every tick: the launch shuts down (exit 0)."""
    _, actions = _run(launch_file, tmp_path, duration='0.5')
    nodes = _nodes(actions)
    done = _on_exit(nodes, 'recorder')(_event(0), Context({}))
    assert [type(a).__name__ for a in done] == ['LogInfo', 'Shutdown']
    assert done[1].kwargs['reason'] == done[0].kwargs['msg'] == (
        f'servo.launch.py: the run is complete, the recorder closed {tmp_path / "bag"}')
    # the others, stopped by that shutdown, exit quietly: nothing more happens
    for node in nodes:
        assert node.kwargs['on_exit'](_event(0), Context({}, is_shutdown=True)) is None


@pytest.mark.parametrize('name', list(run_nodes()))
@pytest.mark.parametrize('returncode, how', [(1, 'exited with code 1'),
                                             (-9, 'was killed by signal 9'),
                                             (0, 'exited with code 0')])
def test_a_node_that_dies_ends_the_launch_with_an_error(launch_file, tmp_path, name,
                                                        returncode, how):
    """Raised in an event handler, launch logs it as one ERROR line, shuts every node down
    and exits 1 (LaunchService.run_async)."""
    _, actions = _run(launch_file, tmp_path)
    on_exit = _on_exit(_nodes(actions), name)
    if name == 'recorder' and returncode == 0:
        return  # the complete run, above
    with pytest.raises(RuntimeError) as info:
        on_exit(_event(returncode), Context({}))
    assert str(info.value) == (f'servo.launch.py: node {name} {how} before the run was '
                               f'complete (its log is above); stopping every node')


@pytest.mark.parametrize('mode, stops', [('lockstep', False), ('realtime', True)])
def test_in_real_time_the_recorder_closes_once_the_plant_finished(launch_file, tmp_path, mode,
                                                                  stops):
    """Lockstep counts ticks (stop_after_ticks); real time ends on the plant's 'finished'
    (stop_when_finished), so a real-time launch ends by itself too."""
    from servo_sim.params import load_config
    _, actions = _run(launch_file, tmp_path, mode=mode, duration='1')
    recorder = load_config(tmp_path / 'bag' / 'params.yaml')['recorder']
    assert recorder['stop_when_finished'] is stops
    assert recorder['stop_after_ticks'] == (0 if stops else 1001)
    on_exit = _on_exit(_nodes(actions), 'recorder')
    assert on_exit(_event(0), Context({}, is_shutdown=True)) is None   # Ctrl-C: quiet
    assert type(on_exit(_event(0), Context({}))[-1]).__name__ == 'Shutdown'


@pytest.mark.parametrize('relay_cpus, side_cpus', [('', ''), ('1', '0'), ('1', '0,1')])
def test_launch_file_pins_like_the_runner(launch_file, tmp_path, relay_cpus, side_cpus):
    _, actions = _run(launch_file, tmp_path, preset='full_kp30', namespace='ns',
                      relay_cpus=relay_cpus, side_cpus=side_cpus)
    assert set(L.SIDE_NODES) == SIDE_NODES
    for node in _nodes(actions):
        cpus = side_cpus if node.kwargs['executable'] in SIDE_NODES else relay_cpus
        assert node.kwargs['prefix'] == (f'taskset -c {cpus}' if cpus else None)


@pytest.mark.parametrize('given, duration, mode', [
    ({}, None, None),                                       # the preset's duration and mode
    ({'duration': '2.5'}, 2.5, None),
    ({'duration': '1', 'mode': 'realtime'}, 1.0, 'realtime'),
])
def test_launch_file_configures_the_nodes_as_the_runner_does(launch_file, tmp_path, given,
                                                             duration, mode):
    """Every node gets the run file the runner would write for the same preset, duration
    and mode (run duration, recorder output, stop_after_ticks, embedded config), except that
    the plant starts by itself."""
    from servo_sim.cli.experiment import Runner
    from servo_sim.params import load_config
    from servo_sim.presets import load
    _, actions = _run(launch_file, tmp_path, preset='friction_compensated', **given)
    run_file = tmp_path / 'bag' / 'params.yaml'
    assert {tuple(n.kwargs['parameters']) for n in _nodes(actions)} == {(str(run_file),)}
    name, config = load('friction_compensated')
    expected = Runner(name=name, config=config, out=tmp_path / 'bag', duration=duration,
                      mode=mode).config
    expected['plant']['autostart'] = True
    expected['recorder']['stop_when_finished'] = mode == 'realtime'
    got = load_config(run_file)
    assert got == expected
    seconds = duration or config['experiment']['duration']
    assert (got['plant']['duration'], got['plant']['hold_at_tick']) == (seconds, 0)
    assert got['recorder']['output'] == str(tmp_path / 'bag')
    assert expected['recorder']['stop_after_ticks'] == (
        0 if mode == 'realtime' else round(seconds * 1000) + 1)


def test_use_sim_time_goes_to_every_node(launch_file, tmp_path):
    from servo_sim.params import load_config
    _run(launch_file, tmp_path, use_sim_time='true')
    got = load_config(tmp_path / 'bag' / 'params.yaml')
    assert {n: v['use_sim_time'] for n, v in got.items() if 'use_sim_time' in v} == \
        dict.fromkeys(run_nodes(), True)


@pytest.mark.parametrize('namespace, remapped, bag', [
    ('', [], 'bags/linear'), ('joint2', ['/joint2/clock'], 'bags/joint2/linear'),
    ('/a/b/', ['/a/b/clock'], 'bags/a/b/linear')])
def test_a_namespaced_graph_gets_its_own_clock_and_bag(launch_file, tmp_path, monkeypatch,
                                                       namespace, remapped, bag):
    monkeypatch.chdir(tmp_path)
    entities = launch_file['generate_launch_description']()
    declared = {e.args[0]: e.kwargs['default_value'] for e in entities[:-1]}
    actions = entities[-1].kwargs['function'](Context({**declared, 'namespace': namespace}))
    for node in _nodes(actions):
        assert node.kwargs['namespace'] == ('/' + namespace.strip('/') if namespace else '')
        assert node.kwargs['remappings'] == [('/clock', to) for to in remapped]
    assert (tmp_path / bag / 'params.yaml').is_file()


def test_notes_and_a_model_mismatch_are_logged(launch_file, tmp_path):
    params = tmp_path / 'mine.yaml'
    params.write_text('plant:\n  ros__parameters:\n    gear_ratio: 50.0\n    kpp: 1\n'
                      'friction_compensator:\n  ros__parameters:\n    gear_ratio: 60.0\n')
    _, actions = _run(launch_file, tmp_path, preset=str(params))
    logged = [a.kwargs['msg'] for a in actions if type(a).__name__ == 'LogInfo']
    assert any("no node of the graph declares 'kpp'" in m for m in logged)
    assert any('deliberate model mismatch' in m and 'gear_ratio = 60 (plant: 50)' in m
               for m in logged)


def test_check_arguments_reports_the_first_bad_one_only():
    with pytest.raises(ServoSimError) as info:
        L.check_arguments({'mode': 'x', 'duration': 'y'})
    assert str(info.value).startswith("mode:='x'")
