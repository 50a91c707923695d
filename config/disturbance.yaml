# servo_sim preset "disturbance" (beyond the paper, which treats the other joints'
# coupling as a disturbance: the Fig. 9b servo, friction + backlash, no compensator,
# K_P = 30, hit by a resistant moment step of 0.4 N*m on the rotor shaft at 1.5 s, after the
# position step has settled). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/disturbance.yaml
# or run the whole experiment:  experiment disturbance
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
