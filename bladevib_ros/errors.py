"""The one exception family for bad input.

Anything a user can cause (a corrupt bag, a missing file, a malformed YAML)
raises a subclass of :class:`InputError` with a one-line message; the CLI
prints it and exits 2, nodes log it and report it on /diagnostics.
"""


class InputError(ValueError):
    """Bad input that the user can fix; the message is one line."""
