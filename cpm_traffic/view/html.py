"""The replay page: one self-contained HTML file (the script inlined, the data binary-packed).

Arrays are quantized (positions to a grid of at most 0.5 mm on the network's
extent, yaw to 1e-4 rad, speeds to mm/s), the per-car series delta-coded
along time, gzip-compressed and base64-encoded; the page inflates them with
the browser's own DecompressionStream, so it needs no server, no network and
no library.
"""

from __future__ import annotations

import base64
import gzip
import json
from importlib import resources
from pathlib import Path

import numpy as np

from cpm_traffic.view.frames import Frames

__all__ = ["pack", "write_html"]

_U16 = 65535


def _blob(a: np.ndarray) -> str:
    return base64.b64encode(gzip.compress(np.ascontiguousarray(a).tobytes(), compresslevel=6, mtime=0)).decode()


def _filled(a: np.ndarray) -> np.ndarray:
    """``a`` (F, N) with each car's gaps filled by its previous value (its first value before it
    appears): constant runs delta-code to zeros."""
    a = a.copy()
    ok = np.isfinite(a)
    idx = np.where(ok, np.arange(a.shape[0])[:, None], 0)
    np.maximum.accumulate(idx, axis=0, out=idx)
    a = a[idx, np.arange(a.shape[1])]
    first = np.where(ok.any(axis=0), ok.argmax(axis=0), 0)
    lead = np.arange(a.shape[0])[:, None] < first[None, :]
    a = np.where(lead, a[first, np.arange(a.shape[1])][None, :], a)
    return np.nan_to_num(a)


def _delta_u16(q: np.ndarray) -> np.ndarray:
    """Car-major (N, F) uint16 deltas along time (wrapping), from (F, N) uint16 codes."""
    q = q.T.astype(np.int64)
    d = np.diff(q, axis=1, prepend=0) % 65536
    return d.astype("<u2")


def pack(fr: Frames) -> dict:
    """The page's data: small things as JSON, arrays as base64 gzip blobs."""
    pts = [np.asarray(l["shape"], float) for l in fr.layout.get("lanes", []) if l.get("shape")]
    allx = [fr.x[np.isfinite(fr.x)], *(p[:, 0] for p in pts)]
    ally = [fr.y[np.isfinite(fr.y)], *(p[:, 1] for p in pts)]
    if fr.bg_x is not None:
        allx.append(fr.bg_x[np.isfinite(fr.bg_x)])
        ally.append(fr.bg_y[np.isfinite(fr.bg_y)])
    allx = np.concatenate(allx) if allx else np.zeros(1)
    ally = np.concatenate(ally) if ally else np.zeros(1)
    ox, oy = float(allx.min()) - 1.0, float(ally.min()) - 1.0
    extent = max(float(allx.max()) - ox, float(ally.max()) - oy) + 1.0
    q = max(extent / 60000.0, 1e-4)  # m per position code

    def pos_code(v, o):
        return np.clip(np.rint((v - o) / q), 0, _U16).astype(np.uint16)

    def yaw_code(v):
        wrapped = (v + np.pi) % (2 * np.pi) - np.pi
        return (np.rint(wrapped * 1e4).astype(np.int64) % 65536).astype(np.uint16)

    F, N = fr.x.shape
    mode = np.where(fr.mode < 0, 255, fr.mode).astype(np.uint8).T
    err = np.where(np.isfinite(fr.error), np.clip(np.rint(fr.error * 1e4), 0, _U16 - 1), _U16).astype("<u2").T
    data = {
        "title": fr.title, "frames": F, "cars": N, "t": fr.t.round(4).tolist(),
        "ids": fr.car_ids.tolist(), "modes": list(fr.mode_names), "origin": [ox, oy], "q": q,
        "car": [fr.car_length, fr.car_width],
        "x": _blob(_delta_u16(pos_code(_filled(fr.x), ox))), "y": _blob(_delta_u16(pos_code(_filled(fr.y), oy))),
        "yaw": _blob(_delta_u16(yaw_code(_filled(fr.yaw)))), "mode": _blob(mode),
        "speed": _blob(np.clip(np.rint(np.nan_to_num(fr.speed) * 1000), -32768, 32767).astype("<i2").T),
        "err": _blob(err), "events": fr.events, "signals": fr.signals,
        "layout": fr.layout,
    }
    M = fr.msg_t.size
    data["msgs"] = M
    if M:
        data["msg_t"] = _blob(np.rint(fr.msg_t * 1000).astype("<i4"))  # ms from t0
        data["msg_car"] = _blob(fr.msg_car.astype("<u2"))
        data["msg_start"] = _blob(fr.msg_start.astype("<u4"))
        data["pt_t"] = _blob(np.rint(fr.pt_t * 1000).astype("<i4"))
        data["pt_x"] = _blob(pos_code(fr.pt_pv[:, 0], ox).astype("<u2"))
        data["pt_y"] = _blob(pos_code(fr.pt_pv[:, 1], oy).astype("<u2"))
        data["pt_v"] = _blob(np.clip(np.rint(fr.pt_pv[:, 2:] * 1000), -32768, 32767).astype("<i2"))
    if fr.bg_x is not None:
        B = fr.bg_x.shape[1]
        data["bg"] = B
        data["bg_mode"] = _blob(np.isfinite(fr.bg_x).astype(np.uint8).T)
        data["bg_x"] = _blob(_delta_u16(pos_code(_filled(fr.bg_x), ox)))
        data["bg_y"] = _blob(_delta_u16(pos_code(_filled(fr.bg_y), oy)))
        data["bg_yaw"] = _blob(_delta_u16(yaw_code(_filled(fr.bg_yaw))))
    return data


def write_html(fr: Frames, path, follow: int | None = None) -> Path:
    """Write the replay page for ``fr`` to ``path`` (``follow``: a car index the page starts
    selected and followed); returns the path."""
    path = Path(path)
    script = (resources.files("cpm_traffic.view") / "viewer.js").read_text()
    css = (resources.files("cpm_traffic.view") / "viewer.css").read_text()
    data = pack(fr)
    data["follow"] = -1 if follow is None else int(follow)
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    title = fr.title.replace("&", "&amp;").replace("<", "&lt;")
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>cpm_traffic replay: {title}</title>
<style>{css}</style></head>
<body>
<div id="main"><div id="mapbox"><canvas id="map"></canvas></div>
<div id="side"><h3 id="sel-title">click a car</h3>
<div class="lbl">speed (m/s)</div><canvas id="speed-plot" width="300" height="110"></canvas>
<div class="lbl">tracking error (m)</div><canvas id="err-plot" width="300" height="110"></canvas>
<div class="lbl">last command</div><pre id="command"></pre>
<div class="lbl">modes</div><div id="legend"></div></div></div>
<div id="bar"><button id="play">&#9654;</button>
<select id="rate"><option>0.25</option><option>0.5</option><option selected>1</option><option>2</option><option>4</option><option>8</option><option>16</option></select>
<label><input type="checkbox" id="follow"> follow</label>
<span id="clock"></span><input type="range" id="scrub" min="0" max="1000" value="0" step="any">
</div>
<canvas id="timeline" height="34"></canvas>
<script id="run-data" type="application/json">{payload}</script>
<script>{script}</script>
</body></html>
"""
    path.write_text(page)
    return path
