"""Start the servo_sim node graph on a full ROS 2 install, as ``experiment`` configures it.

    ros2 launch servo_sim servo.launch.py [preset:=NAME|PATH.yaml] [namespace:=NS]
        [duration:=SECONDS] [mode:=lockstep|realtime] [output:=BAG_DIR]
        [relay_cpus:=LIST] [side_cpus:=LIST]

preset         a preset name (share/servo_sim/config/<preset>.yaml; default: linear) or the
               path of any ROS 2 parameter file
namespace      push the whole graph into NS (every topic name of the graph is relative) and
               its /clock to NS/clock, as ``experiment --namespace`` does
duration       sim time to run [s] (default: the preset's experiment.duration); the plant
               stops there and, in lockstep, the recorder closes its bag
mode           override the mode of every loop node (default: the preset's)
output         bag directory (default: bags/<preset>/, relative to the working directory);
               its params.yaml is the run file every node gets
relay_cpus     run the nodes of a lockstep tick's critical path (plant, encoder,
               p_controller, lead_compensator, friction_compensator) under `taskset -c LIST`
               (e.g. 1), as `experiment --affinity auto` pins a lockstep run; empty
               (default): no pinning
side_cpus      the same for the nodes beside it, step_reference and the recorder (e.g. 0)

The run file comes from the runner's own ``run_config`` (so launch and runner cannot drift),
with one difference: the runner starts the plant by its ~/start service once the recorder is
ready, here the plant starts by itself (``autostart``) once the loop is connected.  The
ticks a late recorder missed reach it from the publishers' transient-local history
(keep-last 1000).

Example: ros2 launch servo_sim servo.launch.py preset:=friction_compensated namespace:=joint2
"""
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.actions import OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'servo_sim'

# executables started by this launch file (replay and the CLIs are started by hand)
NODE_EXECUTABLES = (
    'plant',
    'encoder',
    'step_reference',
    'p_controller',
    'lead_compensator',
    'friction_compensator',
    'recorder',
)
# the nodes off a lockstep tick's critical path (servo_sim.cli.experiment.SIDE_NODES)
SIDE_NODES = ('step_reference', 'recorder')


def run_file(preset, *, duration, mode, output, namespace):
    """Write the run's parameter file (every parameter of every node) into the bag directory
    with the runner's own functions; return (its path, the graph's namespace)."""
    from servo_sim.cli.experiment import (graph_namespace, run_config, run_duration,
                                          write_run_file)
    from servo_sim.errors import ServoSimError
    from servo_sim.params import PLANT
    from servo_sim.presets import load
    try:
        name, config = load(preset)
        try:
            seconds = float(duration) if duration else None
        except ValueError:
            seconds = duration  # refused below, in the runner's words
        run = run_config(config, name=name, out=Path(output or Path('bags') / name).absolute(),
                         duration=run_duration(config, seconds), mode=mode or None)
        run[PLANT]['autostart'] = True  # no runner here to call ~/start
        ns = graph_namespace(namespace)  # checked before anything is written
        return str(write_run_file(run, name=name, by='servo.launch.py')), ns
    except ServoSimError as err:
        raise RuntimeError(f'servo.launch.py: {err}') from err


def launch_nodes(context):
    def arg(name):
        return LaunchConfiguration(name).perform(context).strip()
    params_file, namespace = run_file(arg('preset'), duration=arg('duration'),
                                      mode=arg('mode'), output=arg('output'),
                                      namespace=arg('namespace'))
    # one /clock per graph: two namespaced graphs must not share sim time
    remappings = [('/clock', f'{namespace}/clock')] if namespace else []
    cpus = {'relay': arg('relay_cpus'), 'side': arg('side_cpus')}
    nodes = []
    for name in NODE_EXECUTABLES:
        pinned = cpus['side' if name in SIDE_NODES else 'relay']
        nodes.append(Node(
            package=PACKAGE,
            executable=name,
            name=name,
            namespace=namespace,
            parameters=[params_file],
            remappings=remappings,
            output='screen',
            emulate_tty=True,
            prefix=f'taskset -c {pinned}' if pinned else None,
        ))
    return nodes


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument(
            'preset', default_value='linear',
            description='preset name (share/servo_sim/config/<preset>.yaml) or params file'),
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='namespace of the whole node graph'),
        DeclareLaunchArgument(
            'duration', default_value='',
            description="sim time to run [s] (empty: the preset's experiment.duration)"),
        DeclareLaunchArgument(
            'mode', default_value='',
            description='lockstep or realtime for every loop node (empty: the preset\'s)'),
        DeclareLaunchArgument(
            'output', default_value='',
            description='bag directory (empty: bags/<preset>/)'),
        DeclareLaunchArgument(
            'relay_cpus', default_value='',
            description='taskset CPU list of the five relay nodes (empty: no pinning)'),
        DeclareLaunchArgument(
            'side_cpus', default_value='',
            description='taskset CPU list of step_reference and the recorder (empty: none)'),
        OpaqueFunction(function=launch_nodes),
    ])
