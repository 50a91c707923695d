"""servo_sim's command-line tools."""

from servo_sim._startup import quiet_interrupts

# a tool interrupted while it starts up exits 130, as one interrupted later does
quiet_interrupts(130)
