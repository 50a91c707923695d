"""``lead_compensator`` node: F(s) = (T1 s + 1)/(T2 s + 1), Tustin (-> lead_command)."""

from __future__ import annotations

from servo_sim.core.blocks import LeadCompensator
from servo_sim.core.cdr import JointStateData
from servo_sim.nodes.loop import BlockNode
from servo_sim.nodes.runtime import main_for
from servo_sim.params import LEAD_COMPENSATOR


class LeadCompensatorNode(BlockNode):
    """controller_command effort[0] [V] -> lead_command effort[0] [V]; disabled: pass-through."""

    schema_node = LEAD_COMPENSATOR
    block_class = LeadCompensator
    inputs = ('controller_command',)
    output = 'lead_command'

    def compute(self, stamp_ns: int, command: JointStateData) -> bytes:
        return self.command(stamp_ns, self.block.update(command.effort[0]))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim lead_compensator``."""
    return main_for(LeadCompensatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
