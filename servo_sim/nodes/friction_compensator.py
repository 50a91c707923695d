"""``friction_compensator`` node: adaptive Coulomb compensation (eqs. 9-11) -> drive_command."""

from __future__ import annotations

from servo_sim.core.blocks import FrictionCompensator
from servo_sim.core.cdr import JointStateData
from servo_sim.nodes.loop import BlockNode
from servo_sim.nodes.runtime import main_for
from servo_sim.params import FRICTION_COMPENSATOR


class FrictionCompensatorNode(BlockNode):
    """Inputs lead_command (trigger, effort[0] V) and measured_joint_states (velocity[0]).

    Output drive_command effort[0] = u + M* R_a/K_m [V]; disabled: pass-through.
    """

    schema_node = FRICTION_COMPENSATOR
    block_class = FrictionCompensator
    inputs = ('lead_command', 'measured_joint_states')
    output = 'drive_command'

    def compute(self, stamp_ns: int, command: JointStateData,
                measured: JointStateData) -> bytes:
        return self.command(stamp_ns, self.block.update(command.effort[0],
                                                        measured.velocity[0]))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim friction_compensator``."""
    return main_for(FrictionCompensatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
