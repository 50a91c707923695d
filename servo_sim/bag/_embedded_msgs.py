"""Embedded fallback copies of the .msg texts and RIHS01 type hashes servo_sim records.

Generated verbatim from the ROS 2 Jazzy share directories (common_interfaces 5.3.6,
rcl_interfaces 2.0.3); used only when the installed share/<pkg>/msg files are not found.
test/bag/test_msgdefs.py checks that they equal the installed files.
"""

MSG_TEXTS = {
    'builtin_interfaces/msg/Time': (
        '# This message communicates ROS Time defined here:\n'
        '# https://design.ros2.org/articles/clock_and_time.html\n'
        '\n'
        '# The seconds component, valid over all int32 values.\n'
        'int32 sec\n'
        '\n'
        '# The nanoseconds component, valid in the range [0, 1e9), to be added to the sec'
        'onds component. \n'
        '# e.g.\n'
        '# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n'
        '# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n'
        'uint32 nanosec\n'
    ),
    'diagnostic_msgs/msg/DiagnosticArray': (
        '# This message is used to send diagnostic information about the state of the rob'
        'ot.\n'
        'std_msgs/Header header # for timestamp\n'
        'DiagnosticStatus[] status # an array of components being reported on\n'
    ),
    'diagnostic_msgs/msg/DiagnosticStatus': (
        '# This message holds the status of an individual component of the robot.\n'
        '\n'
        '# Possible levels of operations.\n'
        'byte OK=0\n'
        'byte WARN=1\n'
        'byte ERROR=2\n'
        'byte STALE=3\n'
        '\n'
        '# Level of operation enumerated above.\n'
        'byte level\n'
        '# A description of the test/component reporting.\n'
        'string name\n'
        '# A description of the status.\n'
        'string message\n'
        '# A hardware unique string.\n'
        'string hardware_id\n'
        '# An array of values associated with the status.\n'
        'KeyValue[] values\n'
        '\n'
    ),
    'diagnostic_msgs/msg/KeyValue': (
        '# What to label this value when viewing.\n'
        'string key\n'
        '# A value to track over time.\n'
        'string value\n'
    ),
    'rcl_interfaces/msg/Parameter': (
        '# This is the message to communicate a parameter. It is an open struct with an e'
        'num in\n'
        '# the descriptor to select which value is active.\n'
        '\n'
        '# The full name of the parameter.\n'
        'string name\n'
        '\n'
        "# The parameter's value which can be one of several types, see\n"
        '# `ParameterValue.msg` and `ParameterType.msg`.\n'
        'ParameterValue value\n'
    ),
    'rcl_interfaces/msg/ParameterEvent': (
        '# This message contains a parameter event.\n'
        '# Because the parameter event was an atomic update, a specific parameter name\n'
        '# can only be in one of the three sets.\n'
        '\n'
        '# The time stamp when this parameter event occurred.\n'
        'builtin_interfaces/Time stamp\n'
        '\n'
        '# Fully qualified ROS path to node.\n'
        'string node\n'
        '\n'
        '# New parameters that have been set for this node.\n'
        'Parameter[] new_parameters\n'
        '\n'
        '# Parameters that have been changed during this event.\n'
        'Parameter[] changed_parameters\n'
        '\n'
        '# Parameters that have been deleted during this event.\n'
        'Parameter[] deleted_parameters\n'
    ),
    'rcl_interfaces/msg/ParameterValue': (
        '# Used to determine which of the next *_value fields are set.\n'
        '# ParameterType.PARAMETER_NOT_SET indicates that the parameter was not set\n'
        '# (if gotten) or is uninitialized.\n'
        '# Values are enumerated in `ParameterType.msg`.\n'
        '\n'
        '# The type of this parameter, which corresponds to the appropriate field below.\n'
        'uint8 type\n'
        '\n'
        '# "Variant" style storage of the parameter value. Only the value corresponding\n'
        '# the type field will have valid information.\n'
        '\n'
        '# Boolean value, can be either true or false.\n'
        'bool bool_value\n'
        '\n'
        '# Integer value ranging from -9,223,372,036,854,775,808 to\n'
        '# 9,223,372,036,854,775,807.\n'
        'int64 integer_value\n'
        '\n'
        '# A double precision floating point value following IEEE 754.\n'
        'float64 double_value\n'
        '\n'
        '# A textual value with no practical length limit.\n'
        'string string_value\n'
        '\n'
        '# An array of bytes, used for non-textual information.\n'
        'byte[] byte_array_value\n'
        '\n'
        '# An array of boolean values.\n'
        'bool[] bool_array_value\n'
        '\n'
        '# An array of 64-bit integer values.\n'
        'int64[] integer_array_value\n'
        '\n'
        '# An array of 64-bit floating point values.\n'
        'float64[] double_array_value\n'
        '\n'
        '# An array of string values.\n'
        'string[] string_array_value\n'
    ),
    'rosgraph_msgs/msg/Clock': (
        '# This message communicates the current time.\n'
        '#\n'
        '# For more information, see https://design.ros2.org/articles/clock_and_time.html'
        '.\n'
        'builtin_interfaces/Time clock\n'
    ),
    'sensor_msgs/msg/JointState': (
        '# This is a message that holds data to describe the state of a set of torque con'
        'trolled joints.\n'
        '#\n'
        '# The state of each joint (revolute or prismatic) is defined by:\n'
        '#  * the position of the joint (rad or m),\n'
        '#  * the velocity of the joint (rad/s or m/s) and\n'
        '#  * the effort that is applied in the joint (Nm or N).\n'
        '#\n'
        '# Each joint is uniquely identified by its name\n'
        '# The header specifies the time at which the joint states were recorded. All the'
        ' joint states\n'
        '# in one message have to be recorded at the same time.\n'
        '#\n'
        '# This message consists of a multiple arrays, one for each part of the joint sta'
        'te.\n'
        '# The goal is to make each of the fields optional. When e.g. your joints have no'
        '\n'
        '# effort associated with them, you can leave the effort array empty.\n'
        '#\n'
        '# All arrays in this message should have the same size, or be empty.\n'
        '# This is the only way to uniquely associate the joint name with the correct\n'
        '# states.\n'
        '\n'
        'std_msgs/Header header\n'
        '\n'
        'string[] name\n'
        'float64[] position\n'
        'float64[] velocity\n'
        'float64[] effort\n'
    ),
    'std_msgs/msg/Header': (
        '# Standard metadata for higher-level stamped data types.\n'
        '# This is generally used to communicate timestamped data\n'
        '# in a particular coordinate frame.\n'
        '\n'
        '# Two-integer timestamp that is expressed as seconds and nanoseconds.\n'
        'builtin_interfaces/Time stamp\n'
        '\n'
        '# Transform frame with which this data is associated.\n'
        'string frame_id\n'
    ),
}

TYPE_HASHES = {
    'builtin_interfaces/msg/Time':
        'RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197',
    'diagnostic_msgs/msg/DiagnosticArray':
        'RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e',
    'diagnostic_msgs/msg/DiagnosticStatus':
        'RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4',
    'diagnostic_msgs/msg/KeyValue':
        'RIHS01_d68081eaa540288c5440753baecef0c4e16e81a5f78ad68902ded5100413bb42',
    'rcl_interfaces/msg/Parameter':
        'RIHS01_ddfe6442cffc462317adb5c92536a7b6dd55858c5c3e1e328165a6b73c2831af',
    'rcl_interfaces/msg/ParameterEvent':
        'RIHS01_043e627780fcad87a22d225bc2a037361dba713fca6a6b9f4b869a5aa0393204',
    'rcl_interfaces/msg/ParameterValue':
        'RIHS01_115fc089a387e23c7ecd3525c9189c379109119d6ab82e8dfbde0fdf6a7f9b68',
    'rosgraph_msgs/msg/Clock':
        'RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564',
    'sensor_msgs/msg/JointState':
        'RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e',
    'std_msgs/msg/Header':
        'RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01',
}
