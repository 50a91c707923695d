# servo_sim preset "disturbance_compensated" (beyond the paper, which treats the other joints'
# coupling as a disturbance: the Fig. 9b servo, friction + backlash, both compensators,
# K_P = 30, hit by a resistant moment step of 0.4 N*m on the rotor shaft at 1.5 s, after the
# position step has settled). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/disturbance_compensated.yaml
# or run the whole experiment:  experiment disturbance_compensated
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 3.0
/**/plant:
  ros__parameters:
    friction:
      model: lugre
    backlash:
      enabled: true
      half_width: 0.01
    # 0.4 N*m: more than the LuGre breakaway alpha_0 + alpha_1 = 0.15 N*m, so the joint moves
    disturbance:
      signal: step
      amplitude: 0.4
      time: 1.5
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
    torque_estimate: back_emf_corrected
