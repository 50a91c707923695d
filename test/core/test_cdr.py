"""servo_sim.core.cdr against rclpy (rmw_fastrtps) and rosbags, on a table of messages."""
import math
import re
import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import get_typestore, Stores
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from servo_sim.core.cdr import (CdrError, decode_clock, decode_joint_state, encode_clock,
                                encode_joint_state, joint_state_decoder, joint_state_encoder,
                                JointStateData, NOT_FINITE)
from servo_sim.errors import MessageError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
NAN = float('nan')
INF = float('inf')

GOOD_STREAM = encode_joint_state(stamp_ns=5, frame_id='f', names=('joint1',),
                                 position=(1.0,), velocity=(2.0,))

# (stamp_ns, frame_id, names, position, velocity, effort)
CASES = {
    'empty': (0, '', (), (), (), ()),
    'one_joint': (1_500_000_001, '', ('joint1',), (0.25,), (-1.5,), (3.0,)),
    'position_only': (7, '', ('j',), (1.0,), (), ()),
    'effort_only': (10**9, '', ('joint1',), (), (), (2.5,)),
    'three_joints': (123_456_789_012, 'base_link', ('shoulder', 'elbow', 'wrist'),
                     (0.1, 0.2, 0.3), (1.0, 2.0, 3.0), (-1.0, -2.0, -3.0)),
    'odd_names': (5, 'ab', ('a', 'bb', 'ccc', 'dddd', 'eeeee'), (1.0,) * 5, (), (2.0,) * 5),
    'odd_frame': (5, 'odd', ('x',), (1.0,), (2.0,), ()),
    'frame_len_4': (5, 'abcd', ('xyz',), (1.0, 2.0), (3.0,), (4.0, 5.0, 6.0)),
    'negative_time': (-1, 'f', ('j',), (1.0,), (2.0,), (3.0,)),
    'negative_seconds': (-1_700_000_000, '', ('j',), (1.0,), (), ()),
    'int32_limits': ((2**31 - 1) * 10**9 + 999_999_999, '', ('j',), (), (), ()),
    'int32_min': (-(2**31) * 10**9, '', ('j',), (), (), ()),
    'nan_inf': (42, '', ('j1', 'j2'), (NAN, INF), (-INF, -0.0), (5e-324, 1.7976931348623157e308)),
    'unicode': (3, 'Rahmen-\u00fc', ('gel\u00e9nk', '\u95a2\u7bc0'), (1.0, 2.0), (), ()),
    'mismatched_lengths': (9, 'w', ('a', 'b'), (1.0,), (1.0, 2.0, 3.0), ()),
}


def _rclpy_msg(stamp_ns, frame_id, names, position, velocity, effort):
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = list(position)
    msg.velocity = list(velocity)
    msg.effort = list(effort)
    return msg


def _rosbags_msg(stamp_ns, frame_id, names, position, velocity, effort):
    types = TYPESTORE.types
    sec, nsec = divmod(stamp_ns, 10**9)
    header = types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec), frame_id=frame_id)
    return types['sensor_msgs/msg/JointState'](
        header=header, name=list(names), position=np.array(position, dtype=np.float64),
        velocity=np.array(velocity, dtype=np.float64), effort=np.array(effort, dtype=np.float64))


def _padding(names_frame_arrays):
    """Padding byte positions (absolute, after the 4-byte header) of a JointState, by spec."""
    frame_id, names, arrays = names_frame_arrays
    pads = []
    off = 8                                   # sec, nanosec

    def align(n):
        nonlocal off
        while off % n:
            pads.append(4 + off)
            off += 1

    off += 4 + len(frame_id.encode()) + 1
    align(4)
    off += 4
    for name in names:
        align(4)
        off += 4 + len(name.encode()) + 1
    for arr in arrays:
        align(4)
        off += 4
        if arr:
            align(8)
            off += 8 * len(arr)
    return pads, 4 + off


def _bits(values):
    """Exact bit patterns of floats, so that NaN == NaN and -0.0 != 0.0."""
    return tuple(struct.pack('<d', v) for v in values)


def _same(decoded, case):
    stamp_ns, frame_id, names, position, velocity, effort = case
    assert decoded.stamp_ns == stamp_ns
    assert decoded.frame_id == frame_id
    assert decoded.names == tuple(names)
    for got, want in zip((decoded.position, decoded.velocity, decoded.effort),
                         (position, velocity, effort)):
        assert isinstance(got, tuple)
        assert _bits(got) == _bits(want)


def _encode(case):
    stamp_ns, frame_id, names, position, velocity, effort = case
    return encode_joint_state(stamp_ns=stamp_ns, frame_id=frame_id, names=names,
                              position=position, velocity=velocity, effort=effort)


@pytest.mark.parametrize('name', sorted(CASES))
def test_encode_matches_rosbags_exactly(name):
    case = CASES[name]
    ours = _encode(case)
    ref = TYPESTORE.serialize_cdr(_rosbags_msg(*case), 'sensor_msgs/msg/JointState')
    assert ours == bytes(ref)


@pytest.mark.parametrize('name', sorted(CASES))
def test_encode_matches_rclpy_except_padding(name):
    """rclpy (rmw_fastrtps) leaves padding uninitialised and adds estimator slack at the end."""
    case = CASES[name]
    ours = _encode(case)
    theirs = serialize_message(_rclpy_msg(*case))
    pads, length = _padding((case[1], case[2], case[3:]))
    assert len(ours) == length
    assert 0 <= len(theirs) - len(ours) <= 3 * 7     # alignment the size estimator assumes
    assert all(ours[i] == 0 for i in pads)
    mask = set(pads)
    assert bytes(b for i, b in enumerate(ours) if i not in mask) == \
        bytes(b for i, b in enumerate(theirs[:len(ours)]) if i not in mask)


@pytest.mark.parametrize('name', sorted(CASES))
def test_decode_rclpy_bytes_and_round_trip(name):
    case = CASES[name]
    theirs = serialize_message(_rclpy_msg(*case))
    _same(decode_joint_state(theirs), case)
    _same(decode_joint_state(_encode(case)), case)
    _same(decode_joint_state(_encode(case)), case)      # second time: cached layout
    back = deserialize_message(_encode(case), JointState)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == divmod(case[0], 10**9)
    assert back.name == list(case[2])
    assert _bits(back.position) == _bits(case[3])


@pytest.mark.parametrize('name', sorted(CASES))
def test_decode_equals_rosbags_deserializer(name):
    case = CASES[name]
    data = _encode(case)
    ref = TYPESTORE.deserialize_cdr(data, 'sensor_msgs/msg/JointState')
    # rosbags refuses rclpy's bytes when they carry estimator slack; ours have none
    for got in (decode_joint_state(data), decode_joint_state(serialize_message(
            _rclpy_msg(*case)))):
        assert got.stamp_ns == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
        assert got.frame_id == ref.header.frame_id
        assert list(got.names) == ref.name
        assert _bits(got.position) == _bits(ref.position.tolist())
        assert _bits(got.velocity) == _bits(ref.velocity.tolist())
        assert _bits(got.effort) == _bits(ref.effort.tolist())


def test_decoded_type_and_inputs():
    data = encode_joint_state(stamp_ns=1, names=['a'], position=np.array([1.5]),
                              velocity=[2], effort=(3.0,))
    msg = decode_joint_state(memoryview(data))
    assert isinstance(msg, JointStateData)
    assert msg == JointStateData(1, '', ('a',), (1.5,), (2.0,), (3.0,))


def test_layouts_sharing_a_length_do_not_mix():
    """Same length and prefix, different velocity/effort split: the cache must not confuse."""
    a = encode_joint_state(stamp_ns=1, names=('j',), position=(0.0,), velocity=(1.0,),
                           effort=(2.0, 3.0))
    b = encode_joint_state(stamp_ns=1, names=('j',), position=(0.0,), velocity=(1.0, 2.0),
                           effort=(3.0,))
    assert len(a) == len(b) and a[:44] == b[:44]
    for _ in range(2):
        assert decode_joint_state(a)[4:] == ((1.0,), (2.0, 3.0))
        assert decode_joint_state(b)[4:] == ((1.0, 2.0), (3.0,))


def test_stream_decoder_equals_decode_joint_state_whatever_comes_next():
    """One decoder fed the whole table twice, in an order that changes layout every message
    and repeats each (the kept layout must neither stick nor mix): the same values as
    decode_joint_state, bit for bit."""
    decode = joint_state_decoder()
    for name in sorted(CASES) * 2:
        data = _encode(CASES[name])
        for form in (data, data, bytearray(data), memoryview(data)):
            got = decode(form)
            assert isinstance(got, JointStateData)
            _same(got, CASES[name])


def test_stream_decoder_keeps_layouts_sharing_a_length_apart():
    a = encode_joint_state(stamp_ns=1, names=('j',), position=(0.0,), velocity=(1.0,),
                           effort=(2.0, 3.0))
    b = encode_joint_state(stamp_ns=2, names=('j',), position=(0.0,), velocity=(1.0, 2.0),
                           effort=(3.0,))
    c = encode_joint_state(stamp_ns=3, names=('k',), position=(0.0,), velocity=(1.0,),
                           effort=(2.0, 3.0))
    decode = joint_state_decoder()
    for data, want in [(a, a), (b, b), (a, a), (c, c), (a, a)] * 2:
        assert decode(data) == decode_joint_state(want)


def test_stream_decoder_keeps_its_own_layout_when_another_shares_length_and_prefix(
        monkeypatch):
    """Both layouts cached (the other one first): a stream of one of them must keep its own
    layout and stay on the fast path (no call of decode_joint_state after the first)."""
    import servo_sim.core.cdr as cdr
    a = encode_joint_state(stamp_ns=1, names=('j',), position=(0.0,), velocity=(1.0,),
                           effort=(2.0, 3.0))
    b = encode_joint_state(stamp_ns=2, names=('j',), position=(0.0,), velocity=(1.0, 2.0),
                           effort=(3.0,))
    decode_joint_state(a)
    decode_joint_state(b)
    decode = joint_state_decoder()
    assert decode(a)[4:] == ((1.0,), (2.0, 3.0))
    slow = []
    monkeypatch.setattr(cdr, 'decode_joint_state',
                        lambda data: slow.append(data) or decode_joint_state(data))
    for _ in range(3):
        assert decode(a)[4:] == ((1.0,), (2.0, 3.0))
    assert slow == []


@pytest.mark.parametrize('values', [
    ((NAN,), (), ()), ((1.0,), (INF,), ()), ((1.0,), (2.0,), (-INF,)),
    ((1.0, NAN), (2.0,), (3.0,)), ((INF,), (-INF,), ()),
], ids=['nan_position', 'inf_velocity', 'minus_inf_effort', 'second_position', 'inf_minus_inf'])
def test_stream_decoder_refuses_nan_and_inf_when_asked(values):
    position, velocity, effort = values
    good = encode_joint_state(stamp_ns=1, names=('j',), position=(0.0,) * len(position),
                              velocity=(0.0,) * len(velocity), effort=(0.0,) * len(effort))
    bad = encode_joint_state(stamp_ns=2, names=('j',), position=position, velocity=velocity,
                             effort=effort)
    strict, lenient = joint_state_decoder(finite=True), joint_state_decoder()
    refused = pytest.raises(MessageError, match=re.escape(NOT_FINITE))
    with refused:
        strict(bad)  # a first message: the layout is not kept yet
    assert strict(good).position == (0.0,) * len(position)
    with refused:
        strict(bad)  # the same layout as the kept one
    for _ in range(2):
        _same(lenient(bad), (2, '', ('j',), position, velocity, effort))


def _serialized(names: list, position: list, velocity: list = (), effort: list = ()) -> bytes:
    msg = JointState(name=list(names), position=list(position), velocity=list(velocity),
                     effort=list(effort))
    return serialize_message(msg)   # rclpy's bytes: what a foreign publisher sends


@pytest.mark.parametrize('names, position, velocity, effort, why', [
    (['joint2'], [0.1], [], [], "joint names ['joint2'] are not ['joint1']"),
    ([], [], [], [], "joint names [] are not ['joint1']"),
    (['joint1', 'joint2'], [0.1, 0.2], [], [], 'are not'),
    (['joint1'], [0.1, 0.2], [], [], 'position has 2 values for 1 joint(s)'),
    (['joint1'], [0.1], [1.0, 2.0], [], 'velocity has 2 values for 1 joint(s)'),
    (['joint1'], [], [], [1.0, 2.0, 3.0], 'effort has 3 values for 1 joint(s)'),
])
def test_stream_decoder_refuses_other_joints_and_mismatched_arrays(
        names, position, velocity, effort, why):
    """With ``names``: a message about other joints, or with an array that is neither empty
    nor one value per joint, is refused, before and after good messages (whose layout the
    decoder caches) alike; the good ones still decode."""
    decode = joint_state_decoder(finite=True, names=('joint1',))
    good = _serialized(['joint1'], [0.5], [1.5])
    bad = _serialized(names, position, velocity, effort)
    for _ in range(2):
        with pytest.raises(MessageError, match=re.escape(why)):
            decode(bad)
        assert decode(good) == decode_joint_state(good)
    assert decode(_serialized(['joint1'], [], [], [2.0])).effort == (2.0,)  # empty arrays


def test_stream_decoder_passes_finite_values_whose_sum_overflows():
    big = 1.7976931348623157e308
    data = encode_joint_state(stamp_ns=1, names=('j',), position=(big,), velocity=(big,))
    decode = joint_state_decoder(finite=True)
    for _ in range(2):
        assert decode(data).position == (big,)


@pytest.mark.parametrize('data', [
    b'', b'\x00\x00\x00\x00' + GOOD_STREAM[4:], GOOD_STREAM[:-1], GOOD_STREAM[:20],
    GOOD_STREAM[:17] + b'\x01' + GOOD_STREAM[18:],
], ids=['empty', 'big_endian', 'cut_1', 'cut_20', 'no_nul'])
def test_stream_decoder_raises_cdr_error_after_a_good_message(data):
    decode = joint_state_decoder(finite=True)
    decode(GOOD_STREAM)
    with pytest.raises(CdrError):
        decode(data)
    assert decode(GOOD_STREAM) == decode_joint_state(GOOD_STREAM)


@pytest.mark.parametrize('stamp_ns', [0, 1, 999_999_999, 10**9, -1, -10**9 - 1,
                                      (2**31 - 1) * 10**9, -(2**31) * 10**9])
def test_clock_matches_rclpy_and_round_trips(stamp_ns):
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(stamp_ns, 10**9)
    assert encode_clock(stamp_ns) == serialize_message(msg)
    assert decode_clock(serialize_message(msg)) == stamp_ns
    ref = TYPESTORE.deserialize_cdr(encode_clock(stamp_ns), 'rosgraph_msgs/msg/Clock')
    assert ref.clock.sec * 10**9 + ref.clock.nanosec == stamp_ns


@pytest.mark.parametrize('stamp_ns', [2**31 * 10**9, -(2**31) * 10**9 - 1, 1.5, '1', None])
def test_bad_stamps_are_refused(stamp_ns):
    with pytest.raises(CdrError):
        encode_clock(stamp_ns)
    with pytest.raises(CdrError):
        encode_joint_state(stamp_ns=stamp_ns, names=(), position=())


def _layout_encoder(case):
    _, frame_id, names, position, velocity, effort = case
    return joint_state_encoder(names=names, frame_id=frame_id, position=len(position),
                               velocity=len(velocity), effort=len(effort))


@pytest.mark.parametrize('name', sorted(CASES))
def test_layout_encoder_gives_encode_joint_state_bytes(name):
    case = CASES[name]
    encode = _layout_encoder(case)
    stamp_ns, _, _, position, velocity, effort = case
    for _ in range(2):
        assert encode(stamp_ns, position, velocity, effort) == _encode(case)
    assert encode(stamp_ns, position=list(position), velocity=list(velocity),
                  effort=list(effort)) == _encode(case)


def test_layout_encoder_refuses_other_lengths_even_with_the_same_total():
    encode = joint_state_encoder(names=('j',), position=1, velocity=1)
    assert decode_joint_state(encode(5, (1.0,), (2.0,)))[3:] == ((1.0,), (2.0,), ())
    for arrays in [((1.0, 2.0), ()), ((), (1.0, 2.0)), ((1.0,), (), (2.0,)), ((1.0,),)]:
        with pytest.raises(CdrError, match='lengths'):
            encode(5, *arrays)


@pytest.mark.parametrize('stamp_ns', [2**31 * 10**9, -(2**31) * 10**9 - 1, 1.5, '1', None])
def test_layout_encoder_refuses_bad_stamps(stamp_ns):
    with pytest.raises(CdrError):
        joint_state_encoder(names=('j',), position=1)(stamp_ns, (1.0,))


def test_layout_encoder_refuses_bad_values_and_names():
    with pytest.raises(CdrError):
        joint_state_encoder(names=('j',), position=1)(0, ('x',))
    with pytest.raises(CdrError):
        joint_state_encoder(names=(1,))


def test_bad_values_are_refused():
    with pytest.raises(CdrError):
        encode_joint_state(stamp_ns=0, names=('j',), position=('x',))
    with pytest.raises(CdrError):
        encode_joint_state(stamp_ns=0, names=(1,), position=())


GOOD = encode_joint_state(stamp_ns=5, frame_id='f', names=('joint1',), position=(1.0,),
                          velocity=(2.0,))


@pytest.mark.parametrize('data', [
    b'', b'\x00\x01', b'\x00\x00\x00\x00' + GOOD[4:], GOOD[:-1], GOOD[:20], GOOD[:4],
    GOOD[:12] + b'\x00\x00\x00\x00' + GOOD[16:],           # frame_id length 0
    GOOD[:12] + b'\xff\xff\xff\x7f' + GOOD[16:],           # frame_id length huge
    GOOD[:17] + b'\x01' + GOOD[18:],                       # frame_id not NUL-terminated
    GOOD[:20] + b'\xff\xff\xff\xff' + GOOD[24:],           # name count huge
], ids=['empty', 'short', 'big_endian', 'cut_1', 'cut_20', 'header_only', 'zero_len_string',
        'huge_string', 'no_nul', 'huge_count'])
def test_malformed_joint_state_raises_cdr_error(data):
    with pytest.raises(CdrError):
        decode_joint_state(data)


def test_malformed_clock_raises_cdr_error():
    for data in (b'', encode_clock(1)[:8], b'\x00\x00\x00\x00' + encode_clock(1)[4:]):
        with pytest.raises(CdrError):
            decode_clock(data)


def test_cdr_error_is_a_value_error():
    assert issubclass(CdrError, ValueError)
    assert math.isnan(decode_joint_state(_encode(CASES['nan_inf'])).position[0])


def test_rclpy_serialize_message_slack_is_documented():
    """rmw_fastrtps' serialize_message pads to its size estimate; DDS payloads are exact."""
    ours = encode_joint_state(stamp_ns=0, names=('j1',), position=(1.0,), velocity=(2.0,))
    theirs = serialize_message(_rclpy_msg(0, '', ('j1',), (1.0,), (2.0,), ()))
    assert (len(ours), len(theirs)) == (64, 68)
