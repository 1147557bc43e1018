"""Reading SUMO XML inputs as SUMO does: plain or gzip-compressed, whatever the file is called.

SUMO decompresses gzip input by its content, so ``.net.xml.gz`` nets (and gzipped
route or additional files) are ordinary inputs; our own checks read them the same way
and name what is wrong with a file in one line (:class:`NetworkFileError`).
"""

from __future__ import annotations

import gzip
import io
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

from cpm_traffic.network.errors import NetworkFileError

__all__ = ["is_gzip", "read_bytes", "parse_xml", "check_net", "net_stem"]

_GZIP_MAGIC = b"\x1f\x8b"


def is_gzip(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(2) == _GZIP_MAGIC


def read_bytes(path: Path, what: str = "file") -> bytes:
    """The file's XML bytes, decompressed if it is gzip."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise NetworkFileError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if data[:2] == _GZIP_MAGIC:
        try:
            return gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as exc:
            raise NetworkFileError(f"{what} {path} is a damaged gzip file: {exc}") from None
    return data


def parse_xml(path: Path, what: str = "file") -> ET.ElementTree:
    """The parsed XML of ``path`` (plain or gzip); NetworkFileError naming the file if it is not XML."""
    data = read_bytes(path, what)
    try:
        return ET.parse(io.BytesIO(data))
    except ET.ParseError as exc:
        raise NetworkFileError(f"{what} {path} is not valid XML: {exc}") from None


def check_net(net: Path) -> ET.Element:
    """The root of a SUMO network file, checked to be one (a ``<net>`` with at least one lane)."""
    root = parse_xml(net, "network").getroot()
    if root.tag != "net":
        raise NetworkFileError(f"{net} is not a SUMO network: root element is <{root.tag}>, expected <net>")
    drivable = [e for e in root.iter("edge") if e.get("function") not in ("internal", "walkingarea", "crossing")
                and e.find("lane") is not None]
    if not drivable:
        raise NetworkFileError(f"{net} has no drivable edges")
    return root


def net_stem(path: Path) -> str:
    """``cologne1`` for ``cologne1.net.xml``, ``cologne1.net.xml.gz`` or ``cologne1.xml``."""
    return Path(path).name.removesuffix(".gz").removesuffix(".xml").removesuffix(".net")
