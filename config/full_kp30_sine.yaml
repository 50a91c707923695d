# servo_sim preset "full_kp30_sine" (beyond the paper: the Fig. 9b servo, friction + backlash, both compensated,
# K_P = 30, tracking a 1 Hz sine of 0.2 rad instead of a step). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/full_kp30_sine.yaml
# or run the whole experiment:  experiment full_kp30_sine
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 4.5
/**/step_reference:
  ros__parameters:
    signal: sine
    amplitude: 0.2
    frequency: 1.0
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
