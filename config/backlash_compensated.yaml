# servo_sim preset "backlash_compensated" (paper Fig. 8b: backlash + lead compensator (eq. 12)). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/backlash_compensated.yaml
# or run the whole experiment:  experiment backlash_compensated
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
/**/lead_compensator:
  ros__parameters:
    enabled: true
    t1: 0.036
    t2: 0.01
