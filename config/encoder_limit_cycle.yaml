# servo_sim preset "encoder_limit_cycle" (beyond the paper: the Fig. 8b loop, backlash + lead at
# K_P = 150, measured by a coarse 256-count encoder: one count is 0.0245 rad, more than the
# play 2D = 0.04 rad's half, and the loop hunts in a limit cycle that the ideal encoder of
# "backlash_compensated" does not show). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/encoder_limit_cycle.yaml
# or run the whole experiment:  experiment encoder_limit_cycle
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 5.0
/**/plant:
  ros__parameters:
    backlash:
      enabled: true
      half_width: 0.02
/**/encoder:
  ros__parameters:
    counts_per_revolution: 256
/**/p_controller:
  ros__parameters:
    kp: 150.0
/**/lead_compensator:
  ros__parameters:
    enabled: true
    t1: 0.036
    t2: 0.01
