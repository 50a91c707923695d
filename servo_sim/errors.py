"""Domain exceptions of servo_sim (one module, like rosbags' errors.py)."""


def one_line(err: BaseException, *, limit: int = 300) -> str:
    """``err`` as one line of at most ``limit`` characters (the texts of rcl, YAML and
    struct errors span several)."""
    text = ' '.join(str(err).split()) or type(err).__name__
    return text if len(text) <= limit else text[:limit - 3] + '...'


class ServoSimError(Exception):
    """Base of every servo_sim error."""


class ParameterError(ServoSimError, ValueError):
    """A parameter value, name or file is invalid; the message names it and what is allowed."""


class MessageError(ServoSimError, ValueError):
    """A message a node cannot use: not valid CDR of its type, or a value it cannot take
    (e.g. not finite)."""


class CdrError(MessageError):
    """Bytes are not a valid CDR message of the expected type, or a value cannot be encoded."""


class BagError(ServoSimError, ValueError):
    """A bag directory or MCAP file cannot be written or read."""


class BagExistsError(BagError):
    """The output directory already holds a bag and replacing it was not asked for."""


class ExperimentError(ServoSimError):
    """An experiment run failed (a node died, the loop stalled, a process did not start)."""


class ReplayError(ServoSimError, ValueError):
    """The bag cannot be replayed as asked (unknown topic, type not installed, no messages)."""


class ReportError(ServoSimError):
    """A bag cannot be read or an output cannot be written (one-line message)."""


class ServiceTimeout(ServoSimError, TimeoutError):
    """A service did not appear, or did not answer, in time."""


class SolverError(ServoSimError):
    """The solve_ivp reference (servo_sim.core.reference) failed to integrate a tick."""
