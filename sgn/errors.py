"""The error type for mistakes a user can fix.

Everything below the command line (the engine, the data commands) raises it; ``sgn.cli``
prints it as one line, ``sgn <command>: error: <what>``, without a traceback. It lives here,
not in ``sgn.cli``, so that no library layer imports the command line.
"""

from __future__ import annotations


class SGNUserError(Exception):
    """An error caused by the user's input (a path, a config key, a file); printed as one
    line, no traceback."""
