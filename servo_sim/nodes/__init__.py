"""servo_sim's ROS nodes, one module per node."""

from servo_sim._startup import executable_startup

# DDS discovery on this host unless set; a node stopped while it starts up exits 0,
# as one stopped later does
executable_startup(0)
