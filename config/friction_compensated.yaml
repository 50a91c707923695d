# servo_sim preset "friction_compensated" (paper Fig. 6b: LuGre friction + adaptive compensator (eqs. 9-11)). ROS 2 parameter file: load with
#   ros2 run servo_sim <node> --ros-args --params-file config/friction_compensated.yaml
# or run the whole experiment:  experiment friction_compensated
# Motor and gear defaults (not repeated here): maxon RE 40 148877, see config/README.md.
/**/experiment:
  ros__parameters:
    duration: 5.0
/**/plant:
  ros__parameters:
    friction:
      model: lugre
/**/friction_compensator:
  ros__parameters:
    enabled: true
    adaptation_gain: 2.0
    # the paper's law as written: u_c = command (back-EMF ignored), sign(0) = 0 only at
    # exactly zero speed. At rest the LuGre presliding creep (micro-rad/s) keeps flipping
    # sign(omega), which dithers the joint toward the target ("seeking", paper §3); that
    # chatter is why this preset, unlike the others, is sensitive to the integrator at the
    # 1e-3 rad level (README: Integrator).
    torque_estimate: command
    velocity_deadband: 0.0
