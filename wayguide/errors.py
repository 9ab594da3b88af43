"""The one exception hierarchy of wayguide.

Every error the system knows how to explain derives from :class:`WayguideError`.
Entry points catch it once, print one clear line and exit 1 (see ``wayguide.cli``).
"""


class WayguideError(Exception):
    """Base of every known wayguide error."""


class ConfigError(WayguideError):
    """The configuration file or an environment variable is wrong."""


class SchemaError(WayguideError):
    """A message does not match its schema (field, expected vs actual)."""


class BusError(WayguideError):
    """The Zenoh bus could not be opened or used."""


class DeviceError(WayguideError):
    """A camera, IMU or audio device failed or is missing."""


class RecordingError(WayguideError):
    """A recording is missing, truncated or corrupt."""


class ModelError(WayguideError):
    """A detector model is missing or has the wrong layout."""


class InputError(WayguideError):
    """An offline input (dataset folder, file) is missing or malformed."""
