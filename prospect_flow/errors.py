"""One exception tree for the package; the CLI turns these into one-line messages."""


class ProspectError(Exception):
    """Base of every error prospect_flow raises on purpose."""


class ConfigError(ProspectError):
    """A config file or option is wrong: the message names the key path."""


class MessageError(ProspectError):
    """A payload could not be decoded as the schema its topic declares."""


class RecordingError(ProspectError):
    """A recording is missing, truncated, corrupt or holds something we cannot decode."""


class BusError(ProspectError):
    """The pub/sub transport could not be opened or used."""


class ReplayError(ProspectError):
    """Replay could not reproduce, or a --verify found a divergent message."""


class KinematicsError(ProspectError):
    """A pose cannot be reached or a geometry is impossible."""


class UnreachablePoseError(KinematicsError):
    """A Stewart or arm pose outside the workspace; never sent to an actuator."""


class CalibrationError(ProspectError):
    """Spectra and references do not fit together (integration time, axis, saturation, NaN)."""


class PlanningError(ProspectError):
    """Preprocessing or viewpoint planning produced nothing usable."""


class DriverError(ProspectError):
    """A hardware device (or its emulator) misbehaved, timed out or is missing."""


class GoalRefusedError(DriverError):
    """A goal outside a device's limits (a servo's tick window): refused before anything was sent."""
