"""The command lines' argument parser: a usage error is one line on stderr and exit status 2.

argparse's own parser prints the whole usage text and then the error, two lines or more; a user (or a
CI log) needs only what was wrong and where the help is.
"""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

EXIT_USAGE = 2  #: a usage error is bad input (the same status as every other input error)


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are ``PROG: MESSAGE (see PROG --help)``, exit status 2.

    Subparsers made through ``add_subparsers`` are of this class too, so ``PROG`` names the
    subcommand whose arguments were wrong (``cpm-traffic run``)."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.split())  # argparse's messages may span lines
        print(f"{self.prog}: {text} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(EXIT_USAGE)
