// The nodswarm view: draws frames from the monitor (live, pushed as server-sent events)
// or from a finished run (replay, fetched one at a time). Robots are drawn on a canvas;
// a frame that arrives while one is being drawn replaces it. When a live run is over the
// server sends its final frame as an `end` event and closes the stream: the page keeps
// that frame on screen, table included, and does not reconnect. `window.nodswarm` holds
// the frame on screen, for tests and for the curious.
"use strict";

const view = (window.nodswarm = {
  mode: null,
  frame: null, // the frame on screen
  framesDrawn: 0,
  history: [], // {t_s, allocation, alive}
  connected: false,
  ended: false, // live: the server said the run is over
});

const $ = (id) => document.getElementById(id);
const arena = $("arena");
const alloc = $("allocation");

// The opinion's colour: red for z > 0, blue for z < 0, paler near 0 (Fig. 1's style).
function opinionColour(z) {
  if (z === null || z === undefined) return "#9e9e9e";
  const a = Math.min(1, Math.tanh(Math.abs(z)) * 1.2);
  const [r, g, b] = z > 0 ? [198, 40, 40] : [21, 101, 192];
  const mix = (c) => Math.round(255 - (255 - c) * (0.35 + 0.65 * a));
  return `rgb(${mix(r)},${mix(g)},${mix(b)})`;
}

function drawArena(f) {
  const ctx = arena.getContext("2d");
  const W = arena.width, H = arena.height, pad = 20;
  const g = f.arena;
  const sx = (W - 2 * pad) / (2 * g.half_width_m), sy = (H - 2 * pad) / (2 * g.half_height_m);
  const s = Math.min(sx, sy);
  const X = (x) => W / 2 + x * s, Y = (y) => H / 2 - y * s;
  ctx.clearRect(0, 0, W, H);
  ctx.strokeStyle = "#455a64";
  ctx.lineWidth = 2;
  ctx.strokeRect(X(-g.half_width_m), Y(g.half_height_m), 2 * g.half_width_m * s, 2 * g.half_height_m * s);
  const p = g.patches;
  for (const [sign, fill] of [[1, "rgba(198,40,40,0.07)"], [-1, "rgba(21,101,192,0.07)"]]) {
    const a = Math.min(sign * p.inner_x_m, sign * p.outer_x_m);
    ctx.fillStyle = fill;
    ctx.fillRect(X(a), Y(p.half_height_m), (p.outer_x_m - p.inner_x_m) * s, 2 * p.half_height_m * s);
    ctx.strokeRect(X(a), Y(p.half_height_m), (p.outer_x_m - p.inner_x_m) * s, 2 * p.half_height_m * s);
  }
  ctx.fillStyle = "#6d4c41";
  for (const [x, y] of f.trash) ctx.fillRect(X(x) - 1.5, Y(y) - 1.5, 3, 3);
  const r = Math.max(2.5, Math.min(7, 0.04 * s));
  for (const rb of f.robots) {
    const cx = X(rb.x), cy = Y(rb.y);
    ctx.beginPath();
    ctx.arc(cx, cy, r, 0, 2 * Math.PI);
    ctx.fillStyle = rb.alive ? opinionColour(rb.z) : "#bdbdbd";
    ctx.fill();
    if (!rb.alive) {
      ctx.strokeStyle = "#b71c1c";
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.moveTo(cx - r, cy - r); ctx.lineTo(cx + r, cy + r);
      ctx.moveTo(cx + r, cy - r); ctx.lineTo(cx - r, cy + r);
      ctx.stroke();
    }
  }
  ctx.fillStyle = "#263238";
  ctx.font = "14px system-ui";
  ctx.fillText(`patch 2: ${f.patches[1].collected} collected, ${f.patches[1].remaining} left`, pad, H - 6);
  const right = `patch 1: ${f.patches[0].collected} collected, ${f.patches[0].remaining} left`;
  ctx.fillText(right, W - pad - ctx.measureText(right).width, H - 6);
}

function drawAllocation() {
  const ctx = alloc.getContext("2d");
  const W = alloc.width, H = alloc.height, pad = 28;
  ctx.clearRect(0, 0, W, H);
  const h = view.history;
  if (h.length === 0 || !view.frame) return;
  const n = view.frame.robots.length || 1;
  const tMax = Math.max(h[h.length - 1].t_s, 1e-9);
  const X = (t) => pad + (t / tMax) * (W - 2 * pad), Y = (v) => H - pad - (v / n) * (H - 2 * pad);
  ctx.strokeStyle = "#bbb";
  ctx.lineWidth = 1;
  ctx.strokeRect(pad, pad, W - 2 * pad, H - 2 * pad);
  ctx.fillStyle = "#555";
  ctx.font = "12px system-ui";
  ctx.fillText(String(n), 2, pad + 4);
  ctx.fillText("0", 2, H - pad);
  ctx.fillText(`${tMax.toFixed(1)} s`, W - pad - 30, H - 8);
  const series = [
    ["#c62828", (p) => p.allocation.patch1],
    ["#1565c0", (p) => p.allocation.patch2],
    ["#757575", (p) => p.allocation.between],
    ["#2e7d32", (p) => p.alive],
  ];
  for (const [colour, value] of series) {
    ctx.strokeStyle = colour;
    ctx.lineWidth = 2;
    ctx.beginPath();
    h.forEach((p, i) => (i ? ctx.lineTo(X(p.t_s), Y(value(p))) : ctx.moveTo(X(p.t_s), Y(value(p)))));
    ctx.stroke();
  }
}

const fmt = (v, d = 3) => (v === null || v === undefined ? "" : v.toFixed(d));
let lastTable = -Infinity; // the first frame's table is drawn at once

function drawTable(f, force) {
  // A table of a thousand rows is rebuilt at most twice a second.
  const now = performance.now();
  if (!force && now - lastTable < 500) return;
  lastTable = now;
  const deadOnly = $("which").value === "dead";
  const rows = [];
  for (const r of f.robots) {
    if (deadOnly && r.alive) continue;
    rows.push(
      `<tr class="${r.alive ? "" : "dead"}" data-id="${r.id}"><td>${r.id}</td><td>${r.patch || "-"}</td>` +
        `<td>${fmt(r.z)}</td><td>${fmt(r.b)}</td><td>${fmt(r.q, 2)}</td><td>${r.switches}</td>` +
        `<td class="alive">${r.alive ? "yes" : "dead"}</td></tr>`
    );
  }
  $("agents").innerHTML = rows.join("");
}

function drawNotices(f) {
  $("notices").innerHTML = f.notices
    .slice()
    .reverse()
    .map((n) => `<li class="${n.event}">${n.t_s.toFixed(2)} s: ${n.event}${n.agent === null ? "" : " agent " + n.agent}${n.detail ? " (" + n.detail + ")" : ""}</li>`)
    .join("");
}

function setState(text, cls) {
  const s = $("state");
  s.textContent = text;
  s.className = cls;
}

function show(f, forceTable) {
  view.frame = f;
  drawArena(f);
  drawAllocation();
  drawTable(f, forceTable);
  drawNotices(f);
  $("clock").textContent = `tick ${f.tick} / ${f.ticks_total}, t = ${f.t_s.toFixed(2)} s`;
  $("counts").textContent = `${f.alive} of ${f.robots.length} alive`;
  view.framesDrawn += 1;
}

// Live: frames pushed by the monitor; each one drawn on the next animation frame, and
// one that comes before that replaces the one waiting.
function live() {
  let pending = null;
  const drawPending = () => {
    const f = pending;
    pending = null;
    if (!f) return;
    const last = view.history[view.history.length - 1];
    if (!last || f.t_s > last.t_s) view.history.push({ t_s: f.t_s, allocation: f.allocation, alive: f.alive });
    show(f, false);
    if (f.finished) setState("run finished", "ended");
  };
  fetch("/api/history")
    .then((r) => r.json())
    .then((h) => {
      if (view.history.length === 0) view.history = h;
    })
    .catch(() => {});
  const es = new EventSource("/api/stream");
  es.onopen = () => {
    view.connected = true;
    setState("live", "live");
  };
  es.onmessage = (m) => {
    const first = pending === null;
    pending = JSON.parse(m.data);
    if (first) requestAnimationFrame(drawPending);
  };
  // The last event: the final frame (null if the world never sent a state), drawn at
  // once and kept. After the run's end the stream is closed, so that the browser does not
  // reconnect; a monitor stopped before the end may come back (`--resume` on the same
  // address), so the browser goes on trying, with the frame on screen meanwhile.
  es.addEventListener("end", (m) => {
    pending = null;
    const f = JSON.parse(m.data);
    if (f) {
      const last = view.history[view.history.length - 1];
      if (!last || f.t_s > last.t_s) view.history.push({ t_s: f.t_s, allocation: f.allocation, alive: f.alive });
      show(f, true);
    }
    view.connected = false;
    if (view.frame && view.frame.finished) {
      es.close();
      view.ended = true;
      setState("run finished", "ended");
    } else {
      setState("monitor stopped before the run's end, retrying", "lost");
    }
  });
  es.onerror = () => {
    if (view.ended) return;
    // The frame on screen stays; the browser retries on its own.
    if (view.connected) setState("connection lost, retrying", "lost");
    view.connected = false;
  };
}

// Replay: the run's frames, fetched one at a time (the next only once one is drawn).
async function replay(info) {
  view.times = info.times;
  $("replay").className = "on";
  setState("replay", "ended");
  const slider = $("slider");
  slider.max = String(info.times.length - 1);
  view.history = await (await fetch("/api/history")).json();
  let playing = false;
  const load = async (i) => {
    const f = await (await fetch(`/api/frame?i=${i}`)).json();
    view.index = i;
    show(f, true);
    slider.value = String(i);
    $("frame-label").textContent = `frame ${i + 1} of ${info.times.length}`;
  };
  const play = async () => {
    while (playing && view.index < info.times.length - 1) {
      const t0 = performance.now();
      await load(view.index + 1);
      await new Promise((r) => setTimeout(r, Math.max(0, 100 - (performance.now() - t0))));
    }
    playing = false;
    $("play").textContent = "play";
  };
  $("play").onclick = () => {
    playing = !playing;
    $("play").textContent = playing ? "pause" : "play";
    if (playing) {
      if (view.index >= info.times.length - 1) view.index = -1;
      play();
    }
  };
  slider.oninput = () => load(Number(slider.value));
  view.load = load; // for tests: jump to a frame
  await load(0);
}

$("which").onchange = () => view.frame && drawTable(view.frame, true);

fetch("/api/info")
  .then((r) => r.json())
  .then((info) => {
    view.mode = info.mode;
    if (info.mode === "replay") replay(info);
    else live();
  })
  .catch(() => setState("no server", "lost"));
