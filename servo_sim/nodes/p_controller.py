"""``p_controller`` node: u_c = K_P (K_i theta_i - K_T theta_meas) -> controller_command."""

from __future__ import annotations

from servo_sim.core.blocks import PController
from servo_sim.core.cdr import JointStateData
from servo_sim.nodes.loop import BlockNode
from servo_sim.nodes.runtime import main_for
from servo_sim.params import P_CONTROLLER


class PControllerNode(BlockNode):
    """Inputs measured_joint_states (trigger) and reference; output effort[0] [V]."""

    schema_node = P_CONTROLLER
    block_class = PController
    inputs = ('measured_joint_states', 'reference')
    output = 'controller_command'

    def compute(self, stamp_ns: int, measured: JointStateData,
                reference: JointStateData) -> bytes:
        return self.command(stamp_ns, self.block.command(reference.position[0],
                                                         measured.position[0]))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim p_controller``."""
    return main_for(PControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
