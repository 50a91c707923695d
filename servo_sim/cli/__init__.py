"""servo_sim's command-line tools."""

from servo_sim._startup import executable_startup

# DDS discovery on this host unless set; a tool interrupted while it starts up exits
# 130, as one interrupted later does
executable_startup(130)
