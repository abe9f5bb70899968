"""User-facing errors: one line (what, where, how to fix), exit code 2, no traceback."""


class UserError(Exception):
    """Bad input the user can fix. The CLI prints ``error: <message>`` and exits with code 2."""

    exit_code = 2
