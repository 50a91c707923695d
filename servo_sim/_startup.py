"""What every servo_sim executable does first: DDS discovery on this host unless the user
chose otherwise, and a quiet exit for a Ctrl-C while it is still starting up.

Discovery (:func:`local_discovery`): ROS 2 Jazzy discovers nodes on the whole subnet by
default (multicast); a simulation has no reason to be seen from other machines, so an
executable sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` when the variable is unset (its
children, the runner's nodes, inherit it).  Nodes of the same host still discover each other
whatever the setting of either side (LOCALHOST or SUBNET), so a ``ros2`` command without the
variable sees the graph.  Any value the user set, ``SUBNET`` to run the graph across
machines included, is left as it is.

Ctrl-C:
Importing rclpy, numpy and the message packages takes one to two seconds; until a node's
``main()`` installs its own SIGINT/SIGTERM handlers (``runtime.init``), Python's default
turns a Ctrl-C into a ``KeyboardInterrupt`` traceback and a death by signal (exit code -2,
which ``ros2 launch`` reports as an ERROR for every node of a launch stopped early).  The
scripts of console entry points do ``from servo_sim.nodes.plant import main`` and then call
it, so "still starting up" is "the script has no ``main`` yet".
:func:`quiet_interrupts` runs first thing when ``servo_sim.nodes`` or ``servo_sim.cli`` is
imported, and only in a process started as one of servo_sim's executables (never in a
test run or a Python session that imports the package).  This module imports nothing but
the standard library.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from typing import Any

#: The executables of setup.py's CONSOLE_SCRIPTS (the test suite checks the two agree).
EXECUTABLES = frozenset((
    'plant', 'encoder', 'step_reference', 'p_controller', 'lead_compensator',
    'friction_compensator', 'recorder', 'replay', 'experiment', 'report', 'reindex',
    'verify', 'servo_benchmark'))


def started_as_executable(argv: list[str] | None = None) -> bool:
    """True if this process is one of :data:`EXECUTABLES` (``ros2 run``, ``ros2 launch``,
    ``.venv/bin``: its argv[0] is the script of that name)."""
    argv = sys.argv if argv is None else argv
    return bool(argv) and Path(argv[0]).name in EXECUTABLES


class EarlyInterrupt:
    """The SIGINT handler of an executable that is starting up (see the module docstring);
    ``seen`` tells the program, once it installs its own handler, that a Ctrl-C came."""

    def __init__(self, exit_code: int) -> None:
        self.exit_code = exit_code
        self.seen = False

    def __call__(self, signum: int, frame: Any) -> None:
        self.seen = True
        if not hasattr(sys.modules.get('__main__'), 'main'):
            # still importing: nothing to close yet, and an exception raised here may be
            # swallowed by the import machinery ("Exception ignored in ..."), losing the stop
            os._exit(self.exit_code)
        raise KeyboardInterrupt


#: ROS_AUTOMATIC_DISCOVERY_RANGE of an executable whose environment does not set it
DEFAULT_DISCOVERY_RANGE = 'LOCALHOST'


def local_discovery(environ: dict[str, str] | None = None) -> bool:
    """Set ``ROS_AUTOMATIC_DISCOVERY_RANGE`` to :data:`DEFAULT_DISCOVERY_RANGE` in
    ``environ`` (default ``os.environ``) if it is unset or empty; True if it was set here."""
    env = os.environ if environ is None else environ
    if env.get('ROS_AUTOMATIC_DISCOVERY_RANGE'):
        return False
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = DEFAULT_DISCOVERY_RANGE
    return True


def executable_startup(exit_code: int) -> None:
    """First thing in a process started as one of :data:`EXECUTABLES` (nothing otherwise:
    a test run or a Python session that imports the package keeps its environment):
    :func:`local_discovery` and :func:`quiet_interrupts`."""
    if started_as_executable():
        local_discovery()
        quiet_interrupts(exit_code)


def quiet_interrupts(exit_code: int) -> bool:
    """Install :class:`EarlyInterrupt`: while the executable's script is still importing its
    ``main``, SIGINT ends the process at once with ``exit_code`` and no traceback; from then
    on it raises ``KeyboardInterrupt`` as Python's default does, and the program learns
    from :func:`interrupted` that it came.  True if installed (an executable that still has
    Python's default handler)."""
    if not started_as_executable() or signal.getsignal(signal.SIGINT) is not \
            signal.default_int_handler:
        return False
    signal.signal(signal.SIGINT, EarlyInterrupt(exit_code))
    return True


def interrupted(handler: Any) -> bool:
    """True if ``handler`` (what ``signal.getsignal(SIGINT)`` gave before the program
    installed its own) is an :class:`EarlyInterrupt` that has seen a SIGINT."""
    return isinstance(handler, EarlyInterrupt) and handler.seen
