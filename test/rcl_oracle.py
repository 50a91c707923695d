"""rcl itself as the oracle for parameter files: what a node started with a file receives.

:func:`node_overrides` starts rclpy with ``--ros-args --params-file FILE`` in a context of its
own and creates a node of the given name and namespace: rcl parses the file
(rcl_yaml_param_parser) and rclpy picks the sections that match the node, exactly as for any
node started with that file.  The node declares nothing, so every value arrives with the type
rcl gave it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any


class RclRefused(Exception):
    """rcl refused the file (its message)."""


def node_overrides(path: str | Path, *, node: str = 'probe',
                   namespace: str = '') -> dict[str, tuple[str, Any]]:
    """name -> (ROS type name as rclpy has it: 'DOUBLE', 'INTEGER_ARRAY', ...; value) of what
    the node ``namespace/node`` gets from the parameter file ``path``; RclRefused if rcl
    refuses the file."""
    import rclpy
    from rclpy.context import Context

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = Context()
    try:
        rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context)
    except Exception as err:  # rclpy's RCLError: "Couldn't parse params file ..."
        raise RclRefused(str(err)) from err
    try:
        probe = rclpy.create_node(node, namespace=namespace or None, context=context,
                                  start_parameter_services=False, enable_rosout=False)
        try:
            return {name: (p.type_.name, p.value)
                    for name, p in probe._parameter_overrides.items()}
        finally:
            probe.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
