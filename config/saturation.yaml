# servo_sim preset "saturation" (paper Fig. 3: drive voltage limited to 12 V). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/saturation.yaml
# or run the whole experiment:  experiment saturation
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 3.0
/**/plant:
  ros__parameters:
    saturation:
      enabled: true
      voltage_limit: 12.0
