"""Writing into the network cache (the ``workdir``): a cached file appears whole or not at all.

Many processes may build the same cached file at once (a sweep's workers all starting on a
grid nobody has generated yet). Each one builds into a temporary file of its own beside the
target (a name no other process uses, on the same filesystem) and renames it into place
with ``os.replace``, which is atomic: a reader sees no file or a complete one, and two
builders of the same inputs both succeed, leaving the same bytes (the last rename wins).
"""

from __future__ import annotations

import os
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["building", "write_text"]


def _private_name(path: Path) -> Path:
    """A hidden name beside ``path`` that only this call uses; it ends like ``path`` (``.net.xml``),
    so tools that choose their output format by the file's ending write the same format."""
    return path.with_name(f".{os.getpid()}-{secrets.token_hex(6)}.{path.name}")


@contextmanager
def building(path: str | Path) -> Iterator[Path]:
    """Yield a private temporary path to write ``path``'s content to; when the block ends without
    an exception it is renamed to ``path`` (atomically), otherwise removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _private_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: str | Path, text: str) -> None:
    """``path`` holding ``text``, written through :func:`building`."""
    with building(path) as tmp:
        tmp.write_text(text)
