"""servo_sim's ROS nodes, one module per node."""

from servo_sim._startup import quiet_interrupts

# a node stopped while it starts up exits 0, as one stopped later does
quiet_interrupts(0)
