"""One exception root for the whole rig, one subclass per layer.

Messages say what was wrong (quoting the bad value), where, and what to do; the CLI prints them as one line.
"""


class RigError(Exception):
    """Base of every error the rig raises on purpose."""


class DesignError(RigError, ValueError):
    """A design file or design value is invalid."""


class UnreachablePoseError(RigError, ValueError):
    """The linkage cannot be assembled at the requested pose."""


class CalibrationError(RigError):
    """A calibration file is invalid or a calibration could not be computed."""


class VisionError(RigError):
    """An image could not be read or analysed."""


class CorruptFrameError(VisionError):
    """A camera's frame does not decode (truncated or corrupt JPEG: a USB glitch). A run flags the frame and goes
    on; only many in a row stop it."""


class ProtocolError(RigError):
    """A malformed, unexpected or rejected message on the serial link."""


class DeviceTimeout(RigError, TimeoutError):
    """The device did not answer in time."""


class DeviceUnavailable(RigError):
    """A port or device could not be opened or went away."""


class ActuatorFault(RigError):
    """The actuator reported a fault (stall, limit, watchdog, e-stop)."""


class DatasetError(RigError):
    """A dataset is missing, corrupt or of an unknown schema."""


class ConfigError(RigError, ValueError):
    """A rig configuration file is invalid."""
