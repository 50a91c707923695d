"""Start the servo_sim node graph on a full ROS 2 install.

    ros2 launch servo_sim servo.launch.py [preset:=NAME|PATH.yaml] [namespace:=NS]
                                          [relay_cpus:=LIST] [side_cpus:=LIST]

preset         a preset name, resolved to share/servo_sim/config/<preset>.yaml (default:
               linear), or the path of any ROS 2 parameter file (ending in .yaml / .yml)
namespace      push the whole graph into NS (every topic name of the graph is relative)
relay_cpus     run the nodes of a lockstep tick's critical path (plant, encoder,
               p_controller, lead_compensator, friction_compensator) under `taskset -c LIST`
               (e.g. 1), as `experiment --affinity auto` pins a lockstep run; empty
               (default): no pinning
side_cpus      the same for the nodes beside it, step_reference and the recorder (e.g. 0)

Example: ros2 launch servo_sim servo.launch.py preset:=friction_compensated namespace:=joint2
"""
import os

from ament_index_python.packages import get_package_share_directory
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


def preset_path(preset):
    """Return the parameter file of a preset name, or preset itself if it is a file path."""
    if preset.endswith(('.yaml', '.yml')):
        return os.path.abspath(os.path.expanduser(preset))
    return os.path.join(get_package_share_directory(PACKAGE), 'config', preset + '.yaml')


def launch_nodes(context):
    params_file = preset_path(LaunchConfiguration('preset').perform(context))
    if not os.path.isfile(params_file):
        raise RuntimeError(f'servo.launch.py: no parameter file {params_file}')
    namespace = LaunchConfiguration('namespace')
    cpus = {'relay': LaunchConfiguration('relay_cpus').perform(context).strip(),
            'side': LaunchConfiguration('side_cpus').perform(context).strip()}
    nodes = []
    for name in NODE_EXECUTABLES:
        pinned = cpus['side' if name in SIDE_NODES else 'relay']
        nodes.append(Node(
            package=PACKAGE,
            executable=name,
            name=name,
            namespace=namespace,
            parameters=[params_file],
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
            'relay_cpus', default_value='',
            description='taskset CPU list of the five relay nodes (empty: no pinning)'),
        DeclareLaunchArgument(
            'side_cpus', default_value='',
            description='taskset CPU list of step_reference and the recorder (empty: none)'),
        OpaqueFunction(function=launch_nodes),
    ])
