"""The one exception type that reaches users as a one-line message."""


class ClutterShapeError(Exception):
    """Bad input or an impossible request: the CLI prints ``str(error)`` on one line
    and exits with status 2, without a traceback.

    Raise it at the boundary (files, options, library entries) with a message that
    names the offending file or value, so a user can fix the input without reading code.
    """
