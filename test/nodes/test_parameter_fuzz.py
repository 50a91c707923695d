"""Invalid parameter values through the real ROS interfaces (issue 16 item 3).

Hypothesis draws, for every parameter of the schema (servo_sim.params), values a node must
refuse: another ROS type, a number outside the declared range, nan and inf, a string that
is not one of the choices, any change of a read-only parameter.  Each one goes to a running
node process through its ``set_parameters`` service (what ``ros2 param set`` calls) and
must be refused with a reason naming the parameter, the node staying alive with its old
value; the edges of every closed range and every choice are accepted.  At start-up, drawn
values go in with ``-p`` and ``--params-file``: the node exits 2 with one line naming the
parameter.  ``SERVO_SIM_HYPOTHESIS_EXAMPLES`` sets the draws per node (default 40 at run
time, 3 at start-up).
"""

from __future__ import annotations

import math
import os
import subprocess
from typing import Any

import pytest
from hypothesis import given, HealthCheck, Phase, settings
from hypothesis import strategies as st

from servo_sim.paramfile import format_value
from servo_sim.params import Param, params_of, PLANT, RECORDER
from servo_sim.presets import run_nodes

from graph_support import exe, node_under_test

NODES = run_nodes()
_EXAMPLES = int(os.environ.get('SERVO_SIM_HYPOTHESIS_EXAMPLES', 40))
#: start-up draws per node and way (each starts a process: ~1.5 s)
_STARTUP_EXAMPLES = max(1, _EXAMPLES // 40)


def _quiet(node: str, tmp_path: Any) -> list[str]:
    """Arguments for the run-time draws: the plant must not start meanwhile, the recorder
    writes into the test's directory."""
    return {PLANT: ['-p', 'autostart:=false'],
            RECORDER: ['-p', f'output:={tmp_path / "bag"}']}.get(node, [])


#: printable ASCII: what a command line and a YAML scalar carry as they are
_TEXT = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=8)
#: a ROS integer parameter is 64-bit
_INT64 = (-2 ** 63, 2 ** 63 - 1)
#: no shrinking: each example costs service calls or a process start
_PHASES = (Phase.explicit, Phase.reuse, Phase.generate)


def _settable(node: str) -> list[Param]:
    """The parameters servo_sim declares (use_sim_time is rclpy's)."""
    return [p for p in params_of(node).values() if p.owner == 'servo_sim']


def _wrong_type(param: Param) -> st.SearchStrategy[Any]:
    """Values of another ROS parameter type (rclpy refuses a change of type, and so does
    the schema at start-up)."""
    return {
        float: st.one_of(_TEXT, st.booleans(), st.lists(st.floats(), min_size=1, max_size=3)),
        int: st.one_of(_TEXT, st.booleans(), st.floats()),
        bool: st.one_of(_TEXT.filter(lambda v: v.lower() not in _YAML_BOOLS),
                        st.integers(*_INT64), st.floats()),
        str: st.one_of(st.integers(*_INT64), st.floats(), st.booleans()),
    }[param.type]


#: spellings rcl reads as booleans (a string parameter given one of them is a bool)
_YAML_BOOLS = {'true', 'false', 'yes', 'no', 'on', 'off', 'y', 'n'}


def _out_of_range(param: Param) -> list[st.SearchStrategy[Any]]:
    """Numbers of the parameter's own type outside its range (nan and inf for doubles)."""
    parts: list[st.SearchStrategy[Any]] = []
    if param.type is int:
        if param.low is not None:
            top = math.floor(param.low) if param.low_open else math.ceil(param.low) - 1
            parts.append(st.integers(min_value=_INT64[0], max_value=top))
        if param.high is not None:
            bottom = math.ceil(param.high) if param.high_open else math.floor(param.high) + 1
            parts.append(st.integers(min_value=bottom, max_value=_INT64[1]))
    elif param.type is float:
        if param.low is not None:
            parts.append(st.floats(max_value=param.low, exclude_max=not param.low_open))
        if param.high is not None:
            parts.append(st.floats(min_value=param.high, exclude_min=not param.high_open))
        parts.append(st.sampled_from([math.nan, math.inf, -math.inf]))
    return parts


def invalid_values(param: Param) -> st.SearchStrategy[Any]:
    """Values ``param`` must refuse (at run time a read-only one refuses any change)."""
    parts = [_wrong_type(param), *_out_of_range(param)]
    if param.choices:
        parts.append(_TEXT.filter(lambda v: v not in param.choices))
    return st.one_of(parts)


def _drawn(node: str) -> st.SearchStrategy[tuple[Param, Any]]:
    return st.sampled_from(_settable(node)).flatmap(
        lambda p: st.tuples(st.just(p), invalid_values(p)))


def _get(node: Any, spin: Any, target: str, name: str) -> Any:
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    from servo_sim.nodes.runtime import call_service
    client = node.create_client(GetParameters, f'{target}/get_parameters')
    try:
        got = call_service(client, GetParameters.Request(names=[name]), spin=spin,
                           timeout=10.0)
        return parameter_value_to_python(got.values[0])
    finally:
        node.destroy_client(client)


#: (node, parameter, choice) -> the parameter that must name a file before that choice
NEEDS = {('step_reference', 'signal', 'csv'): 'trajectory_file',
         ('plant', 'disturbance.signal', 'csv'): 'disturbance.file'}


def _edges(param: Param) -> list[Any]:
    """Valid values at the edges: the closed, finite ends of the range, every choice."""
    values: list[Any] = list(param.choices)
    if param.type in (int, float):
        for bound, is_open in ((param.low, param.low_open), (param.high, param.high_open)):
            if bound is not None and not is_open and math.isfinite(bound):
                values.append(param.type(bound))
    return values


def _same(a: Any, b: Any) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float)
                      and math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize('node', NODES)
def test_invalid_values_at_run_time_are_refused_and_change_nothing(
        node, ros_env, tmp_path, faults):
    from servo_sim.cli.experiment import set_remote_parameter
    target = f'/{node}'
    trajectory = tmp_path / 'series.csv'    # a valid file for the choices that need one
    trajectory.write_text('0, 0\n1, 0.5\n')
    with node_under_test([exe(node), '--ros-args', *_quiet(node, tmp_path)],
                         ros_env) as under:
        client, spin = under.client, under.spinner.spin
        clients: dict[str, Any] = {}
        first = _settable(node)[0]   # the first call waits for the service
        reason = set_remote_parameter(client, target, first.name, first.default, spin=spin,
                                      timeout=30, clients=clients)
        assert 'not available' not in reason, reason
        tried: list[tuple[str, Any]] = []

        @settings(max_examples=_EXAMPLES, deadline=None, derandomize=True, database=None,
                  phases=_PHASES, suppress_health_check=[HealthCheck.too_slow])
        @given(_drawn(node))
        def refused(drawn: tuple[Param, Any]) -> None:
            param, value = drawn
            before = _get(client, spin, target, param.name)
            reason = set_remote_parameter(client, target, param.name, value, spin=spin,
                                          clients=clients)
            tried.append((param.name, value))
            assert reason, f'{node}.{param.name} = {value!r} was accepted'
            assert '\n' not in reason, reason
            after = _get(client, spin, target, param.name)
            assert _same(after, before), (param.name, value, before, after)
            assert under.proc.poll() is None, f'{node} died after {param.name} = {value!r}'
        refused()
        assert len(tried) >= _EXAMPLES // 2
        edges = 0
        for param in _settable(node):
            if param.read_only:
                continue
            for value in _edges(param) + [param.default]:
                companion = NEEDS.get((node, param.name, value))
                if companion:   # a choice that needs another parameter set first
                    assert set_remote_parameter(client, target, companion, str(trajectory),
                                                spin=spin, clients=clients) == ''
                reason = set_remote_parameter(client, target, param.name, value, spin=spin,
                                              clients=clients)
                assert reason == '', (param.name, value, reason)
                assert _same(_get(client, spin, target, param.name), value)
                edges += 1
        assert under.proc.poll() is None
    assert under.proc.returncode == 0, under.stderr
    faults.add('parameters', 'invalid values at run time (set_parameters)',
               refused=len(tried))
    faults.add('parameters', 'valid edge values at run time', accepted=edges)


def _cli_text(value: Any) -> str:
    """``value`` as rcl reads it back from ``-p name:=TEXT`` and from a parameter file."""
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    return format_value(value)


@pytest.mark.parametrize('how', ['-p', '--params-file'])
@pytest.mark.parametrize('node', NODES)
def test_invalid_values_at_start_up_stop_the_node_with_one_line(
        node, how, ros_env, tmp_path, faults):
    @settings(max_examples=_STARTUP_EXAMPLES, deadline=None, derandomize=True,
              database=None, phases=_PHASES,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
    @given(_drawn(node))
    def refused(drawn: tuple[Param, Any]) -> None:
        param, value = drawn
        if how == '-p':
            args = ['-p', f'{param.name}:={_cli_text(value)}']
        else:
            path = tmp_path / 'bad.yaml'
            path.write_text(f'/**/{node}:\n  ros__parameters:\n'
                            f'    {param.name}: {_cli_text(value)}\n')
            args = ['--params-file', str(path)]
        done = subprocess.run([exe(node), '--ros-args', *args], env=ros_env, cwd=tmp_path,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, (param.name, value, done.stderr)
        lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and param.name in lines[0], (param.name, value, lines)
        tried.append(param.name)
    tried: list[str] = []
    refused()
    faults.add('parameters', f'invalid values at start-up ({how})', refused=len(tried))
