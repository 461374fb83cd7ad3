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


class MessageError(MMTeleopError, ValueError):
    """A message that does not decode or validate (bad JSON, wrong kind, bad field).

    Attributes:
        field: Dotted path of the offending field (``"commands[0].q[2]"``), or
            ``None`` when the problem is the text as a whole (not JSON).
        error_type: The validator's error code (``"finite_number"``,
            ``"extra_forbidden"``, ...), so a receiver can pick a rejection reason.
    """

    def __init__(
        self, message: str, *, field: str | None = None, error_type: str | None = None
    ) -> None:
        super().__init__(message)
        self.field = field
        self.error_type = error_type
