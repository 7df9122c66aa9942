"""The campaign's user-facing error."""

from hil.errors import UsageError


class MatrixError(UsageError, ValueError):
    """A matrix file is invalid; the message names the file and the key."""
