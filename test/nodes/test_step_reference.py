"""step_reference with ``signal: topic``: a trajectory_msgs/JointTrajectory received on
``joint_trajectory`` is followed exactly, as the same points given as a CSV file."""

from __future__ import annotations

import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_sim.bag.trace import read_trace
from servo_sim.core.engine import simulate
from servo_sim.presets import load

BIN = Path(sys.executable).parent
#: (time_from_start [s], position [rad]) of the trajectory: not a preset's signal
POINTS = [(0.0, 0.0), (0.4, 0.3), (0.9, 0.3), (1.3, -0.15), (1.8, 0.05)]


@pytest.fixture
def trajectory_source():
    """A transient-local publisher of one JointTrajectory in a ROS domain of its own."""
    import rclpy
    from builtin_interfaces.msg import Duration
    from rclpy.context import Context
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from servo_sim.nodes.step_reference import TRAJECTORY_QOS
    domain = random.randint(1, 101)
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node('trajectory_source', context=context)
    publisher = node.create_publisher(JointTrajectory, 'joint_trajectory', TRAJECTORY_QOS)
    msg = JointTrajectory()
    msg.joint_names = ['joint1']
    for t, x in POINTS:
        point = JointTrajectoryPoint()
        point.positions = [x]
        point.time_from_start = Duration(sec=int(t), nanosec=round((t % 1) * 1e9))
        msg.points.append(point)
    publisher.publish(msg)   # stamp 0: from step_time
    try:
        yield domain
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def test_a_trajectory_on_the_topic_is_followed_like_the_same_csv(trajectory_source, tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(trajectory_source),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out = tmp_path / 'topic'
    done = subprocess.run(
        [str(BIN / 'experiment'), 'full_kp30', '--duration', '2.5', '--out', str(out),
         '--set', '0:step_reference.signal=topic'],
        env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    recorded = read_trace(out)
    csv = tmp_path / 'points.csv'
    csv.write_text(''.join(f'{t}, {x}\n' for t, x in POINTS))
    config = load('full_kp30')[1]
    config['step_reference'].update(signal='csv', trajectory_file=str(csv))
    engine = simulate(config, ticks=len(recorded) - 1)
    assert len(recorded) == 2501
    for signal in ('reference', 'theta_s', 'u_drive'):
        np.testing.assert_allclose(recorded[signal], engine[signal], rtol=0, atol=1e-9)
    k = int(0.5 * 1000 + 0.4 * 1000)           # the second point, 0.4 s after step_time
    assert recorded['reference'][k] == pytest.approx(0.3, abs=1e-12)


@pytest.mark.parametrize('names, points, message', [
    (['other'], [(0.0, [1.0])], "joint 'joint1' is not among"),
    (['joint1'], [], 'no points'),
    (['joint1'], [(0.0, [])], 'point 0 has no position'),
    (['joint1'], [(0.0, [0.0]), (0.0, [1.0])], 'does not increase'),
    (['joint1'], [(0.0, [float('nan')])], 'not finite'),
])
def test_bad_trajectories_are_refused(names, points, message):
    from servo_sim.core.blocks import trajectory_points
    from servo_sim.errors import MessageError
    with pytest.raises(MessageError, match=message):
        trajectory_points(names, 'joint1', points)


def test_one_unnamed_joint_is_taken_as_it_is():
    from servo_sim.core.blocks import trajectory_points
    times, positions = trajectory_points([], 'joint1', [(0.0, [0.1]), (1.0, [0.2])])
    np.testing.assert_array_equal(times, [0.0, 1.0])
    np.testing.assert_array_equal(positions, [0.1, 0.2])
