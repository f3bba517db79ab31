"""The project's own error types: the CLI turns each into one line and exit status 1."""

__all__ = ["AppmapError", "LogError", "CameraModelError", "MapFileError", "ConfigError"]


class AppmapError(Exception):
    """A known failure with a message fit for a user: what is wrong and what to do."""


class LogError(AppmapError):
    """An MCAP log that cannot be read, or lacks what was asked of it."""


class CameraModelError(AppmapError):
    """A camera model that is missing, incomplete or inconsistent with the frames."""


class MapFileError(AppmapError):
    """A saved map that cannot be read or was made with other parameters."""


class ConfigError(AppmapError):
    """A configuration file or option that is not valid."""
