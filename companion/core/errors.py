"""The one exception type a user can cause (bad YAML, policy file, argument, MAVLink input).

The command line turns it into a one-line message and exit code 2, never a traceback.
"""


class UserError(Exception):
    """An error in something the user supplied; the message names the file/field and what was expected."""

    exit_code = 2
