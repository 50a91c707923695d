"""Helpers of the bag tests: a small sample recording with known contents.

(Not in conftest.py: test/nodes has a conftest module too, and ``from conftest import``
would find whichever of the two pytest loaded last.)
"""
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rclpy.serialization import serialize_message
from rosbags.typesys import get_typestore, Stores

from servo_sim.bag import BagWriter
from servo_sim.core.cdr import encode_clock, encode_joint_state

TS_NS = 1_000_000                      # 1 kHz ticks
TICKS = 300
JOINT = 'joint1'
CUSTOM = {'servo_sim.preset': 'linear', 'note': 'quotes " and \\ and\nnewlines, yes: no',
          'empty': '', 'unicode': 'Gelenk \u00fc \u95a2\u7bc0 \U0001f600', 'number': '42'}
CONFIG = {'config': 'plant:\n  ros__parameters:\n    gear_ratio: 100.0\n'}


def joint_values(k: int) -> Tuple[float, float]:
    """theta_s, omega_s of tick k in the sample recording."""
    return 0.001 * k, 1.0 - 0.5 * k


def diagnostics(stamp_ns: int) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.header.frame_id = 'plant'
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name='plant: loop',
                              message='2 deadline misses', hardware_id='sim')
    status.values = [KeyValue(key='deadline_misses', value='2'),
                     KeyValue(key='latency_us', value='12.5')]
    msg.status = [status]
    return msg


def parameter_event(stamp_ns: int) -> bytes:
    """A ParameterEvent serialized by rosbags.

    Not rclpy: ``serialize_message`` (rmw_fastrtps) pads its output to the size estimate,
    8 bytes too long for this message, and rosbags refuses more than 3 trailing bytes. The
    DDS payloads a recorder receives are exact.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    sec, nsec = divmod(stamp_ns, 10**9)
    value = types['rcl_interfaces/msg/ParameterValue'](
        type=3, bool_value=False, integer_value=0, double_value=30.0, string_value='',
        byte_array_value=np.zeros(0, np.uint8), bool_array_value=np.zeros(0, np.bool_),
        integer_array_value=np.zeros(0, np.int64), double_array_value=np.zeros(0),
        string_array_value=[])
    msg = types['rcl_interfaces/msg/ParameterEvent'](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec), node='/p_controller',
        new_parameters=[], deleted_parameters=[],
        changed_parameters=[types['rcl_interfaces/msg/Parameter'](name='kp', value=value)])
    return bytes(store.serialize_cdr(msg, 'rcl_interfaces/msg/ParameterEvent'))


@dataclass
class Sample:
    """What write_sample_bag wrote: per topic the (log time, data) list."""

    path: Path
    written: Dict[str, List[Tuple[int, bytes]]]
    types: Dict[str, str]

    @property
    def count(self) -> int:
        return sum(len(v) for v in self.written.values())


def write_sample_bag(path: Path, **kwargs) -> Sample:
    """Record /clock, /joint_states (JointState), /diagnostics and /parameter_events."""
    types = {'/clock': 'rosgraph_msgs/msg/Clock', '/joint_states': 'sensor_msgs/msg/JointState',
             '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
             '/parameter_events': 'rcl_interfaces/msg/ParameterEvent'}
    written: Dict[str, List[Tuple[int, bytes]]] = {topic: [] for topic in types}
    kwargs.setdefault('custom_data', CUSTOM)
    kwargs.setdefault('metadata', {'servo_sim': CONFIG})
    with BagWriter(path, **kwargs) as writer:
        ids = {topic: writer.add_topic(topic, msgtype) for topic, msgtype in types.items()}

        def put(topic, t, data):
            writer.write(ids[topic] if topic != '/diagnostics' else topic, data, t)
            written[topic].append((t, data))

        for k in range(TICKS):
            t = k * TS_NS
            theta, omega = joint_values(k)
            put('/clock', t, encode_clock(t))
            put('/joint_states', t, encode_joint_state(stamp_ns=t, names=(JOINT,),
                                                       position=(theta,), velocity=(omega,)))
            if k % 100 == 0:
                put('/diagnostics', t, serialize_message(diagnostics(t)))
            if k == 150:
                put('/parameter_events', t, parameter_event(t))
    return Sample(Path(path), written, types)
