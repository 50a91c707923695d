# servo_sim preset "full_kp30" (paper Fig. 9b: friction + backlash, both compensated, K_P = 30). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/full_kp30.yaml
# or run the whole experiment:  experiment full_kp30
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 5.0
/**/plant:
  ros__parameters:
    friction:
      model: lugre
    backlash:
      enabled: true
      half_width: 0.01
/**/p_controller:
  ros__parameters:
    kp: 30.0
/**/lead_compensator:
  ros__parameters:
    enabled: true
    t1: 0.036
    t2: 0.01
/**/friction_compensator:
  ros__parameters:
    enabled: true
    adaptation_gain: 10.0
    # Friedland & Park: u_c is the torque the command actually applies (back-EMF removed),
    # which makes the Coulomb estimate unbiased; sign(omega) = 0 within 0.01 rad/s
    torque_estimate: back_emf_corrected
