# servo_sim run file of 'disturbance' (experiment): every parameter of every node
/**/plant:
  ros__parameters:
    rate_hz: 1000.0
    mode: lockstep
    joint_name: joint1
    armature_resistance: 1.16
    armature_inductance: 0.000329
    torque_constant: 0.0603
    back_emf_constant: 0.0603
    rotor_inertia: 1.42e-05
    load_inertia: 1.0
    rotor_damping: 5.2e-06
    load_damping: 0.5
    gear_ratio: 100.0
    load_torque: 0.0
    initial_position: 0.0
    saturation:
      enabled: false
      voltage_limit: 48.0
      current_limit: 0.0
    friction:
      model: lugre
      coulomb: 0.1
      stribeck: 0.05
      viscous: 0.0001
      bristle_stiffness: 100000.0
      bristle_damping: 3.0
      stribeck_velocity: 1.0
    backlash:
      enabled: true
      half_width: 0.01
    dead_zone:
      enabled: false
      half_width: 0.5
    disturbance:
      signal: step
      amplitude: 0.4
      time: 1.5
      width: 0.01
      frequency: 1.0
      file: ""
    substeps: 1
    duration: 3.0
    autostart: false
    stall_timeout: 5.0
    command_timeout: 0.1
    realtime:
      max_late_fraction: 0.01
      max_period: 2.0
      max_latency: 1.0
      priority: 0
    hold_at_tick: 0
    use_sim_time: false
/**/encoder:
  ros__parameters:
    rate_hz: 1000.0
    mode: lockstep
    joint_name: joint1
    counts_per_revolution: 0
    use_sim_time: false
/**/step_reference:
  ros__parameters:
    rate_hz: 1000.0
    mode: lockstep
    joint_name: joint1
    amplitude: 1.0
    step_time: 0.5
    signal: step
    offset: 0.0
    rate: 1.0
    frequency: 1.0
    frequency_end: 10.0
    sweep_time: 5.0
    trajectory_file: ""
    use_sim_time: false
/**/p_controller:
  ros__parameters:
    rate_hz: 1000.0
    mode: lockstep
    joint_name: joint1
    kp: 30.0
    input_gain: 4.0
    feedback_gain: 4.0
    ki: 0.0
    kd: 0.0
    derivative_filter: 0.0
    output_limit: 0.0
    use_sim_time: false
/**/lead_compensator:
  ros__parameters:
    rate_hz: 1000.0
    mode: lockstep
    joint_name: joint1
    enabled: false
    t1: 0.036
    t2: 0.01
    use_sim_time: false
/**/friction_compensator:
  ros__parameters:
    rate_hz: 1000.0
    mode: lockstep
    joint_name: joint1
    enabled: false
    adaptation_gain: 50.0
    inertia: 0.00011420000000000001
    torque_estimate: command
    velocity_deadband: 0.01
    dither:
      amplitude: 0.0
      frequency: 50.0
      shape: sine
    dead_zone_inverse:
      half_width: 0.0
      band: 0.0
    armature_resistance: 1.16
    torque_constant: 0.0603
    back_emf_constant: 0.0603
    gear_ratio: 100.0
    use_sim_time: false
/**/experiment:
  ros__parameters:
    duration: 3.0
/**/recorder:
  ros__parameters:
    output: bags/disturbance
    overwrite: false
    compression: zstd
    stop_after_ticks: 3001
    stop_when_finished: false
    config_file: bags/disturbance/params.yaml
    preset: disturbance
    use_sim_time: false
