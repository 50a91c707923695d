"""Offered QoS profiles in rosbag2's (metadata version 9) serialized form.

rosbag2 stores, per topic, the list of QoS profiles the publishers offered. Version 9
(Jazzy) writes policy names as lower-case strings (``keep_last``, ``reliable``,
``transient_local``, ``automatic`` ...) and durations as ``{sec, nsec}``; an infinite
duration is ``sec: 9223372036, nsec: 854775807`` (RMW_DURATION_INFINITE, what the Jazzy
middleware reports for "unset"). In ``metadata.yaml`` the list is a YAML sequence; in the
MCAP channel metadata key ``offered_qos_profiles`` it is that sequence dumped to a YAML
string (no trailing newline), like ``rosbag2_storage::serialize_rclcpp_qos_vector``.

Pure module: it must not import rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import yaml

from servo_sim.bag._yaml import dump_yaml
from servo_sim.errors import BagError

__all__ = ['DURATION_INFINITE_NS', 'LOOP_QOS', 'QosProfile', 'parse_qos_profiles',
           'qos_profile_dicts', 'qos_profiles_yaml']

_NS_PER_S = 1_000_000_000
DURATION_INFINITE_NS = 9223372036 * _NS_PER_S + 854775807
"""RMW_DURATION_INFINITE in ns (= 2**63 - 1); serialized as sec 9223372036, nsec 854775807."""

HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
RELIABILITY = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
DURABILITY = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
LIVELINESS = ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
              'best_available')
# The tuples above are in rmw enum order: metadata version <= 8 stored these integers.


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile; durations in integer ns, ``None`` = infinite (unset)."""

    history: str = 'keep_last'
    depth: int = 1000
    reliability: str = 'reliable'
    durability: str = 'transient_local'
    deadline_ns: Optional[int] = None
    lifespan_ns: Optional[int] = None
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: Optional[int] = None
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        """Validate policy names, depth and durations."""
        for field, allowed in (('history', HISTORY), ('reliability', RELIABILITY),
                               ('durability', DURABILITY), ('liveliness', LIVELINESS)):
            if getattr(self, field) not in allowed:
                raise BagError(f'QoS {field} {getattr(self, field)!r} is not one of '
                               f'{", ".join(allowed)}')
        if not isinstance(self.depth, int) or self.depth < 0:
            raise BagError(f'QoS depth {self.depth!r} must be an int >= 0')
        for field in ('deadline_ns', 'lifespan_ns', 'liveliness_lease_duration_ns'):
            value = getattr(self, field)
            if value is not None and (not isinstance(value, int) or value < 0):
                raise BagError(f'QoS {field} {value!r} must be None or an int >= 0')

    def to_dict(self) -> Dict[str, Any]:
        """Return the rosbag2 v9 mapping of this profile (key order as rosbag2 writes it)."""
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': _duration(self.deadline_ns),
            'lifespan': _duration(self.lifespan_ns),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': _duration(self.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, item: Mapping[str, Any]) -> 'QosProfile':
        """Build a profile from a rosbag2 mapping (v9 names or v<=8 integers)."""
        try:
            return cls(
                history=_policy(item['history'], HISTORY),
                depth=int(item['depth']),
                reliability=_policy(item['reliability'], RELIABILITY),
                durability=_policy(item['durability'], DURABILITY),
                deadline_ns=_from_duration(item['deadline']),
                lifespan_ns=_from_duration(item['lifespan']),
                liveliness=_policy(item['liveliness'], LIVELINESS),
                liveliness_lease_duration_ns=_from_duration(item['liveliness_lease_duration']),
                avoid_ros_namespace_conventions=bool(item['avoid_ros_namespace_conventions']),
            )
        except (KeyError, TypeError, ValueError) as err:
            if isinstance(err, BagError):
                raise
            raise BagError(f'invalid offered QoS profile {dict(item)!r}: {err!r}') from err


LOOP_QOS = QosProfile()
"""QoS of the loop topics (docs/ros-interface.md): RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 1000."""


def _duration(ns: Optional[int]) -> Dict[str, int]:
    """Return ``{sec, nsec}`` of a duration in ns (None = infinite)."""
    sec, nsec = divmod(DURATION_INFINITE_NS if ns is None else ns, _NS_PER_S)
    return {'sec': sec, 'nsec': nsec}


def _from_duration(item: Mapping[str, Any]) -> Optional[int]:
    """Return ns of a ``{sec, nsec}`` mapping; None for infinite (any Foxy-era encoding too)."""
    sec, nsec = int(item['sec']), int(item['nsec'])
    if (sec, nsec) in ((9223372036, 854775807), (0x7FFFFFFF, 0xFFFFFFFF),
                       (0x7FFFFFFF, 0x7FFFFFFF)) or sec * _NS_PER_S + nsec >= 2 ** 63 - 1:
        return None
    return sec * _NS_PER_S + nsec


def _policy(value: Any, names: Sequence[str]) -> str:
    """Return the policy name of a v9 string or a v<=8 rmw enum integer."""
    if isinstance(value, bool):
        raise ValueError(f'policy {value!r} is not a name or an integer')
    if isinstance(value, int):
        return names[value] if 0 <= value < len(names) else 'unknown'
    value = str(value).lower()
    return value if value in names else 'unknown'


ProfilesLike = Union[None, str, QosProfile, Sequence[Union[QosProfile, Mapping[str, Any]]]]


def qos_profile_dicts(profiles: ProfilesLike) -> List[Dict[str, Any]]:
    """Return the rosbag2 v9 list of mappings for ``profiles``.

    ``profiles`` is a QosProfile, a sequence of QosProfile or mappings, a serialized YAML
    string (as stored in MCAP channel metadata, v9 names or v<=8 integers; '' = none), or
    None (= [LOOP_QOS]).
    """
    return [p.to_dict() for p in parse_qos_profiles(profiles)]


def parse_qos_profiles(profiles: ProfilesLike) -> List[QosProfile]:
    """Return ``profiles`` (see qos_profile_dicts) as a list of QosProfile."""
    if profiles is None:
        return [LOOP_QOS]
    if isinstance(profiles, QosProfile):
        return [profiles]
    if isinstance(profiles, str):
        if not profiles.strip():
            return []
        try:
            loaded = yaml.safe_load(profiles)
        except yaml.YAMLError as err:
            raise BagError(f'offered_qos_profiles is not valid YAML: {err}') from err
        if loaded is None:
            return []
        if not isinstance(loaded, list):
            raise BagError(f'offered_qos_profiles is not a YAML list: {profiles!r}')
        profiles = loaded
    out = []
    for item in profiles:
        if isinstance(item, QosProfile):
            out.append(item)
        elif isinstance(item, Mapping):
            out.append(QosProfile.from_dict(item))
        else:
            raise BagError(f'offered QoS profile {item!r} is not a mapping')
    return out


def qos_profiles_yaml(profiles: ProfilesLike = None) -> str:
    """Return ``profiles`` serialized as rosbag2 v9 writes the MCAP channel metadata value."""
    dicts = qos_profile_dicts(profiles)
    return dump_yaml(dicts).rstrip('\n') if dicts else '[]'
