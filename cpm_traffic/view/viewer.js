// The replay page's script (inlined by cpm_traffic/view/html.py). It decodes the run's packed
// arrays, draws one frame on a canvas (lanes, junctions, traffic lights, background vehicles,
// cars as their true boxes, each car's newest trajectory as its Hermite curve) and keeps its
// state in window.viewer, which the browser tests read back.
"use strict";
(async function () {
  const D = JSON.parse(document.getElementById("run-data").textContent);
  const MODE_COLORS = { stop: "#d62728", direct: "#9467bd", speed_curvature: "#ff7f0e",
    path_tracking: "#8c564b", trajectory: "#1f77b4" };
  const EVENT_COLORS = { collision: "#d62728", background_collision: "#d62728", deactivation: "#ff7f0e",
    limit_violation: "#bcbd22", rejected: "#9467bd", resumed: "#2ca02c" };
  const SIGNAL_COLORS = { r: "#e00", R: "#e00", y: "#eb0", Y: "#eb0", g: "#0a0", G: "#0c0",
    u: "#e80", o: "#888", O: "#888", s: "#a0a" };

  async function inflate(b64) {
    const raw = await (await fetch("data:application/octet-stream;base64," + b64)).arrayBuffer();
    const stream = new Blob([raw]).stream().pipeThrough(new DecompressionStream("gzip"));
    return await new Response(stream).arrayBuffer();
  }
  // car-major uint16 deltas -> Float32 values (n series of F frames)
  function undelta(buf, n, F, scale, offset, signed) {
    const d = new Uint16Array(buf), out = new Float32Array(n * F);
    for (let c = 0; c < n; c++) {
      let acc = 0;
      for (let f = 0; f < F; f++) {
        const k = c * F + f;
        acc = (acc + d[k]) & 0xffff;
        out[k] = offset + scale * (signed && acc > 32767 ? acc - 65536 : acc);
      }
    }
    return out;
  }

  const F = D.frames, N = D.cars, q = D.q, ox = D.origin[0], oy = D.origin[1];
  const T = Float64Array.from(D.t);
  const [bx, by, byaw, bmode, bspeed, berr] = await Promise.all(
    [D.x, D.y, D.yaw, D.mode, D.speed, D.err].map(inflate));
  const X = undelta(bx, N, F, q, ox, false), Y = undelta(by, N, F, q, oy, false);
  const YAW = undelta(byaw, N, F, 1e-4, 0, true);
  const MODE = new Uint8Array(bmode), SPEED = new Int16Array(bspeed), ERR = new Uint16Array(berr);
  // trajectories: per car, its messages in send order
  let MSG_T = new Int32Array(0), MSG_CAR = new Uint16Array(0), MSG_START = new Uint32Array(1);
  let PT_T = new Int32Array(0), PT_X = new Uint16Array(0), PT_Y = new Uint16Array(0), PT_V = new Int16Array(0);
  if (D.msgs) {
    const b = await Promise.all([D.msg_t, D.msg_car, D.msg_start, D.pt_t, D.pt_x, D.pt_y, D.pt_v].map(inflate));
    MSG_T = new Int32Array(b[0]); MSG_CAR = new Uint16Array(b[1]); MSG_START = new Uint32Array(b[2]);
    PT_T = new Int32Array(b[3]); PT_X = new Uint16Array(b[4]); PT_Y = new Uint16Array(b[5]); PT_V = new Int16Array(b[6]);
  }
  const carMsgs = Array.from({ length: N }, () => []);
  for (let m = 0; m < MSG_T.length; m++) carMsgs[MSG_CAR[m]].push(m);
  let BG = null;
  if (D.bg) {
    const b = await Promise.all([D.bg_x, D.bg_y, D.bg_yaw, D.bg_mode].map(inflate));
    BG = { n: D.bg, x: undelta(b[0], D.bg, F, q, ox, false), y: undelta(b[1], D.bg, F, q, oy, false),
      yaw: undelta(b[2], D.bg, F, 1e-4, 0, true), on: new Uint8Array(b[3]) };
  }
  const lanes = (D.layout.lanes || []), junctions = (D.layout.junctions || []);
  const lights = (D.layout.traffic_lights || []);
  const signalsByTls = {};
  for (const [t, tls, state] of D.signals) (signalsByTls[tls] = signalsByTls[tls] || []).push([t, state]);

  // ---------------------------------------------------------------- state
  const V = window.viewer = {
    ready: false, time: T[0], playing: false, rate: 1, selected: -1, follow: false,
    frames: F, cars: N, ids: D.ids, t: T, events: D.events, drawn: [], errors: [],
    view: { cx: 0, cy: 0, scale: 100 },
  };
  window.addEventListener("error", (e) => V.errors.push(String(e.message)));

  function frameIndex(t) { // newest frame at or before t
    let lo = 0, hi = F - 1;
    if (t <= T[0]) return 0;
    if (t >= T[F - 1]) return F - 1;
    while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (T[mid] <= t + 1e-9) lo = mid; else hi = mid - 1; }
    return lo;
  }
  function poseAt(series, n, c, t, fi) { // linear between frames; yaw the short way round
    const f = fi === undefined ? frameIndex(t) : fi, g = Math.min(f + 1, F - 1);
    const a = f === g ? 0 : Math.max(0, Math.min(1, (t - T[f]) / (T[g] - T[f])));
    const i = c * F + f, j = c * F + g;
    let dy = series.yaw[j] - series.yaw[i];
    dy = Math.atan2(Math.sin(dy), Math.cos(dy));
    return { x: series.x[i] + a * (series.x[j] - series.x[i]), y: series.y[i] + a * (series.y[j] - series.y[i]),
      yaw: series.yaw[i] + a * dy, f: f, g: a > 0 ? g : f };
  }
  const CARS = { x: X, y: Y, yaw: YAW };
  V.poseAt = (c, t) => poseAt(CARS, N, c, t);
  V.modeAt = (c, t, fi) => { const m = MODE[c * F + (fi === undefined ? frameIndex(t) : fi)]; return m === 255 ? null : D.modes[m]; };
  V.latestMessage = (c, t) => { // index of the newest message sent at or before t
    const ms = carMsgs[c], tm = Math.round(t * 1000);
    let lo = 0, hi = ms.length - 1, best = -1;
    while (lo <= hi) { const mid = (lo + hi) >> 1; if (MSG_T[ms[mid]] <= tm) { best = ms[mid]; lo = mid + 1; } else hi = mid - 1; }
    return best;
  };

  // ---------------------------------------------------------------- drawing
  const map = document.getElementById("map"), ctx = map.getContext("2d");
  function resize() {
    const r = map.getBoundingClientRect(), dpr = window.devicePixelRatio || 1;
    map.width = Math.max(1, Math.round(r.width * dpr)); map.height = Math.max(1, Math.round(r.height * dpr));
    const tl = document.getElementById("timeline"); tl.width = tl.getBoundingClientRect().width * dpr;
    tl.height = 34 * dpr; drawTimeline(); draw();
  }
  function fit() {
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    const grow = (x, y) => { x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y); };
    for (const l of lanes) for (const p of l.shape) grow(p[0], p[1]);
    if (!isFinite(x0)) for (let c = 0; c < N; c++) grow(X[c * F], Y[c * F]);
    if (!isFinite(x0)) { x0 = y0 = 0; x1 = y1 = 1; }
    const r = map.getBoundingClientRect();
    V.view.cx = (x0 + x1) / 2; V.view.cy = (y0 + y1) / 2;
    V.view.scale = 0.92 * Math.min(r.width / Math.max(x1 - x0, 0.1), r.height / Math.max(y1 - y0, 0.1));
  }
  // world (m) -> CSS pixels, y up
  function toScreen(x, y) {
    const r = map.getBoundingClientRect(), s = V.view.scale;
    return [r.width / 2 + (x - V.view.cx) * s, r.height / 2 - (y - V.view.cy) * s];
  }
  function toWorld(px, py) {
    const r = map.getBoundingClientRect(), s = V.view.scale;
    return [V.view.cx + (px - r.width / 2) / s, V.view.cy - (py - r.height / 2) / s];
  }
  V.toScreen = toScreen;

  function signalState(tls, t) {
    const ch = signalsByTls[tls]; if (!ch) return null;
    let s = null; for (const [ts, st] of ch) { if (ts <= t + 1e-9) s = st; else break; }
    return s;
  }
  function hermitePath(m, t) { // points of message m from time t on, Hermite-sampled
    const a = MSG_START[m], b = MSG_START[m + 1], pts = [];
    const tm = t * 1000;
    for (let k = a; k < b - 1; k++) {
      const t0 = PT_T[k], t1 = PT_T[k + 1]; if (t1 <= tm || t1 <= t0) continue;
      const dt = (t1 - t0) / 1000;
      const p0x = ox + q * PT_X[k], p0y = oy + q * PT_Y[k], p1x = ox + q * PT_X[k + 1], p1y = oy + q * PT_Y[k + 1];
      const v0x = PT_V[2 * k] / 1000, v0y = PT_V[2 * k + 1] / 1000, v1x = PT_V[2 * k + 2] / 1000, v1y = PT_V[2 * k + 3] / 1000;
      const s0 = Math.max(0, (tm - t0) / (t1 - t0));
      for (let i = 0; i <= 8; i++) {
        const u = s0 + (1 - s0) * i / 8, u2 = u * u, u3 = u2 * u;
        const h00 = 2 * u3 - 3 * u2 + 1, h10 = (u3 - 2 * u2 + u) * dt, h01 = 3 * u2 - 2 * u3, h11 = (u3 - u2) * dt;
        pts.push([h00 * p0x + h10 * v0x + h01 * p1x + h11 * v1x, h00 * p0y + h10 * v0y + h01 * p1y + h11 * v1y]);
      }
    }
    return pts;
  }
  V.hermitePath = hermitePath;
  V.signalState = signalState;

  function box(x, y, yaw, L, W) {
    const c = Math.cos(yaw), s = Math.sin(yaw), out = [];
    for (const [a, b] of [[L / 2, W / 2], [-L / 2, W / 2], [-L / 2, -W / 2], [L / 2, -W / 2]])
      out.push(toScreen(x + a * c - b * s, y + a * s + b * c));
    return out;
  }
  function poly(pts) { ctx.beginPath(); pts.forEach((p, i) => i ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1])); }

  function lanePath(filter) { // all lanes passing filter as one path
    const path = new Path2D();
    for (const l of lanes) {
      if (!filter(l)) continue;
      l.shape.forEach((p, i) => { const [x, y] = toScreen(p[0], p[1]); if (i) path.lineTo(x, y); else path.moveTo(x, y); });
    }
    return path;
  }
  function addPoly(path, pts) { pts.forEach((p, i) => i ? path.lineTo(p[0], p[1]) : path.moveTo(p[0], p[1])); path.closePath(); }

  // the network drawn once per view (pan, zoom, size) into an offscreen canvas
  let layer = null, layerKey = "";
  function networkLayer(dpr) {
    const key = [V.view.cx, V.view.cy, V.view.scale, map.width, map.height].join();
    if (layer && key === layerKey) return layer;
    layer = layer || document.createElement("canvas");
    layer.width = map.width; layer.height = map.height; layerKey = key;
    const g = layer.getContext("2d"), s = V.view.scale;
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.fillStyle = "#eceff3";
    const jp = new Path2D();
    for (const j of junctions) addPoly(jp, j.map((p) => toScreen(p[0], p[1])));
    g.fill(jp);
    g.lineCap = "round"; g.lineJoin = "round";
    g.lineWidth = Math.max(1, (lanes.length ? (lanes[0].w || 0.15) : 0.15) * s);
    g.strokeStyle = "#dde2e8"; g.stroke(lanePath((l) => l.id && l.id[0] === ":"));
    g.strokeStyle = "#cfd5dc"; g.stroke(lanePath((l) => !(l.id && l.id[0] === ":")));
    return layer;
  }

  function draw() {
    const dpr = window.devicePixelRatio || 1, t = V.time, s = V.view.scale, fi = frameIndex(t);
    const r = map.getBoundingClientRect(); // (the layout may have settled since the last resize)
    if (map.width !== Math.round(r.width * dpr) || map.height !== Math.round(r.height * dpr)) {
      map.width = Math.round(r.width * dpr); map.height = Math.round(r.height * dpr);
    }
    if (V.follow && V.selected >= 0) { const p = V.poseAt(V.selected, t); V.view.cx = p.x; V.view.cy = p.y; }
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, map.width, map.height);
    ctx.drawImage(networkLayer(dpr), 0, 0);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.lineCap = "round"; ctx.lineJoin = "round";
    for (const tl of lights) {
      const st = signalState(tl.id, t);
      tl.links.forEach((p, k) => {
        if (!isFinite(p[0])) return;
        const [sx, sy] = toScreen(p[0], p[1]);
        ctx.fillStyle = st ? (SIGNAL_COLORS[st[k]] || "#888") : "#888";
        ctx.beginPath(); ctx.arc(sx, sy, Math.max(2, 0.03 * s), 0, 2 * Math.PI); ctx.fill();
      });
    }
    V.drawnBackground = [];
    if (BG) {
      const bp = new Path2D();
      for (let b = 0; b < BG.n; b++) {
        if (!BG.on[b * F + fi]) continue;
        const p = poseAt(BG, BG.n, b, t, fi);
        V.drawnBackground.push({ index: b, x: p.x, y: p.y, yaw: p.yaw });
        addPoly(bp, box(p.x, p.y, p.yaw, D.car[0], D.car[1]));
      }
      ctx.fillStyle = "#9aa3ad"; ctx.fill(bp);
    }
    const drawn = [], paths = new Path2D(), boxes = {};
    let selPath = null;
    for (let c = 0; c < N; c++) {
      const mode = V.modeAt(c, t, fi); if (mode === null) continue;
      const p = poseAt(CARS, N, c, t, fi);
      drawn.push({ car: c, id: D.ids[c], x: p.x, y: p.y, yaw: p.yaw, mode: mode });
      addPoly(boxes[mode] = boxes[mode] || new Path2D(), box(p.x, p.y, p.yaw, D.car[0], D.car[1]));
      const m = V.latestMessage(c, t);
      if (m < 0) continue;
      const path = hermitePath(m, t).map((q) => toScreen(q[0], q[1]));
      if (path.length < 2) continue;
      const target = c === V.selected ? (selPath = new Path2D()) : paths;
      path.forEach((q, i) => i ? target.lineTo(q[0], q[1]) : target.moveTo(q[0], q[1]));
    }
    ctx.lineWidth = N > 100 ? 1 : 1.5;  // (opaque thin lines: software rendering strokes them fastest)
    ctx.strokeStyle = "#7fa9cf"; ctx.stroke(paths);
    if (selPath) { ctx.lineWidth = 2; ctx.strokeStyle = "#e67800"; ctx.stroke(selPath); }
    for (const mode in boxes) { ctx.fillStyle = MODE_COLORS[mode] || "#555"; ctx.fill(boxes[mode]); }
    ctx.font = "11px system-ui, sans-serif"; ctx.textAlign = "center"; ctx.fillStyle = "#000";
    const labels = s * D.car[0] > 14 || N <= 60;
    for (const d of drawn) {
      if (d.car === V.selected) {
        ctx.strokeStyle = "#000"; ctx.lineWidth = 2; poly(box(d.x, d.y, d.yaw, D.car[0], D.car[1])); ctx.closePath(); ctx.stroke();
      }
      if (labels) { const [sx, sy] = toScreen(d.x, d.y); ctx.fillText(String(d.id), sx, sy - Math.max(8, 0.09 * s)); }
    }
    V.drawn = drawn;
    document.getElementById("clock").textContent = `t = ${t.toFixed(2)} s / ${T[F - 1].toFixed(1)} s`;
    document.getElementById("scrub").value = String(T[F - 1] > T[0] ? 1000 * (t - T[0]) / (T[F - 1] - T[0]) : 0);
    drawCursor(); drawPanel(fi);
  }

  // ---------------------------------------------------------------- side panel
  function plotSeries(canvas, values, scale, fi, fmt) {
    const g = canvas.getContext("2d"), w = canvas.width, h = canvas.height;
    g.clearRect(0, 0, w, h); g.fillStyle = "#fff"; g.fillRect(0, 0, w, h);
    if (V.selected < 0) return;
    const c = V.selected; let mx = 1e-9;
    for (let f = 0; f < F; f++) { const v = values(c, f); if (v !== null) mx = Math.max(mx, v); }
    g.strokeStyle = "#1f77b4"; g.beginPath(); let pen = false;
    const step = Math.max(1, Math.floor(F / w));
    for (let f = 0; f < F; f += step) {
      const v = values(c, f); if (v === null) { pen = false; continue; }
      const x = w * f / Math.max(1, F - 1), y = h - 4 - (h - 14) * v / mx;
      if (pen) g.lineTo(x, y); else g.moveTo(x, y); pen = true;
    }
    g.stroke();
    g.strokeStyle = "#d62728"; g.beginPath(); const cx = w * fi / Math.max(1, F - 1); g.moveTo(cx, 0); g.lineTo(cx, h); g.stroke();
    g.fillStyle = "#333"; g.font = "10px system-ui"; g.fillText("max " + fmt(mx), 4, 10);
    const now = values(c, fi); g.fillText("now " + (now === null ? "-" : fmt(now)), w - 70, 10);
  }
  const speedOf = (c, f) => MODE[c * F + f] === 255 ? null : SPEED[c * F + f] / 1000;
  const errOf = (c, f) => ERR[c * F + f] === 65535 ? null : ERR[c * F + f] / 1e4;
  function drawPanel(fi) {
    const c = V.selected;
    document.getElementById("sel-title").textContent = c < 0 ? "click a car" :
      `car ${D.ids[c]}: ${V.modeAt(c, V.time) || "absent"}`;
    plotSeries(document.getElementById("speed-plot"), speedOf, 1, fi, (v) => v.toFixed(3));
    plotSeries(document.getElementById("err-plot"), errOf, 1, fi, (v) => (v * 100).toFixed(1) + " cm");
    const pre = document.getElementById("command");
    if (c < 0) { pre.textContent = ""; return; }
    const m = V.latestMessage(c, V.time);
    if (m < 0) { pre.textContent = "none sent yet"; return; }
    const a = MSG_START[m], b = MSG_START[m + 1], lines = [`sent at ${(MSG_T[m] / 1000).toFixed(2)} s, ${b - a} points`, "t (s)     x      y      vx     vy"];
    for (let k = a; k < b; k++)
      lines.push([(PT_T[k] / 1000).toFixed(2), (ox + q * PT_X[k]).toFixed(3), (oy + q * PT_Y[k]).toFixed(3),
        (PT_V[2 * k] / 1000).toFixed(3), (PT_V[2 * k + 1] / 1000).toFixed(3)].join("  "));
    pre.textContent = lines.join("\n");
  }
  document.getElementById("legend").innerHTML = D.modes.map((m) =>
    `<span><i style="background:${MODE_COLORS[m] || "#555"}"></i>${m}</span>`).join("");

  // ---------------------------------------------------------------- timeline
  const tl = document.getElementById("timeline"), tg = tl.getContext("2d");
  const tX = (t) => (T[F - 1] > T[0] ? (t - T[0]) / (T[F - 1] - T[0]) : 0) * tl.getBoundingClientRect().width;
  V.timelineX = tX;
  let timelineImage = null;
  function drawTimeline() {
    const dpr = window.devicePixelRatio || 1;
    tg.setTransform(dpr, 0, 0, dpr, 0, 0); tg.clearRect(0, 0, tl.width, tl.height);
    for (const e of D.events) {
      tg.fillStyle = EVENT_COLORS[e.kind] || "#555";
      tg.fillRect(tX(e.t) - 1.5, 6, 3, 22);
    }
    timelineImage = tg.getImageData(0, 0, tl.width, tl.height);
  }
  function drawCursor() {
    if (timelineImage) tg.putImageData(timelineImage, 0, 0);
    const dpr = window.devicePixelRatio || 1;
    tg.setTransform(dpr, 0, 0, dpr, 0, 0);
    tg.fillStyle = "#000"; tg.fillRect(tX(V.time) - 0.5, 0, 1, 34);
  }
  function nearestEvent(px) {
    let best = null, bd = 6;
    for (const e of D.events) { const d = Math.abs(tX(e.t) - px); if (d < bd) { bd = d; best = e; } }
    return best;
  }
  V.jumpToEvent = (e) => { V.time = e.t; if (e.car >= 0) V.selected = e.car; V.playing = false; draw(); };
  tl.addEventListener("click", (ev) => {
    const px = ev.clientX - tl.getBoundingClientRect().left, e = nearestEvent(px);
    if (e) V.jumpToEvent(e);
    else { V.time = T[0] + (T[F - 1] - T[0]) * px / tl.getBoundingClientRect().width; draw(); }
  });
  tl.addEventListener("mousemove", (ev) => {
    const e = nearestEvent(ev.clientX - tl.getBoundingClientRect().left);
    tl.title = e ? `${e.t.toFixed(2)} s  car ${e.vehicle_id}  ${e.kind}: ${e.detail}` : "";
  });

  // ---------------------------------------------------------------- controls
  V.setTime = (t) => { V.time = Math.max(T[0], Math.min(T[F - 1], t)); draw(); };
  V.select = (c) => { V.selected = c; draw(); };
  const playBtn = document.getElementById("play");
  playBtn.addEventListener("click", () => { V.playing = !V.playing; if (V.time >= T[F - 1]) V.time = T[0]; last = null; });
  document.getElementById("rate").addEventListener("change", (e) => { V.rate = parseFloat(e.target.value); });
  document.getElementById("follow").addEventListener("change", (e) => { V.follow = e.target.checked; draw(); });
  document.getElementById("scrub").addEventListener("input", (e) => {
    V.time = T[0] + (T[F - 1] - T[0]) * parseFloat(e.target.value) / 1000; draw();
  });
  let drag = null;
  map.addEventListener("mousedown", (e) => { drag = { x: e.clientX, y: e.clientY, cx: V.view.cx, cy: V.view.cy, moved: false }; });
  window.addEventListener("mousemove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    if (Math.abs(dx) + Math.abs(dy) > 3) drag.moved = true;
    if (drag.moved) { V.view.cx = drag.cx - dx / V.view.scale; V.view.cy = drag.cy + dy / V.view.scale; draw(); }
  });
  window.addEventListener("mouseup", (e) => {
    if (drag && !drag.moved) { // a click: select the nearest car within a car length
      const r = map.getBoundingClientRect(), [wx, wy] = toWorld(e.clientX - r.left, e.clientY - r.top);
      let best = -1, bd = Math.max(D.car[0], 12 / V.view.scale);
      for (const d of V.drawn) { const dd = Math.hypot(d.x - wx, d.y - wy); if (dd < bd) { bd = dd; best = d.car; } }
      V.selected = best; draw();
    }
    drag = null;
  });
  map.addEventListener("wheel", (e) => {
    e.preventDefault();
    const r = map.getBoundingClientRect(), px = e.clientX - r.left, py = e.clientY - r.top;
    const [wx, wy] = toWorld(px, py), k = Math.exp(-e.deltaY * 0.0015);
    V.view.scale *= k;
    const [nx, ny] = toWorld(px, py); V.view.cx += wx - nx; V.view.cy += wy - ny; draw();
  }, { passive: false });
  window.addEventListener("keydown", (e) => { if (e.key === " ") { playBtn.click(); e.preventDefault(); } });

  let last = null;
  function tick(now) {
    if (!V.ready) { resize(); fit(); draw(); V.ready = true; } // the first frame: the layout has settled
    if (V.playing) {
      if (last !== null) V.time += V.rate * (now - last) / 1000;
      if (V.time >= T[F - 1]) { V.time = T[F - 1]; V.playing = false; }
      draw();
    }
    playBtn.innerHTML = V.playing ? "&#10074;&#10074;" : "&#9654;";
    last = V.playing ? now : null;
    requestAnimationFrame(tick);
  }
  window.addEventListener("resize", resize);
  if (D.follow >= 0) { V.selected = D.follow; V.follow = true; document.getElementById("follow").checked = true; }
  resize(); fit(); draw();
  requestAnimationFrame(tick);
})().catch((e) => { (window.viewer = window.viewer || {}).failed = String(e); console.error(e); });
