"""Start the servo_sim node graph on a full ROS 2 install, as ``experiment`` configures it.

    ros2 launch servo_sim servo.launch.py [preset:=NAME|PATH.yaml] [namespace:=NS]
        [duration:=SECONDS] [mode:=lockstep|realtime] [use_sim_time:=true|false]
        [output:=BAG_DIR] [relay_cpus:=LIST] [side_cpus:=LIST]

``ros2 launch servo_sim servo.launch.py --show-args`` describes every argument.  Every
argument is checked before anything starts: a bad one ends the launch at once with one
line naming it, its value and what is allowed (exit 1).

The run file (every parameter of every node) is written into the bag directory with the
runner's own functions, so launch and ``experiment`` run the same configuration; the one
difference is that the plant starts by itself (``autostart``) once the loop is connected.
A run ends the launch by itself once the recorder has closed its bag (exit 0): in lockstep
after the last tick, in real time once the plant has finished and the loop is quiet.  A
node that dies ends it with an error (exit 1); Ctrl-C stops every node quietly.

Example: ros2 launch servo_sim servo.launch.py preset:=friction_compensated namespace:=joint2
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.actions import LogInfo
from launch.actions import OpaqueFunction
from launch.actions import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'servo_sim'


def _on_exit(name, bag):
    """The on_exit of node ``name``: end the launch when the run is complete or the node
    died (servo_sim.launch_support.exit_action)."""
    from servo_sim.launch_support import exit_action, failure

    def on_exit(event, context):
        action = exit_action(name, event.returncode, shutting_down=context.is_shutdown)
        if action == 'complete':
            done = f'servo.launch.py: the run is complete, the recorder closed {bag}'
            return [LogInfo(msg=done), Shutdown(reason=done)]
        if action == 'failed':
            raise RuntimeError(failure(name, event.returncode))
        return None
    return on_exit


def launch_nodes(context):
    """Check every argument, write the run file, return the nodes (and the notes)."""
    from servo_sim.errors import ServoSimError
    from servo_sim.launch_support import ARGUMENTS, plan

    values = {arg.name: LaunchConfiguration(arg.name).perform(context) for arg in ARGUMENTS}
    try:
        run = plan(values)
    except ServoSimError as err:
        raise RuntimeError(f'servo.launch.py: {err}') from err
    actions = [LogInfo(msg=f'servo.launch.py: note: {note}') for note in run.notes]
    actions.append(LogInfo(msg=f'servo.launch.py: recording to {run.bag}'))
    for node in run.nodes:
        actions.append(Node(
            package=PACKAGE,
            executable=node.executable,
            name=node.executable,
            namespace=run.namespace,
            parameters=[str(run.params_file)],
            remappings=list(run.remappings),
            output='screen',
            emulate_tty=True,
            prefix=node.prefix,
            on_exit=_on_exit(node.executable, run.bag),
        ))
    return actions


def generate_launch_description():
    from servo_sim.launch_support import ARGUMENTS

    return LaunchDescription(
        [DeclareLaunchArgument(arg.name, default_value=arg.default,
                               description=arg.description) for arg in ARGUMENTS]
        + [OpaqueFunction(function=launch_nodes)])
