"""Errors raised for bad user input (scenario files, run logs, estimate files)."""


class FgnavInputError(ValueError):
    """Bad input: the message names the file, the field and the offending value."""
