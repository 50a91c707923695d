# servo_sim preset "friction_dither" (beyond the paper, which names dither as a remedy for friction:
# the Fig. 6a loop with a 4 V, 50 Hz sine dither added to the drive command, no compensator).
# ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/friction_dither.yaml
# or run the whole experiment:  experiment friction_dither
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 5.0
/**/plant:
  ros__parameters:
    friction:
      model: lugre
/**/friction_compensator:
  ros__parameters:
    # the stiction band is (alpha_0 + alpha_1) R_a / K_m = 2.9 V of drive command: a dither
    # of 4 V breaks the stiction at every period, 50 Hz is far below the 500 Hz Nyquist rate
    # and far above the closed loop's bandwidth, so the load averages it out
    dither:
      amplitude: 4.0
      frequency: 50.0
