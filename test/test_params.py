"""Parameter schema (servo_sim.params) against SPEC §3's table, validation and file loading."""
import math
import re
from pathlib import Path

import numpy as np
import pytest

from servo_sim import params as P
from servo_sim.errors import ParameterError

CONFIG_DIR = Path(__file__).resolve().parents[1] / 'config'

# SPEC §3, verbatim
COMMON = {'rate_hz', 'mode', 'joint_name'}
SPEC_TABLE = {
    'plant': {'armature_resistance', 'armature_inductance', 'torque_constant',
              'back_emf_constant', 'rotor_inertia', 'load_inertia', 'rotor_damping',
              'load_damping', 'gear_ratio', 'load_torque', 'initial_position',
              'saturation.enabled', 'saturation.voltage_limit', 'saturation.current_limit',
              'friction.model', 'friction.coulomb', 'friction.stribeck', 'friction.viscous',
              'friction.bristle_stiffness', 'friction.bristle_damping',
              'friction.stribeck_velocity', 'backlash.enabled', 'backlash.half_width',
              'dead_zone.enabled', 'dead_zone.half_width'},
    'encoder': {'counts_per_revolution'},
    'step_reference': {'amplitude', 'step_time'},
    'p_controller': {'kp', 'input_gain', 'feedback_gain'},
    'lead_compensator': {'enabled', 't1', 't2'},
    'friction_compensator': {'enabled', 'adaptation_gain', 'inertia'},
}


@pytest.mark.parametrize('node', sorted(SPEC_TABLE))
def test_every_spec_parameter_exists_with_its_exact_name(node):
    names = set(P.params_of(node))
    missing = (SPEC_TABLE[node] | COMMON) - names
    assert not missing, f'{node} lacks {sorted(missing)}'


@pytest.mark.parametrize('node', sorted(SPEC_TABLE))
def test_every_parameter_has_a_descriptor(node):
    for spec in P.params_of(node).values():
        assert spec.description.strip(), spec.name
        assert spec.type in (bool, int, float, str)
        assert isinstance(spec.default, spec.type), spec.name
        if spec.type in (int, float):
            assert spec.unit, f'{node}.{spec.name} has no unit'
        spec.validate(spec.default, node=node)   # the default is allowed


@pytest.mark.parametrize('node, name, value', [
    ('plant', 'rate_hz', 1000.0), ('plant', 'mode', 'lockstep'),
    ('encoder', 'counts_per_revolution', 0), ('step_reference', 'amplitude', 1.0),
    ('plant', 'friction.model', 'none'), ('plant', 'saturation.enabled', False),
    ('plant', 'backlash.enabled', False), ('plant', 'dead_zone.enabled', False),
    ('lead_compensator', 'enabled', False), ('friction_compensator', 'enabled', False),
])
def test_spec_defaults(node, name, value):
    assert P.defaults(node)[name] == value


def test_motor_defaults_are_physical():
    d = P.defaults('plant')
    assert d['back_emf_constant'] == d['torque_constant']     # PM motor, SI units
    assert 20 <= d['gear_ratio'] <= 200                       # the paper's range
    # the compensator's J defaults to the plant's J referred to the rotor (eq. 1)
    j = d['rotor_inertia'] + d['load_inertia'] / d['gear_ratio'] ** 2
    assert P.defaults('friction_compensator')['inertia'] == pytest.approx(j, rel=1e-12)
    for name in ('armature_resistance', 'torque_constant', 'gear_ratio'):
        assert P.defaults('friction_compensator')[name] == d[name]


# (node, name, bad value, text the message must contain: parameter, value, allowed range)
INVALID = [
    ('plant', 'rotor_inertia', -1.0, ['rotor_inertia', '-1.0', '(0, inf)']),
    ('plant', 'load_inertia', -0.5, ['load_inertia', '-0.5', '[0, inf)']),
    ('friction_compensator', 'inertia', -1e-4, ['inertia', '-0.0001', '(0, inf)']),
    ('lead_compensator', 't2', 0.0, ['t2', '0.0', '(0, inf)']),
    ('lead_compensator', 't2', -0.01, ['t2', '-0.01', '(0, inf)']),
    ('p_controller', 'kp', math.nan, ['kp', 'nan', 'finite']),
    ('p_controller', 'kp', math.inf, ['kp', 'inf', 'finite']),
    ('plant', 'friction.model', 'stribeck', ['friction.model', "'stribeck'", "'lugre'",
                                             "'coulomb_viscous'", "'none'"]),
    ('plant', 'mode', 'fast', ['mode', "'fast'", "'lockstep'", "'realtime'"]),
    ('p_controller', 'kp', 'ten', ['kp', "'ten'", 'number']),
    ('p_controller', 'kp', True, ['kp', 'True', 'number']),
    ('plant', 'saturation.enabled', 1, ['saturation.enabled', '1', 'true or false']),
    ('plant', 'saturation.enabled', 'yes', ['saturation.enabled', "'yes'", 'true or false']),
    ('encoder', 'counts_per_revolution', -1, ['counts_per_revolution', '-1', 'integer']),
    ('encoder', 'counts_per_revolution', 1.5, ['counts_per_revolution', '1.5', 'integer']),
    ('plant', 'gear_ratio', 0.5, ['gear_ratio', '0.5', '[1, inf)']),
    ('plant', 'armature_resistance', 0.0, ['armature_resistance', '0.0', '(0, inf)']),
    ('plant', 'friction.bristle_stiffness', 0.0, ['bristle_stiffness', '(0, inf)']),
    ('plant', 'saturation.voltage_limit', -12.0, ['voltage_limit', '-12.0', '(0, inf)']),
    ('plant', 'substeps', 0, ['substeps', '0', 'integer']),
    ('step_reference', 'step_time', -0.1, ['step_time', '-0.1', '[0, inf)']),
    ('plant', 'rate_hz', 0.0, ['rate_hz', '0.0']),
    ('plant', 'joint_name', 3, ['joint_name', '3', 'string']),
    # an int beyond the double range (YAML reads 1e400 written out as an int), shown short
    pytest.param('plant', 'load_inertia', 10 ** 400,
                 ['load_inertia', ': 1' + '0' * 56 + '... is not', 'finite number'],
                 id='int-beyond-double'),
]


@pytest.mark.parametrize('node, name, value, fragments', INVALID)
def test_invalid_value_raises_parameter_error_naming_it(node, name, value, fragments):
    with pytest.raises(ParameterError) as info:
        P.validate(node, name, value)
    assert isinstance(info.value, ValueError)
    msg = str(info.value)
    assert '\n' not in msg                  # one line
    for fragment in fragments:
        assert fragment in msg, f'{fragment!r} not in {msg!r}'
    # the same through a whole configuration
    with pytest.raises(ParameterError, match=name.replace('.', r'\.')):
        P.build_config({node: {name: value}})


@pytest.mark.parametrize('node, name, value, coerced', [
    ('p_controller', 'kp', 10, 10.0),                         # int for a float
    ('encoder', 'counts_per_revolution', 4096.0, 4096),       # integral float for an int
    ('plant', 'friction.model', 'lugre', 'lugre'),
    ('plant', 'load_torque', -0.2, -0.2),                     # no range: any finite value
    ('plant', 'armature_inductance', 0.0, 0.0),               # L_a = 0 allowed (algebraic)
])
def test_valid_values_are_coerced_to_the_declared_type(node, name, value, coerced):
    out = P.validate(node, name, value)
    assert out == coerced and type(out) is type(coerced)


def test_unknown_names_and_nodes_are_rejected():
    with pytest.raises(ParameterError, match='bogus'):
        P.build_config({'plant': {'bogus': 1.0}})
    with pytest.raises(ParameterError, match='kp'):
        P.build_config({'plant': {'kp': 1.0}})           # exists, but not on this node
    with pytest.raises(ParameterError, match='nosuchnode'):
        P.build_config({'nosuchnode': {'kp': 1.0}})
    with pytest.raises(ParameterError, match='bogus'):
        P.validate('plant', 'bogus', 1.0)
    with pytest.raises(ParameterError, match='bogus'):
        P.build_config({'/**': {'bogus': 1.0}})


def test_non_strict_build_ignores_unknown_names():
    config = P.build_config({'plant': {'bogus': 1.0, 'gear_ratio': 50.0}}, strict=False)
    assert config['plant']['gear_ratio'] == 50.0 and 'bogus' not in config['plant']


def test_wildcard_section_applies_to_every_node():
    config = P.build_config({'/**': {'rate_hz': 500.0, 'joint_name': 'elbow', 'kp': 20.0}})
    for node in P.LOOP_NODES:
        assert config[node]['rate_hz'] == 500.0 and config[node]['joint_name'] == 'elbow'
    assert config['p_controller']['kp'] == 20.0
    assert 'rate_hz' not in config['experiment']


@pytest.mark.parametrize('overrides, fragments', [
    ({'plant': {'rate_hz': 500.0}}, ["'rate_hz' differs", '500.0 for plant;',
                                     '1000.0 for encoder, step_reference']),
    ({'lead_compensator': {'mode': 'realtime'}}, ["'mode' differs",
                                                  "'realtime' for lead_compensator"]),
    ({'/**': {'joint_name': 'j2'}, 'encoder': {'joint_name': 'j3'}},
     ["'joint_name' differs", "'j3' for encoder"]),
])
def test_a_shared_parameter_that_differs_between_nodes_is_refused(overrides, fragments):
    with pytest.raises(ParameterError) as info:
        P.build_config(overrides)
    for fragment in fragments + ["set it under '/**'"]:
        assert fragment in str(info.value), str(info.value)


@pytest.mark.parametrize('overrides', [
    {'/**': {'rate_hz': 500.0, 'mode': 'realtime'}},
    {'/**': {'rate_hz': 500.0}, 'plant': {'rate_hz': 500.0}},
])
def test_a_shared_parameter_set_alike_everywhere_is_accepted(overrides):
    config = P.build_config(overrides)
    assert {values['rate_hz'] for values in config.values() if 'rate_hz' in values} == {500.0}


def test_node_section_overrides_and_leading_slash():
    config = P.build_config({'/**': {'rate_hz': 500.0}, '/plant': {'gear_ratio': 50.0}})
    assert config['plant']['gear_ratio'] == 50.0 and config['plant']['rate_hz'] == 500.0


def test_nested_yaml_names_flatten_to_dotted_parameters(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    rate_hz: 2000.0\n'
                    'plant:\n  ros__parameters:\n    friction:\n      model: lugre\n'
                    '      coulomb: 0.2\n    saturation.enabled: true\n'
                    'experiment:\n  ros__parameters:\n    duration: 1.5\n')
    config = P.load_config(path)
    assert config['plant']['friction.model'] == 'lugre'
    assert config['plant']['friction.coulomb'] == 0.2
    assert config['plant']['saturation.enabled'] is True
    assert config['encoder']['rate_hz'] == 2000.0
    assert config['experiment']['duration'] == 1.5
    assert config['plant']['gear_ratio'] == P.defaults('plant')['gear_ratio']   # untouched


@pytest.mark.parametrize('text, fragment', [
    ('plant:\n  ros__parameters:\n    rotor_inertia: -1.0\n', 'rotor_inertia'),
    ('plant:\n  gear_ratio: 5\n', 'ros__parameters'),
    ('- 1\n- 2\n', 'mapping'),
    ('plant: [unclosed\n', 'before ros__parameters'),
    ('plant:\n  ros__parameters:\n    gear_ratio: [unclosed\n', 'not valid YAML'),
    ('plant:\n  ros__parameters: [1, 2]\n', "ros__parameters of 'plant' is not a mapping"),
    (b'\xff\xfe plant', "cannot read parameter file: 'utf-8' codec can't decode"),
])
def test_bad_parameter_files_are_refused_with_a_reason(tmp_path, text, fragment):
    path = tmp_path / 'bad.yaml'
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    with pytest.raises(ParameterError, match=fragment) as info:
        P.load_config(path)
    msg = str(info.value)
    assert msg.count(str(path)) == 1 and '\n' not in msg, msg


def test_missing_file_is_a_parameter_error(tmp_path):
    with pytest.raises(ParameterError, match='cannot read'):
        P.load_config(tmp_path / 'nope.yaml')


PRESETS = ['linear', 'saturation', 'friction', 'friction_compensated', 'backlash',
           'backlash_compensated', 'full_kp10', 'full_kp30', 'full_kp30_sine',
           'friction_dither', 'dead_zone', 'dead_zone_compensated', 'encoder_limit_cycle',
           'disturbance', 'disturbance_compensated']


@pytest.mark.parametrize('preset', PRESETS)
def test_preset_loads(preset):
    config = P.load_config(CONFIG_DIR / f'{preset}.yaml')
    assert set(config) == set(P.SCHEMA)


@pytest.mark.parametrize('preset, node, name, value', [
    ('saturation', 'plant', 'saturation.enabled', True),
    ('friction', 'plant', 'friction.model', 'lugre'),
    ('friction_compensated', 'friction_compensator', 'enabled', True),
    ('backlash', 'plant', 'backlash.enabled', True),
    ('backlash_compensated', 'lead_compensator', 'enabled', True),
    ('full_kp10', 'p_controller', 'kp', 10.0),
    ('full_kp30', 'p_controller', 'kp', 30.0),
    ('full_kp30_sine', 'step_reference', 'signal', 'sine'),
    ('friction_dither', 'friction_compensator', 'dither.amplitude', 4.0),
    ('dead_zone', 'plant', 'dead_zone.half_width', 2.0),
    ('dead_zone_compensated', 'friction_compensator', 'dead_zone_inverse.half_width', 2.0),
    ('encoder_limit_cycle', 'encoder', 'counts_per_revolution', 256),
    ('disturbance', 'plant', 'disturbance.signal', 'step'),
    ('disturbance_compensated', 'friction_compensator', 'enabled', True),
    ('full_kp30', 'lead_compensator', 'enabled', True),
    ('full_kp30', 'friction_compensator', 'enabled', True),
    ('linear', 'plant', 'friction.model', 'none'),
])
def test_preset_sets_its_effect(preset, node, name, value):
    assert P.load_config(CONFIG_DIR / f'{preset}.yaml')[node][name] == value


def test_tick_is_integer_nanoseconds():
    assert P.tick_ns(1000.0) == 1_000_000
    assert P.tick_ns(3000.0) == 333_333
    assert isinstance(P.tick_ns(3000.0), int)
    assert P.seconds_to_ns(0.0105) == 10_500_000


def test_update_readme_needs_both_markers(tmp_path):
    readme = tmp_path / 'README.md'
    readme.write_text(f'# x\n{P.README_BEGIN}\nold table\n## next section\n')
    with pytest.raises(ParameterError, match='markers'):
        P.update_readme(readme)
    assert readme.read_text().endswith('## next section\n')     # untouched
    readme.write_text(f'# x\n{P.README_BEGIN}\nold\n{P.README_END}\n## next\n')
    assert P.update_readme(readme) and not P.update_readme(readme)
    assert readme.read_text() == (f'# x\n{P.README_BEGIN}\n{P.markdown_table()}\n'
                                  f'{P.README_END}\n## next\n')


def test_markdown_table_lists_every_parameter_once():
    table = P.markdown_table()
    for node, names in SPEC_TABLE.items():
        for name in names:
            assert f'| `{name}` |' in table
    assert table.count('| `rate_hz` |') == 1


def test_markdown_table_of_chosen_nodes_keeps_the_shared_rows():
    table = P.markdown_table(['recorder', 'plant'])   # the recorder has no shared parameter
    assert '| all | `rate_hz` |' in table and '| plant | `rate_hz` |' not in table


# -- parameter files: read as a real node reads them ------------------------------------

# (node class module, node, parameter): one parameter of each ROS type
KINDS = [
    ('servo_sim.nodes.plant:PlantNode', 'plant', 'friction.bristle_stiffness'),   # double
    ('servo_sim.nodes.encoder:EncoderNode', 'encoder', 'counts_per_revolution'),  # integer
    ('servo_sim.nodes.plant:PlantNode', 'plant', 'backlash.enabled'),             # bool
    ('servo_sim.nodes.plant:PlantNode', 'plant', 'friction.model'),               # string
]
# the spellings of the table and their neighbours
NODE_SPELLINGS = [
    '1e5', '1E5', '1e+5', '2e-5', '-1e5', '1.5e3', '1.e3', '.5', '+.5', '5.', '+3', '3',
    '100000', '1_000', '0x10', '010', '08', '~', 'null', '"5"', "'1e5'", 'true', 'True',
    'yes', 'on', 'no', 'lugre', "'lugre'", 'inf', '.nan', '1e999', '[1.0, 2.0]', '[1, 2]',
    '[]', '!!str 5',
]


def _real_node(factory: str, path: Path, name: str):
    """What a node started with ``--params-file path`` has for ``name``: ('value', v) or
    ('refused', its one line)."""
    import importlib

    import rclpy
    from rclpy.context import Context
    module, cls = factory.split(':')
    node_class = getattr(importlib.import_module(module), cls)
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context)
    try:
        node = node_class(context=context, enable_rosout=False,
                          start_parameter_services=False)
    except ParameterError as err:
        return 'refused', str(err)
    else:
        value = node.params.values[name]
        node.destroy_node()
        return 'value', value
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('spelling', NODE_SPELLINGS)
@pytest.mark.parametrize('factory, node, name', KINDS, ids=[k[2] for k in KINDS])
def test_runner_reads_a_file_as_the_node_receives_it(tmp_path, factory, node, name, spelling):
    """read_config (the runner, report, launch file) against a real node started with the
    same file: the same value of the same type, or both refuse; the runner's message names
    the file, the line and the value as written."""
    path = tmp_path / 'p.yaml'
    path.write_text(f'{node}:\n  ros__parameters:\n    {name}: {spelling}\n')
    real = _real_node(factory, path, name)
    try:
        got = ('value', P.read_config(path).config[node][name])
    except ParameterError as err:
        got = ('refused', str(err))
    assert got[0] == real[0], (got, real)
    if got[0] == 'value':
        assert got[1] == real[1] and type(got[1]) is type(real[1])
    else:
        assert got[1].startswith(f'{path}:3: parameter {node + "." + name!r}: {spelling} ')
        assert real[1].startswith(f'parameter {node + "." + name!r}: ')
        assert '\n' not in got[1] and '\n' not in real[1]


@pytest.mark.parametrize('spelling, fragment', [
    ('10', '10 (integer) is not allowed; expected a finite number in (0, inf) [N*m/rad] '
     '(write 10.0: ROS reads 10 as an integer)'),
    ('0x10', '0x10 (integer 16) is not allowed'),
    ('1e999', "1e999 (string) is not allowed; expected a finite number in (0, inf) [N*m/rad]"),
    ('-1e5', '-1e5 is not allowed; expected a finite number in (0, inf)'),
    ('[1.0, 2.0]', '[1.0, 2.0] (double array) is not allowed'),
    ('[]', '[] (no value) is not allowed'),
])
def test_refusal_shows_the_value_as_written(tmp_path, spelling, fragment):
    path = tmp_path / 'p.yaml'
    path.write_text(f'# header\nplant:\n  ros__parameters:\n    friction:\n'
                    f'      bristle_stiffness: {spelling}\n')
    with pytest.raises(ParameterError) as info:
        P.read_config(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}:5: parameter 'plant.friction.bristle_stiffness': ")
    assert fragment in msg, msg


def test_unknown_names_are_noted_not_refused(tmp_path):
    """A node ignores a parameter it does not declare; so does the runner, with a note."""
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n    bogus: 1\n'
                    'plant:\n  ros__parameters:\n    kpp: 3\n    gear_ratio: 50.0\n'
                    '/elsewhere/plant:\n  ros__parameters:\n    gear_ratio: 70.0\n'
                    'other_node:\n  ros__parameters:\n    x: 1\n')
    loaded = P.read_config(path)
    assert loaded.config['plant']['gear_ratio'] == 50.0
    assert all(loaded.config[n]['use_sim_time'] is True for n in P.SCHEMA if n != 'experiment')
    notes = '\n'.join(loaded.notes)
    assert f"{path}:4: no node of the graph declares 'bogus'" in notes
    assert f"{path}:7: no node of the graph declares 'kpp' (section 'plant'" in notes
    assert "section '/elsewhere/plant' matches no node of the graph" in notes
    assert "section 'other_node' matches no node" in notes and len(loaded.notes) == 4


def test_sections_apply_by_namespace_as_in_ros(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    kp: 20.0\n'
                    '/joint2/p_controller:\n  ros__parameters:\n    kp: 30.0\n'
                    'p_controller:\n  ros__parameters:\n    kp: 40.0\n')
    assert P.load_config(path)['p_controller']['kp'] == 40.0
    assert P.load_config(path, namespace='joint2')['p_controller']['kp'] == 30.0
    assert P.load_config(path, namespace='/joint3/')['p_controller']['kp'] == 20.0


def test_plant_refuses_sim_time_in_real_time(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n    mode: realtime\n')
    with pytest.raises(ParameterError, match="'plant.use_sim_time': true is not allowed with "
                       "mode 'realtime'"):
        P.read_config(path)
    path.write_text('/**:\n  ros__parameters:\n    mode: realtime\n'
                    'recorder:\n  ros__parameters:\n    use_sim_time: true\n')
    assert P.load_config(path)['recorder']['use_sim_time'] is True   # only the plant minds


# -- one plant, one set of motor constants ----------------------------------------------

SHARED = ['armature_resistance', 'torque_constant', 'back_emf_constant', 'gear_ratio']


def test_compensator_takes_the_plants_motor_constants(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('plant:\n  ros__parameters:\n    armature_resistance: 2.5\n'
                    '    torque_constant: 0.1\n    back_emf_constant: 0.11\n'
                    '    gear_ratio: 50.0\n    rotor_inertia: 3e-5\n    load_inertia: 0.5\n')
    config = P.load_config(path)
    comp = config['friction_compensator']
    assert [comp[n] for n in SHARED] == [2.5, 0.1, 0.11, 50.0]
    np.testing.assert_allclose(comp['inertia'], 3e-5 + 0.5 / 50.0 ** 2, rtol=1e-15, atol=0)
    assert P.model_mismatches(config) == []
    # the Python form inherits the same way
    py = P.build_config({'plant': {'gear_ratio': 50.0}})
    assert py['friction_compensator']['gear_ratio'] == 50.0


def test_a_deliberate_mismatch_is_kept_and_reported(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('plant:\n  ros__parameters:\n    gear_ratio: 50.0\n'
                    'friction_compensator:\n  ros__parameters:\n    gear_ratio: 60.0\n'
                    '    inertia: 2e-4\n')
    loaded = P.read_config(path)
    assert loaded.config['friction_compensator']['gear_ratio'] == 60.0
    assert P.model_mismatches(loaded.config) == [
        'friction_compensator.inertia = 0.0002 (plant: 0.0004142)',
        'friction_compensator.gear_ratio = 60 (plant: 50)']
    assert ('friction_compensator', 'gear_ratio') in loaded.explicit


def test_a_constant_set_for_every_node_is_no_mismatch(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('/**:\n  ros__parameters:\n    gear_ratio: 50.0\n')
    config = P.load_config(path)
    assert config['plant']['gear_ratio'] == config['friction_compensator']['gear_ratio'] == 50
    assert P.model_mismatches(config) == []


# -- ROS conventions of the declarations -------------------------------------------------

def test_doubles_are_shown_as_doubles_and_units_readably():
    specs = P.params_of('plant')
    assert specs['gear_ratio'].shown_default == '100.0'      # ROS reads 100 as an integer
    assert specs['gear_ratio'].unit_text == 'dimensionless'
    assert specs['rotor_inertia'].shown_default == '1.42e-05'
    text = P.help_text('plant')
    assert 'gear_ratio (double, default 100.0 dimensionless;' in text
    # no unit shown as a bare '1' after a default ('[0, 1)' is a range, not a unit)
    assert not re.search(r'default [-+.\deE]+ 1[;)]', text), text


def test_closed_ranges_are_those_with_two_finite_inclusive_bounds():
    ranges = {(node, p.name): p.closed_range for node, specs in P.SCHEMA.items()
              for p in specs if p.closed_range}
    assert ranges == {(n, 'rate_hz'): (1.0, 100000.0) for n in P.SCHEMA
                      if n not in ('experiment', 'recorder')} | {
        ('plant', 'substeps'): (1, 10000), ('plant', 'realtime.priority'): (0, 99),
        ('encoder', 'counts_per_revolution'): (0, 2 ** 31 - 1)}
