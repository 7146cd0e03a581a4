"""Errors the command line turns into a one-line message and exit code 2."""


class UsageError(ValueError):
    """A value given by the user is invalid; the message names it."""
