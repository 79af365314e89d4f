"""One error tree, split by phase, so the CLI can turn any of them into one clear line.

Library code raises these; only ``groundstation.cli`` prints them and picks an exit status.
Each message names the likely fix.
"""

from __future__ import annotations


class GroundStationError(Exception):
    """Base of every error this package raises on purpose."""

    exit_code = 1


class ConfigError(GroundStationError):
    """A setting is missing, malformed or out of range."""

    exit_code = 2


class UnavailableError(GroundStationError):
    """A device, port or peer is not there (unplugged, wrong path, no permission)."""

    exit_code = 3


class StartupError(GroundStationError):
    """Something failed while the service was starting."""

    exit_code = 4


class LinkIOError(GroundStationError):
    """An open link failed at run time (unplugged board, dropped socket)."""

    exit_code = 5


class LinkTimeoutError(GroundStationError):
    """A peer stopped answering within its deadline."""

    exit_code = 6
