# servo_sim preset "friction_compensated" (paper Fig. 6b: LuGre friction + adaptive compensator (eqs. 9-11)). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/friction_compensated.yaml
# or run the whole experiment:  experiment friction_compensated
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
experiment:
  ros__parameters:
    duration: 5.0
plant:
  ros__parameters:
    friction:
      model: lugre
friction_compensator:
  ros__parameters:
    enabled: true
    adaptation_gain: 2.0
