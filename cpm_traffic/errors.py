"""Exceptions the command line turns into exit statuses (see :mod:`cpm_traffic.cli`).

Kept apart from the CLI module: ``python -m cpm_traffic.cli`` runs that module as ``__main__``,
so a class defined there would be a different class from the one the subcommands import.
"""


class InputError(ValueError):
    """A command-line option that cannot be used; the message names it (exit status 2)."""
