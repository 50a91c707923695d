"""``step_reference`` node: the step theta_i for each tick (joint_states -> reference)."""

from __future__ import annotations

from servo_sim.core.blocks import StepReference
from servo_sim.core.cdr import JointStateData
from servo_sim.nodes.loop import BlockNode
from servo_sim.nodes.runtime import main_for
from servo_sim.params import STEP_REFERENCE


class StepReferenceNode(BlockNode):
    """Publishes reference position[0] = theta_i [rad], stamped with the plant's tick."""

    schema_node = STEP_REFERENCE
    block_class = StepReference
    inputs = ('joint_states',)
    output = 'reference'
    output_layout = (1, 0, 0)

    def compute(self, stamp_ns: int, state: JointStateData) -> bytes:
        return self.encode(stamp_ns, (self.block.value(stamp_ns),))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim step_reference``."""
    return main_for(StepReferenceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
