"""One error type for bad user input: the command line prints its one-line message, no traceback."""


class P3POError(ValueError):
    """Bad input or a missing prerequisite; the message is one line that says what to do."""


def parse_flags(config_cls, argv):
    """draccus.parse, but a bad flag is a one-line P3POError instead of argparse's usage dump."""
    import contextlib
    import io

    import draccus

    if argv and any(a in ("-h", "--help") for a in argv):
        return draccus.parse(config_cls, args=argv)  # --help prints the full usage, as LeRobot's
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return draccus.parse(config_cls, args=argv)
    except SystemExit as e:
        lines = [ln for ln in err.getvalue().strip().splitlines() if ln.strip()]
        msg = lines[-1].split("error: ", 1)[-1] if lines else f"bad flags (exit {e.code})"
        raise P3POError(f"{msg} (see --help for the flags)") from None
    except draccus.utils.DraccusException as e:  # bad value types, unknown choices
        raise P3POError(f"{str(e).strip().splitlines()[-1]} (see --help for the flags)") from None
