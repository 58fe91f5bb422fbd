"""One error type for bad user input: the command line prints its one-line message, no traceback."""


class P3POError(ValueError):
    """Bad input or a missing prerequisite; the message is one line that says what to do."""
