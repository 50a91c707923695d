"""``encoder`` node: measures the load angle (joint_states -> measured_joint_states)."""

from __future__ import annotations

from servo_sim.core.blocks import Encoder
from servo_sim.core.cdr import JointStateData
from servo_sim.nodes.loop import BlockNode
from servo_sim.nodes.runtime import main_for
from servo_sim.params import ENCODER


class EncoderNode(BlockNode):
    """Quantized angle [rad] and velocity estimate [rad/s] of the load shaft."""

    schema_node = ENCODER
    block_class = Encoder
    inputs = ('joint_states',)
    output = 'measured_joint_states'
    output_layout = (1, 1, 0)

    def compute(self, stamp_ns: int, state: JointStateData) -> bytes:
        theta, omega = self.block.measure(state.position[0], state.velocity[0])
        return self.encode(stamp_ns, (theta,), (omega,))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim encoder``."""
    return main_for(EncoderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
