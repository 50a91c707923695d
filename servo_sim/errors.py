"""Domain exceptions of servo_sim (one module, like rosbags' errors.py)."""


class ServoSimError(Exception):
    """Base of every servo_sim error."""


class ParameterError(ServoSimError, ValueError):
    """A parameter value, name or file is invalid; the message names it and what is allowed."""


class BagError(ServoSimError, ValueError):
    """A bag directory or MCAP file cannot be written or read."""


class ExperimentError(ServoSimError):
    """An experiment run failed (a node died, the loop stalled, a process did not start)."""
