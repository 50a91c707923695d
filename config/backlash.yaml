# servo_sim preset "backlash" (paper Fig. 8a: gear backlash 2D = 0.04 rad under a stiff P gain). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/backlash.yaml
# or run the whole experiment:  experiment backlash
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 5.0
/**/plant:
  ros__parameters:
    backlash:
      enabled: true
      half_width: 0.02
/**/p_controller:
  ros__parameters:
    kp: 150.0
