rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 3000000000
  starting_time:
    nanoseconds_since_epoch: 0
  message_count: 24030
  topics_with_message_count:
    - topic_metadata:
        name: /clock
        type: rosgraph_msgs/msg/Clock
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1000
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
      message_count: 3001
    - topic_metadata:
        name: /joint_states
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1000
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 3001
    - topic_metadata:
        name: /motor_state
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1000
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 3001
    - topic_metadata:
        name: /reference
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1000
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 3001
    - topic_metadata:
        name: /measured_joint_states
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1000
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 3001
    - topic_metadata:
        name: /controller_command
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1000
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 3001
    - topic_metadata:
        name: /lead_command
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1000
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 3001
    - topic_metadata:
        name: /drive_command
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1000
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 3001
    - topic_metadata:
        name: /diagnostics
        type: diagnostic_msgs/msg/DiagnosticArray
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
      message_count: 4
    - topic_metadata:
        name: /disturbance
        type: sensor_msgs/msg/JointState
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
      message_count: 0
    - topic_metadata:
        name: /parameter_events
        type: rcl_interfaces/msg/ParameterEvent
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 1000
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_043e627780fcad87a22d225bc2a037361dba713fca6a6b9f4b869a5aa0393204
      message_count: 18
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - disturbance_0.mcap
  files:
    - path: disturbance_0.mcap
      starting_time:
        nanoseconds_since_epoch: 0
      duration:
        nanoseconds: 3000000000
      message_count: 24030
  custom_data:
    servo_sim.preset: disturbance
    servo_sim.config: "# servo_sim run file of 'disturbance' (experiment): every parameter of every node\n/**/plant:\n  ros__parameters:\n    rate_hz: 1000.0\n    mode: lockstep\n    joint_name: joint1\n    armature_resistance: 1.16\n    armature_inductance: 0.000329\n    torque_constant: 0.0603\n    back_emf_constant: 0.0603\n    rotor_inertia: 1.42e-05\n    load_inertia: 1.0\n    rotor_damping: 5.2e-06\n    load_damping: 0.5\n    gear_ratio: 100.0\n    load_torque: 0.0\n    initial_position: 0.0\n    saturation:\n      enabled: false\n      voltage_limit: 48.0\n      current_limit: 0.0\n    friction:\n      model: lugre\n      coulomb: 0.1\n      stribeck: 0.05\n      viscous: 0.0001\n      bristle_stiffness: 100000.0\n      bristle_damping: 3.0\n      stribeck_velocity: 1.0\n    backlash:\n      enabled: true\n      half_width: 0.01\n    dead_zone:\n      enabled: false\n      half_width: 0.5\n    disturbance:\n      signal: step\n      amplitude: 0.4\n      time: 1.5\n      width: 0.01\n      frequency: 1.0\n      file: \"\"\n    substeps: 1\n    duration: 3.0\n    autostart: false\n    stall_timeout: 5.0\n    command_timeout: 0.1\n    realtime:\n      max_late_fraction: 0.01\n      max_period: 2.0\n      max_latency: 1.0\n      priority: 0\n    hold_at_tick: 0\n    use_sim_time: false\n/**/encoder:\n  ros__parameters:\n    rate_hz: 1000.0\n    mode: lockstep\n    joint_name: joint1\n    counts_per_revolution: 0\n    use_sim_time: false\n/**/step_reference:\n  ros__parameters:\n    rate_hz: 1000.0\n    mode: lockstep\n    joint_name: joint1\n    amplitude: 1.0\n    step_time: 0.5\n    signal: step\n    offset: 0.0\n    rate: 1.0\n    frequency: 1.0\n    frequency_end: 10.0\n    sweep_time: 5.0\n    trajectory_file: \"\"\n    use_sim_time: false\n/**/p_controller:\n  ros__parameters:\n    rate_hz: 1000.0\n    mode: lockstep\n    joint_name: joint1\n    kp: 30.0\n    input_gain: 4.0\n    feedback_gain: 4.0\n    ki: 0.0\n    kd: 0.0\n    derivative_filter: 0.0\n    output_limit: 0.0\n    use_sim_time: false\n/**/lead_compensator:\n  ros__parameters:\n    rate_hz: 1000.0\n    mode: lockstep\n    joint_name: joint1\n    enabled: false\n    t1: 0.036\n    t2: 0.01\n    use_sim_time: false\n/**/friction_compensator:\n  ros__parameters:\n    rate_hz: 1000.0\n    mode: lockstep\n    joint_name: joint1\n    enabled: false\n    adaptation_gain: 50.0\n    inertia: 0.00011420000000000001\n    torque_estimate: command\n    velocity_deadband: 0.01\n    dither:\n      amplitude: 0.0\n      frequency: 50.0\n      shape: sine\n    dead_zone_inverse:\n      half_width: 0.0\n      band: 0.0\n    armature_resistance: 1.16\n    torque_constant: 0.0603\n    back_emf_constant: 0.0603\n    gear_ratio: 100.0\n    use_sim_time: false\n/**/experiment:\n  ros__parameters:\n    duration: 3.0\n/**/recorder:\n  ros__parameters:\n    output: bags/disturbance\n    overwrite: false\n    compression: zstd\n    stop_after_ticks: 3001\n    stop_when_finished: false\n    config_file: bags/disturbance/params.yaml\n    preset: disturbance\n    use_sim_time: false\n"
    servo_sim.model_mismatch: ""
  ros_distro: jazzy
