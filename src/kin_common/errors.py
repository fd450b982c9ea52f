"""User-facing errors. The CLI turns these into one line and exit code 2, never a traceback."""

from __future__ import annotations


class KinError(Exception):
    """Base class for errors that are the user's to fix (bad config, bad argument)."""


class ConfigError(KinError, ValueError):
    """A config value is missing, of the wrong type or out of range.

    The message always names the key, the offending value and what is allowed.
    """

    def __init__(self, key: str, value: object, allowed: str, source: str | None = None):
        self.key, self.value, self.allowed, self.source = key, value, allowed, source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{key}: got {value!r}; allowed: {allowed}")


class DdsWedged(Exception):
    """A DDS teardown hung in this process (kin_bringup.orchestrator._Graph.close): what could
    be written is written, and the process must end without waiting for the hung thread, whose
    participant Fast DDS's exit handlers would try to delete again (kin_bringup.cli)."""

    exit_code = 75  # EX_TEMPFAIL: try again (kin run --resume)
