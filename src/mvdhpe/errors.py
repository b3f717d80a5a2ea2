"""Exception types raised for problems a user can fix (bad files, bad arguments)."""

from __future__ import annotations


class MvdhpeError(Exception):
    """Base class of every error the package raises on purpose; the CLI prints its message and
    exits with ``exit_status``."""

    exit_status = 2


class InputError(MvdhpeError, ValueError):
    """An argument or array has the wrong shape, type or value."""


class DataError(MvdhpeError):
    """A file or folder is missing, unreadable or not in the expected format."""


class CalibrationError(MvdhpeError):
    """Cameras cannot be related (no shared view, degenerate geometry)."""


class CalibrationRejected(CalibrationError):
    """The calibration failed its self-checks (exit status 3): no later stage may use it."""

    exit_status = 3
