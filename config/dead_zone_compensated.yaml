# servo_sim preset "dead_zone_compensated" (beyond the paper: "dead_zone" with the dead-zone inverse
# of the same half width as the last stage of the drive command). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/dead_zone_compensated.yaml
# or run the whole experiment:  experiment dead_zone_compensated
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 3.0
/**/plant:
  ros__parameters:
    dead_zone:
      enabled: true
      half_width: 2.0
/**/friction_compensator:
  ros__parameters:
    # u + 2 V sign(u): the exact inverse (band 0); the compensation itself stays disabled
    dead_zone_inverse:
      half_width: 2.0
