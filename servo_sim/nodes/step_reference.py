"""``step_reference`` node: the reference theta_i for each tick (joint_states -> reference);
with ``signal: topic`` it follows the newest trajectory_msgs/JointTrajectory received on
``joint_trajectory``."""

from __future__ import annotations

from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import JointTrajectory

from servo_sim.core.blocks import StepReference, trajectory_points
from servo_sim.core.cdr import JointStateData
from servo_sim.errors import MessageError
from servo_sim.nodes.loop import BlockNode
from servo_sim.nodes.runtime import main_for, reject
from servo_sim.params import STEP_REFERENCE

#: QoS of ``joint_trajectory``: reliable, transient local (a trajectory published before the
#: node started, or before the run, is received), the newest one only
TRAJECTORY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)


class StepReferenceNode(BlockNode):
    """Publishes reference position[0] = theta_i [rad], stamped with the plant's tick."""

    schema_node = STEP_REFERENCE
    block_class = StepReference
    inputs = ('joint_states',)
    output = 'reference'
    output_layout = (1, 0, 0)

    def __init__(self, node_name: str | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._waiting: int | None = None   # lockstep, signal topic: a tick held for a trajectory
        self.create_subscription(JointTrajectory, 'joint_trajectory', self._on_trajectory,
                                 TRAJECTORY_QOS)

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        """A new trajectory replaces the one before, from its header stamp on (sim time;
        0: from step_time).  In lockstep it applies from the next tick computed after it
        arrived: publish it before the run for a reproducible one."""
        points = [(p.time_from_start.sec + p.time_from_start.nanosec * 1e-9, list(p.positions))
                  for p in msg.points]
        try:
            times, positions = trajectory_points(list(msg.joint_names), self.joint_names[0],
                                                 points)
        except MessageError as err:
            reject(self, 'joint_trajectory', err)
            return
        start_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.block.follow(times, positions, start_ns)
        self.get_logger().info(f'following a trajectory of {len(times)} points over '
                               f'{times[-1]:g} s from {start_ns * 1e-9:g} s (0: step_time)')
        if self._waiting is not None:
            stamp, self._waiting = self._waiting, None
            self._publish(self.encode(stamp, (self.block.value(stamp),)))

    def _restart(self) -> None:
        received = self.block.received
        super()._restart()
        self.block.received = received     # tick 0 again: the same trajectory from its start

    def compute(self, stamp_ns: int, state: JointStateData) -> bytes | None:
        if (self.block.received is None and self.ticks.lockstep
                and self.params.values['signal'] == 'topic'):
            if self._waiting is None:
                self.get_logger().info('signal topic: tick held until a trajectory arrives on '
                                       'joint_trajectory')
            self._waiting = stamp_ns     # lockstep: the first trajectory applies from here
            return None
        return self.encode(stamp_ns, (self.block.value(stamp_ns),))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim step_reference``."""
    return main_for(StepReferenceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
