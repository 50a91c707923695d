# servo_sim preset "dead_zone" (beyond the paper: the linear loop of Fig. 9 with a drive dead zone of
# +-2 V, uncompensated). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/dead_zone.yaml
# or run the whole experiment:  experiment dead_zone
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 3.0
/**/plant:
  ros__parameters:
    # the loop stops once K_P K_T |error| < 2 V: 0.05 rad short at K_P K_T = 40 V/rad
    dead_zone:
      enabled: true
      half_width: 2.0
