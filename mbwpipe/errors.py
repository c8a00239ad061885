"""Errors that mean "bad input", as opposed to bugs.

The command line maps every :class:`MbwpipeError` to a one-line message and
a non-zero exit; anything else is a bug and keeps its traceback.
"""


class MbwpipeError(Exception):
    """Base of all expected failures (bad files, bad options, no convergence).

    Attributes
    ----------
    exit_code : int
        Exit status of the command line for this error (1 here; each
        subclass has its own).
    """

    exit_code = 1


class InputError(MbwpipeError, ValueError):
    """Arguments or data that do not make sense (shapes, NaN, names)."""

    exit_code = 2


class FormatError(MbwpipeError):
    """A file that is missing, corrupt, truncated, of another format or a newer version."""

    exit_code = 3


class IdentificationError(MbwpipeError):
    """An identification that did not converge or could not be posed."""

    exit_code = 4
