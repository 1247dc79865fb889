"""The one exception type the CLI reports as a single line with exit status 2."""

EXIT_USAGE = 2


class UserError(Exception):
    """A problem with the user's input: reported as one ``warpgs: error:`` line, exit status 2."""
