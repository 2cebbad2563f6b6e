"""The root of alice's exceptions.

Every error a user can cause (bad config, bad file, bad argument) is an ``AliceError``
whose message says what was expected, what was found and what to do. ``alice.cli`` prints
those without a traceback and exits non-zero; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class AliceError(Exception):
    """A user-facing error: the message is complete and meant to be read by an operator."""


class ConfigError(AliceError, ValueError):
    """A configuration value, file or argument is invalid."""


class InputFileError(AliceError):
    """An input file (video, template, saved table, config) is missing or unreadable."""


class DeviceError(AliceError):
    """A device (camera, serial port) is missing, vanished or misbehaves."""
