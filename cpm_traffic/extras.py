"""The optional parts of the package (pyproject's extras) and the one-line error when one is missing.

The simulated fleet, the env, reports and sweeps run on the core dependencies. Cyclone DDS
(real or DDS-simulated cars), RLlib training, tables and videos, and sweeps are extras a user
installs only when wanted; an entry point that needs one calls :func:`require` (or, in a
script outside the CLI's error boundary, :func:`require_or_exit`) before importing it, so a
missing extra is one line naming the extra and its install command, exit status 2, instead of
an ``ImportError`` traceback from deep inside the code.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

#: extra name -> the modules of it that the code imports. The ``view`` and ``sweep`` extras are
#: checked where they are used (:mod:`cpm_traffic.view.tables`, :mod:`cpm_traffic.view.video`,
#: :mod:`cpm_traffic.sweep`), with messages of the same form.
EXTRAS: dict[str, tuple[str, ...]] = {
    "dds": ("cyclonedds",),
    "train": ("ray.rllib", "torch"),
}


class MissingExtra(RuntimeError):
    """A module of an extra does not import; the message names the extra and how to install it."""


def install_hint(extra: str) -> str:
    return f"pip install 'cpm_traffic[{extra}]'"


def missing(extra: str, modules: tuple[str, ...] | None = None) -> list[str]:
    """The modules of ``extra`` (or just ``modules`` of it) that do not import here.

    Each is imported (the caller imports it next anyway, and an installed but broken package,
    e.g. one missing its shared library, counts as missing); once one is missing, the rest
    are only looked up, so naming the missing ones does not wait for a large import.
    """
    absent = []
    for name in modules or EXTRAS[extra]:
        try:
            if importlib.util.find_spec(name.partition(".")[0]) is None:
                raise ModuleNotFoundError(name)
            if not absent:
                importlib.import_module(name)
        except ImportError:
            absent.append(name)
    return absent


def require(extra: str, purpose: str, modules: tuple[str, ...] | None = None) -> None:
    """Raise :class:`MissingExtra` unless the modules of ``extra`` import; ``purpose`` says what needs them."""
    absent = missing(extra, modules)
    if absent:
        raise MissingExtra(f"{purpose} needs {', '.join(absent)} (the '{extra}' extra): {install_hint(extra)}")


def require_or_exit(extra: str, purpose: str, prog: str, modules: tuple[str, ...] | None = None) -> None:
    """:func:`require` for scripts: print the one line to stderr as ``prog: ...`` and exit 2."""
    try:
        require(extra, purpose, modules)
    except MissingExtra as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
