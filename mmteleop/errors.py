"""The project's exception root.

Every error raised on bad input derives from :class:`MMTeleopError`, so callers can
catch the project's errors without catching programming mistakes.
"""


class MMTeleopError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(MMTeleopError, ValueError):
    """A configuration value (arm name, gain, tolerance, scenario key) is invalid."""


class UnknownArmError(ConfigError, KeyError):
    """An arm name that is not in the registry."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ProtocolError(MMTeleopError):
    """An event that the current protocol state does not allow."""
