"""Built lane geometry kept on disk between runs of the same network.

A :class:`~cpm_traffic.planning.geometry.LaneGeometry` builds the smoothed line of a lane in each
context (lanes before and after it) the first time a car drives it there. A build is a function
of the network's lanes and the smoothing parameters alone, and costs ~0.3 ms: on the lab map the
first simulated minute builds ~450 contexts beyond the ~560 of the lane speed limits (a fifth of
that minute's loop, and two thirds of the start-up), on the 20x20 netgenerate grid 1000 cars
build ~8,600 in 20 simulated seconds (a sixth of the loop). Every run of a sweep or a benchmark
on the same network built the same entries again. So a run starts from the entries that earlier
runs on the same network built, and leaves the ones it added for the next run.

- The file's name is a hash of everything a build depends on: the lanes (shapes, lengths,
  successors), the smoothing parameters, the source of the geometry and of the compiled
  interpolation it uses, and the numpy, scipy and numba versions. Anything else is another file.
- A build gives the same bits whenever it is done (``LaneGeometry._build_many`` is
  ``_build`` bit for bit), so a run that loads entries computes what it would have built: the
  outputs are the same bytes with and without the file (``tests/planning/test_geometry_cache.py``
  checks it on the lab map). Entry ids differ (they number entries in the order they were made)
  and only index the sample arrays.
- Written with ``os.replace`` from a private file (:func:`cpm_traffic.network.cache.building`):
  readers see a whole file or none. Two runs that save at once both write a superset of what
  they loaded; the last rename wins.
- ``CPM_TRAFFIC_GEOMETRY_CACHE``: a directory to keep the files in, or ``off`` (also ``0``) for
  none. Default: ``$XDG_CACHE_HOME/cpm_traffic/geometry`` or ``~/.cache/cpm_traffic/geometry``.
  Files above ``MAX_BYTES`` are not written (very large nets keep building as they drive).
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path

import numpy as np

from cpm_traffic.network.cache import building

__all__ = ["cache_file", "load", "save"]

ENV = "CPM_TRAFFIC_GEOMETRY_CACHE"
MAX_BYTES = 256 * 2**20  #: a snapshot larger than this is not written
FORMAT = 1  #: the layout of the pickled snapshot (part of the file's name)


def _directory() -> Path | None:
    value = os.environ.get(ENV, "")
    if value.lower() in ("off", "0", "no", "false"):
        return None
    if value:
        return Path(value)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cpm_traffic" / "geometry"


def _code_digest() -> bytes:
    from importlib.metadata import version

    import scipy

    from cpm_traffic.kernels import akima
    from cpm_traffic.planning import geometry

    h = hashlib.sha256()
    for module in (geometry, akima):
        h.update(Path(module.__file__).read_bytes())
    h.update(f"{FORMAT} {np.__version__} {scipy.__version__} {version('numba')}".encode())
    return h.digest()


def cache_file(geometry) -> Path | None:
    """Where ``geometry``'s entries are kept (None: no cache, also for a subclass of LaneGeometry,
    whose builds may differ from the class's own)."""
    from cpm_traffic.planning.geometry import LaneGeometry

    root = _directory()
    if root is None or type(geometry) is not LaneGeometry:
        return None
    h = hashlib.sha256(_code_digest())
    for lane in sorted(geometry.shapes):
        h.update(lane.encode() + b"\0")
        h.update(np.ascontiguousarray(geometry.shapes[lane], dtype=np.float64).tobytes())
    h.update(repr(sorted((str(k), float(v)) for k, v in geometry.lengths.items())).encode())
    h.update(repr(sorted((str(k), [str(n) for n in v]) for k, v in geometry.successors.items())).encode())
    h.update(repr((geometry.sigma, geometry.context, geometry.back, geometry.curvature_limit,
                   geometry.max_deviation)).encode())
    return root / f"{h.hexdigest()[:32]}.pickle"


def _snapshot(geometry) -> dict:
    geometry._arrays()  # (the samples of every entry in the concatenated arrays)
    n, size = len(geometry._counts), geometry._size
    # (views: pickled at once, each into its own bytes)
    return dict(keys=dict(geometry.keys), xy=geometry.xy[:size], heading=geometry.heading[:size],
                kappa=geometry.kappa[:size], stretch=geometry.stretch[:size],
                offsets=list(geometry._offsets), counts=list(geometry._counts), ratio=list(geometry._ratio),
                back=list(geometry._back), h=list(geometry._h), dev=list(geometry._dev),
                required=dict(geometry._required), base=dict(geometry._base), window=dict(geometry._window),
                by_context=dict(geometry._by_context), entries=n)


def load(geometry) -> int:
    """Give a new ``geometry`` (no entries yet) the entries of its cache file; returns how many
    (0: no file, an unreadable one, or a geometry that has entries already)."""
    if geometry.keys or geometry._counts:
        return 0
    path = cache_file(geometry)
    if path is None or not path.is_file():
        return 0
    try:
        with open(path, "rb") as f:
            s = pickle.load(f)
        n = int(s["entries"])
        offsets, counts = s["offsets"], s["counts"]
        if not (len(offsets) == len(counts) == n and all(len(s[k]) == n for k in ("ratio", "back", "h", "dev"))):
            return 0
    except Exception:  # noqa: BLE001 - a damaged or foreign file: build as without it
        return 0
    g = geometry
    views = lambda a: [a[o:o + c] for o, c in zip(offsets, counts)]  # noqa: E731
    g._xy, g._heading, g._kappa, g._stretch = views(s["xy"]), views(s["heading"]), views(s["kappa"]), views(s["stretch"])
    g._offsets, g._counts = list(offsets), list(counts)
    g._ratio, g._back, g._h, g._dev = list(s["ratio"]), list(s["back"]), list(s["h"]), list(s["dev"])
    g._size = int(offsets[-1] + counts[-1]) if n else 0
    g.keys = dict(s["keys"])
    g._required.update(s["required"])
    g._base.update(s["base"])
    g._window.update(s["window"])
    g._by_context.update(s["by_context"])
    g._dirty = True
    g._loaded_entries = n
    return n


def save(geometry) -> bool:
    """Write ``geometry``'s entries to its cache file if it built any since it was loaded; returns
    whether it wrote."""
    if len(geometry._counts) <= getattr(geometry, "_loaded_entries", 0):
        return False
    path = cache_file(geometry)
    if path is None:
        return False
    geometry._arrays()
    size = geometry._size
    if sum(a[:size].nbytes for a in (geometry.xy, geometry.heading, geometry.kappa, geometry.stretch)) > MAX_BYTES:
        return False  # (the samples alone are too large: no snapshot, whose pickle would double the memory)
    s = _snapshot(geometry)
    data = pickle.dumps(s, protocol=pickle.HIGHEST_PROTOCOL)
    if len(data) > MAX_BYTES:
        return False
    try:
        with building(path) as tmp:
            tmp.write_bytes(data)
    except OSError:  # a read-only or full cache directory: the next run builds as this one did
        return False
    geometry._loaded_entries = s["entries"]
    return True
