"""``friction_compensator`` node: adaptive Coulomb compensation (eqs. 9-11) -> drive_command."""

from __future__ import annotations

from typing import Any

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

    def __init__(self, node_name: str | None = None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        v = self.params.values
        # its own copy of the motor model: started by hand it does not know the plant's
        self.get_logger().info(
            f'compensating for R_a {v["armature_resistance"]:g} ohm, K_m '
            f'{v["torque_constant"]:g} N*m/A, K_e {v["back_emf_constant"]:g} V*s/rad, I '
            f'{v["gear_ratio"]:g}, J {v["inertia"]:g} kg*m^2 (its own parameters; experiment '
            f"and the launch file set them to the plant's)")

    def compute(self, stamp_ns: int, command: JointStateData,
                measured: JointStateData) -> bytes:
        return self.command(stamp_ns, self.block.update(command.effort[0],
                                                        measured.velocity[0], stamp_ns))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run servo_sim friction_compensator``."""
    return main_for(FrictionCompensatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
