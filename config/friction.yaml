# servo_sim preset "friction" (paper Fig. 6a: LuGre friction on the rotor shaft). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/friction.yaml
# or run the whole experiment:  experiment friction
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 5.0
/**/plant:
  ros__parameters:
    friction:
      model: lugre
