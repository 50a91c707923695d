# servo_sim preset "linear" (paper Fig. 9, ideal: the linear model). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/linear.yaml
# or run the whole experiment:  experiment linear
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 3.0
