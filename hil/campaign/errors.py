"""The campaign's user-facing error."""


class MatrixError(ValueError):
    """A matrix file is invalid; the message names the file and the key."""
