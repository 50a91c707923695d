"""Hand-written CDR codec for the two hot-path message types of the loop.

Covers ``sensor_msgs/msg/JointState`` and ``rosgraph_msgs/msg/Clock`` in the encoding ROS 2
uses on the wire and in bags: a 4-byte encapsulation header ``00 01 00 00`` (CDR, little
endian, XCDR1) followed by the plain CDR stream. Alignment is relative to the first byte after
the header: ``int32``/``uint32``/string lengths align to 4, ``float64`` elements to 8 (an
empty ``float64[]`` is just its 4-byte count, no padding). Padding bytes are written as zero.

The output is the exact serialized message, like the bytes a DDS publisher puts on the wire
and ``rosbags`` produces. ``rclpy.serialization.serialize_message`` (rmw_fastrtps) returns the
same bytes plus up to 7 bytes of slack at the end (it sizes the buffer with its size
estimator) and leaves padding bytes uninitialised; decoders ignore both.

Times are integer nanoseconds: ``sec = floor(stamp_ns / 1e9)`` and ``nanosec`` in
``[0, 1e9)``, as ``builtin_interfaces/msg/Time`` defines them (so negative times work).
Pure module: it must not import rclpy.
"""

from __future__ import annotations

from math import isfinite as _isfinite
from struct import error as StructError
from struct import Struct
from typing import Callable, Dict, NamedTuple, Optional, Sequence, Tuple

from servo_sim.errors import CdrError, MessageError

__all__ = [
    'CdrError', 'ENCAPSULATION_HEADER', 'JointStateData', 'NOT_FINITE', 'check_joints',
    'decode_clock', 'decode_joint_state', 'encode_clock', 'encode_joint_state',
    'joint_state_decoder', 'joint_state_encoder',
]

ENCAPSULATION_HEADER = b'\x00\x01\x00\x00'
"""CDR_LE encapsulation identifier + zero options, as ROS 2 (Fast DDS, XCDR1) writes it."""

#: Why :func:`joint_state_decoder` with ``finite=True`` refuses a message.
NOT_FINITE = 'a position, velocity or effort is not finite (nan or inf)'

_NS_PER_S = 1_000_000_000
_INT32_MIN = -(2 ** 31)
_INT32_MAX = 2 ** 31 - 1
_CACHE_LIMIT = 512

_U32 = Struct('<I')
_u32_from = _U32.unpack_from
_STAMP_LEN = Struct('<iII')          # sec, nanosec, frame_id length
_stamp_len_from = _STAMP_LEN.unpack_from
_CLOCK = Struct('<4siI')             # header, sec, nanosec
_clock_pack = _CLOCK.pack
_clock_from = _CLOCK.unpack_from
_tuple_new = tuple.__new__


class JointStateData(NamedTuple):
    """Decoded ``sensor_msgs/msg/JointState``; times in ns, arrays as tuples of float."""

    stamp_ns: int
    frame_id: str
    names: Tuple[str, ...]
    position: Tuple[float, ...]
    velocity: Tuple[float, ...]
    effort: Tuple[float, ...]

    def finite(self) -> bool:
        """True if every position, velocity and effort is finite (no nan, no inf)."""
        return all(map(_isfinite, self.position + self.velocity + self.effort))


def _split_stamp(stamp_ns: int) -> Tuple[int, int]:
    """Return (sec, nanosec) of an integer ns time; raise CdrError if sec leaves int32."""
    try:
        sec, nsec = divmod(stamp_ns, _NS_PER_S)
    except TypeError as err:
        raise CdrError(f'stamp_ns must be an int number of nanoseconds, got {stamp_ns!r}') \
            from err
    if not _INT32_MIN <= sec <= _INT32_MAX or type(sec) is not int:
        raise CdrError(f'stamp_ns {stamp_ns!r} does not fit builtin_interfaces/Time (int32 sec)')
    return sec, nsec


# --- JointState encoder ---------------------------------------------------------------------
#
# The layout of a JointState depends only on frame_id, the names and the three array lengths,
# so for each such key we build one Struct covering the whole message (constant fields as
# arguments, padding as 'x') and cache it: an encode is then a single Struct.pack call.

_ENCODE_CACHE: Dict[tuple, Tuple[Struct, tuple, Tuple[int, int, int]]] = {}


def _pad(offset: int, align: int) -> int:
    """Return the number of padding bytes that align ``offset`` to ``align``."""
    return -offset % align


def _build_encoder(frame_id: str, names: Tuple[str, ...], n_pos: int, n_vel: int,
                   n_eff: int) -> Tuple[Struct, tuple, Tuple[int, int, int]]:
    """Return (Struct, constant args, array counts) for one JointState layout."""
    fmt = ['<4siI']                   # header, sec, nanosec
    off = 8                           # offsets relative to the end of the header
    frame = frame_id.encode('utf-8') + b'\x00'
    fmt.append(f'I{len(frame)}s')
    off += 4 + len(frame)
    const: list = [len(frame), frame]
    pad = _pad(off, 4)
    fmt.append('x' * pad)
    off += pad
    fmt.append('I')
    off += 4
    const.append(len(names))
    for name in names:
        data = name.encode('utf-8') + b'\x00'
        pad = _pad(off, 4)
        fmt.append('x' * pad + f'I{len(data)}s')
        off += pad + 4 + len(data)
        const += [len(data), data]
    counts = []
    for n in (n_pos, n_vel, n_eff):
        pad = _pad(off, 4)
        fmt.append('x' * pad + 'I')
        off += pad + 4
        counts.append(n)
        if n:
            pad = _pad(off, 8)
            fmt.append('x' * pad + f'{n}d')
            off += pad + 8 * n
    return Struct(''.join(fmt)), tuple(const), tuple(counts)


def encode_joint_state(*, stamp_ns: int, frame_id: str = '', names: Sequence[str],
                       position: Sequence[float], velocity: Sequence[float] = (),
                       effort: Sequence[float] = ()) -> bytes:
    """Serialize a ``sensor_msgs/msg/JointState`` to CDR bytes (with encapsulation header).

    ``stamp_ns`` is the header stamp in integer nanoseconds; ``position`` in rad (or m),
    ``velocity`` in rad/s (or m/s), ``effort`` in N*m (or N), any lengths (also empty).
    Raises CdrError if the stamp does not fit int32 seconds or a value is not a number.
    """
    sec, nsec = _split_stamp(stamp_ns)
    if names.__class__ is not tuple:
        names = tuple(names)
    n_pos = len(position)
    n_vel = len(velocity)
    n_eff = len(effort)
    key = (frame_id, names, n_pos, n_vel, n_eff)
    entry = _ENCODE_CACHE.get(key)
    if entry is None:
        if len(_ENCODE_CACHE) >= _CACHE_LIMIT:
            _ENCODE_CACHE.clear()
        try:
            entry = _build_encoder(frame_id, names, n_pos, n_vel, n_eff)
        except (AttributeError, TypeError) as err:
            raise CdrError(f'frame_id and names must be str: {err}') from err
        _ENCODE_CACHE[key] = entry
    st, const, (c_pos, c_vel, c_eff) = entry
    try:
        return st.pack(ENCAPSULATION_HEADER, sec, nsec, *const, c_pos, *position,
                       c_vel, *velocity, c_eff, *effort)
    except StructError as err:
        raise CdrError(f'JointState arrays must hold floats: {err}') from err


def joint_state_encoder(*, names: Sequence[str], frame_id: str = '', position: int = 0,
                        velocity: int = 0, effort: int = 0) -> Callable[..., bytes]:
    """``encode(stamp_ns, position=(), velocity=(), effort=())`` for one fixed layout.

    ``names``, ``frame_id`` and the array lengths ``position``, ``velocity``, ``effort`` are
    fixed here; ``encode`` returns the same bytes as :func:`encode_joint_state` with them, in
    about 60 % of its time (the loop nodes publish one layout each).  ``encode`` raises CdrError
    on arrays of other lengths, a stamp outside int32 seconds or a value that is not a number.
    """
    names = tuple(names)
    counts = (position, velocity, effort)
    try:
        st, const, _ = _build_encoder(frame_id, names, *counts)
    except (AttributeError, TypeError) as err:
        raise CdrError(f'frame_id and names must be str: {err}') from err
    pack, header, divide = st.pack, ENCAPSULATION_HEADER, divmod

    def encode(stamp_ns: int, position: Sequence[float] = (), velocity: Sequence[float] = (),
               effort: Sequence[float] = ()) -> bytes:
        """Serialized JointState [CDR]: stamp [ns], position [rad], velocity [rad/s],
        effort [N*m or V]."""
        try:
            sec, nsec = divide(stamp_ns, _NS_PER_S)
            got = (len(position), len(velocity), len(effort))
            if got == counts and sec.__class__ is int:
                return pack(header, sec, nsec, *const, got[0], *position, got[1], *velocity,
                            got[2], *effort)
        except (StructError, TypeError):
            pass
        # the slow path names what is wrong
        if (len(position), len(velocity), len(effort)) != counts:
            raise CdrError(f'JointState arrays of lengths {len(position)}, {len(velocity)}, '
                           f'{len(effort)} given to an encoder of {counts}')
        return encode_joint_state(stamp_ns=stamp_ns, frame_id=frame_id, names=names,
                                  position=position, velocity=velocity, effort=effort)

    return encode


# --- JointState decoder ---------------------------------------------------------------------

_DOUBLES: Dict[int, Struct] = {}


def _doubles(n: int) -> Struct:
    """Return the cached Struct of ``n`` little-endian float64."""
    st = _DOUBLES.get(n)
    if st is None:
        if len(_DOUBLES) >= _CACHE_LIMIT:
            _DOUBLES.clear()
        st = _DOUBLES[n] = Struct(f'<{n}d')
    return st


def _check_header(data: bytes, what: str) -> None:
    """Raise CdrError unless ``data`` starts with the CDR_LE encapsulation header."""
    if data[:2] != b'\x00\x01' or len(data) < 4:
        raise CdrError(f'{what}: not little-endian CDR (encapsulation header {data[:4].hex()!r}, '
                       f'expected 00010000)')


def _decode_slow(data: bytes) -> Tuple[JointStateData, int, Tuple[int, int, int]]:
    """Parse a JointState field by field; return (message, end of n_pos count, counts)."""
    end = len(data)
    sec, nsec, flen = _stamp_len_from(data, 4)
    stop = 16 + flen
    if flen == 0 or stop > end or data[stop - 1] != 0:
        raise CdrError(f'JointState: bad CDR string of length {flen} at offset 8')
    frame_id = data[16:stop - 1].decode('utf-8')
    pos = stop + (-stop % 4)                  # the header is 4 bytes: absolute % 4 works
    (n_names,) = _u32_from(data, pos)
    pos += 4
    if n_names * 5 > end - pos:
        raise CdrError(f'JointState: name count {n_names} exceeds the data')
    names = []
    for _ in range(n_names):
        pos += -pos % 4
        (length,) = _u32_from(data, pos)
        start = pos + 4
        stop = start + length
        if length == 0 or stop > end or data[stop - 1] != 0:
            raise CdrError(f'JointState: bad CDR string of length {length} at offset {pos - 4}')
        names.append(data[start:stop - 1].decode('utf-8'))
        pos = stop
    arrays = []
    counts = []
    prefix_end = 0
    for _ in range(3):
        pos += -pos % 4
        (n,) = _u32_from(data, pos)
        pos += 4
        prefix_end = prefix_end or pos
        counts.append(n)
        if n:
            pos += (4 - pos) % 8                 # float64 aligns to 8 after the header
            if 8 * n > end - pos:
                raise CdrError(f'JointState: array of {n} float64 exceeds the data')
            arrays.append(_doubles(n).unpack_from(data, pos))
            pos += 8 * n
        else:
            arrays.append(())
    msg = JointStateData(sec * _NS_PER_S + nsec, frame_id, tuple(names), *arrays)
    return msg, prefix_end, (counts[0], counts[1], counts[2])


def _build_decoder(prefix_end: int, counts: Tuple[int, int, int]) -> Struct:
    """Return a Struct reading sec, nanosec, then each array and the following counts."""
    fmt = ['<iI', 'x' * (prefix_end - 12)]
    pos = prefix_end
    for i, n in enumerate(counts):
        if n:
            pad = (4 - pos) % 8
            fmt.append('x' * pad + f'{n}d')
            pos += pad + 8 * n
        if i < 2:
            pad = -pos % 4
            fmt.append('x' * pad + 'I')
            pos += pad + 4
    return Struct(''.join(fmt))


# Up to 4 layouts per message length: (prefix bytes [12:prefix_end], Struct, frame_id, names,
# counts). A message whose length and prefix (frame_id, names, position count) match a cached
# layout is decoded with a single unpack_from.
_DECODE_CACHE: Dict[int, list] = {}


def decode_joint_state(data: bytes) -> JointStateData:
    """Deserialize CDR bytes of a ``sensor_msgs/msg/JointState`` (trailing bytes ignored).

    Raises CdrError on a wrong encapsulation header, truncated data or invalid strings.
    """
    if data.__class__ is not bytes:
        data = bytes(data)
    size = len(data)
    # several layouts can share a size (e.g. position-only and effort-only messages)
    for prefix, st, frame_id, names, n_pos, n_vel, n_eff in _DECODE_CACHE.get(size, ()):
        if data[12:12 + len(prefix)] == prefix and data[:4] == ENCAPSULATION_HEADER:
            v = st.unpack_from(data, 4)
            i = 2 + n_pos
            j = i + 1 + n_vel
            if v[i] == n_vel and v[j] == n_eff:
                return _tuple_new(JointStateData, (v[0] * _NS_PER_S + v[1], frame_id, names,
                                                   v[2:i], v[i + 1:j], v[j + 1:]))
    _check_header(data, 'JointState')
    try:
        msg, prefix_end, counts = _decode_slow(data)
    except StructError as err:
        raise CdrError(f'JointState: truncated CDR data ({size} bytes): {err}') from err
    except UnicodeDecodeError as err:
        raise CdrError(f'JointState: string is not UTF-8: {err}') from err
    if len(_DECODE_CACHE) >= _CACHE_LIMIT:
        _DECODE_CACHE.clear()
    st = _build_decoder(prefix_end, counts)
    if st.size + 4 <= size:
        layouts = _DECODE_CACHE.setdefault(size, [])
        layouts.insert(0, (data[12:prefix_end], st, msg.frame_id, msg.names, *counts))
        del layouts[4:]
    return msg


def _layout_of(data: bytes, msg: JointStateData) -> tuple | None:
    """The cached layout :func:`decode_joint_state` decoded ``data`` (into ``msg``) with, if
    any (layouts of one length can share a prefix: the array counts tell them apart)."""
    for layout in _DECODE_CACHE.get(len(data), ()):
        if (data[12:12 + len(layout[0])] == layout[0] and layout[5] == len(msg.velocity)
                and layout[6] == len(msg.effort)):
            return layout
    return None


def check_joints(msg: JointStateData, names: Tuple[str, ...]) -> None:
    """MessageError unless ``msg`` is about exactly the joints ``names`` and each of its
    position, velocity and effort arrays is empty or holds one value per joint."""
    if msg.names != names:
        raise MessageError(f'joint names {list(msg.names)} are not {list(names)} (this '
                           f"node's joint_name)")
    n = len(names)
    for field, values in (('position', msg.position), ('velocity', msg.velocity),
                          ('effort', msg.effort)):
        if len(values) not in (0, n):
            raise MessageError(f'{field} has {len(values)} values for {n} joint(s)')


def joint_state_decoder(*, finite: bool = False, names: Optional[Tuple[str, ...]] = None
                        ) -> Callable[[bytes], JointStateData]:
    """``decode(data)`` for one stream of messages (a subscription): :func:`decode_joint_state`
    with the layout of the last message kept at hand, so that a stream of one layout (a loop
    topic) is decoded by one length check, one prefix compare and one ``unpack_from``.

    The same result and errors as :func:`decode_joint_state`; with ``finite``, a message
    whose position, velocity or effort holds nan or inf raises MessageError(NOT_FINITE);
    with ``names``, one about other joints or with arrays of other lengths raises
    MessageError (:func:`check_joints`; checked once per layout: the cached layout of an
    accepted message implies both).
    """
    last: list = [None]  # (size, prefix, prefix end, unpack_from, frame_id, names, i, j, counts)
    header, new, isfinite = ENCAPSULATION_HEADER, _tuple_new, _isfinite
    joints = names

    def decode(data: bytes) -> JointStateData:
        """Deserialize CDR bytes of a ``sensor_msgs/msg/JointState`` (times in ns)."""
        entry = last[0]
        if entry is not None and data.__class__ is bytes:
            size, prefix, stop, unpack, frame_id, names, i, j, n_vel, n_eff = entry
            if len(data) == size and data[12:stop] == prefix and data[:4] == header:
                v = unpack(data, 4)
                if v[i] == n_vel and v[j] == n_eff:
                    # a sum of finite values is finite unless it overflows: check each then
                    if finite and not isfinite(sum(v)) and not all(map(isfinite, v)):
                        raise MessageError(NOT_FINITE)
                    return new(JointStateData, (v[0] * _NS_PER_S + v[1], frame_id, names,
                                                v[2:i], v[i + 1:j], v[j + 1:]))
        msg = decode_joint_state(data)
        if joints is not None:
            check_joints(msg, joints)
        layout = _layout_of(data if data.__class__ is bytes else bytes(data), msg)
        if layout is not None:
            prefix, st, frame_id, names, n_pos, n_vel, n_eff = layout
            i = 2 + n_pos
            last[0] = (len(data), prefix, 12 + len(prefix), st.unpack_from, frame_id, names,
                       i, i + 1 + n_vel, n_vel, n_eff)
        if finite and not msg.finite():
            raise MessageError(NOT_FINITE)
        return msg

    return decode


# --- Clock ------------------------------------------------------------------------------------

def encode_clock(stamp_ns: int) -> bytes:
    """Serialize a ``rosgraph_msgs/msg/Clock`` holding ``stamp_ns`` (integer ns) to CDR."""
    sec, nsec = _split_stamp(stamp_ns)
    return _clock_pack(ENCAPSULATION_HEADER, sec, nsec)


def decode_clock(data: bytes) -> int:
    """Deserialize CDR bytes of a ``rosgraph_msgs/msg/Clock``; return its time in ns."""
    _check_header(data, 'Clock')
    try:
        _, sec, nsec = _clock_from(data, 0)
    except StructError as err:
        raise CdrError(f'Clock: truncated CDR data ({len(data)} bytes)') from err
    return sec * _NS_PER_S + nsec
