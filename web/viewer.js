// viewer.js: the orbit viewer. Streams view updates over the WebSocket /ws and draws the frames it gets back.
//
// Messages (server/app/stream.py): we send {"type": "view", moving, client_seq, dataset, view, ...} at most
// once per animation frame while dragging; the server coalesces them, answers with interactive frames while
// `moving` is true and one full-quality frame once the view rests. A frame is binary: a 4-byte big-endian
// header length, the JSON header (timings_ms, server_ms, client_seq, ...), then the image.
"use strict";

const $ = (id) => document.getElementById(id);
const canvas = $("view");
const ctx = canvas.getContext("2d");

const DEFAULT_VIEW = { azimuth: 30, elevation: 20, roll: 0, zoom: 1 };
const DRAG_DEG_PER_PX = 0.4;       // rotation per dragged pixel
const ZOOM_MIN = 0.05, ZOOM_MAX = 50;
const STAGES = ["repartition", "render", "warp", "composite", "encode", "total"];

const state = {
  dataset: null, preset: null, method: "auto", compositing: "automatic", size: 512,
  view: { ...DEFAULT_VIEW },
};
let presets = [];                  // [{name, tuned_for, description}]
let ws = null;                     // the WebSocket
let reconnectDelay = 250;          // ms, doubles up to 4 s
let clientSeq = 0;                 // number of our latest update
const sentAt = new Map();          // client_seq -> performance.now() when sent
const frameTimes = [];             // arrival times of the frames of the last second
let sendScheduled = false;         // an update is queued for the next animation frame
let sendMoving = false;            // `moving` flag of the queued update
let restTimer = null;              // sends moving: false after a wheel gesture
const pointers = new Map();        // pointerId -> {x, y}
let pinchDistance = null;          // distance between two touch points at the last move
let framesDrawn = 0;

// --- API token (server setting api_token) ------------------------------------------------------
// Open the viewer once as http://host:port/#token=TOKEN (a fragment never reaches the server or its logs),
// or answer the prompt: the token is kept in the cookie shearwater_token, which every fetch and the
// WebSocket handshake send.
function adoptToken(token) {
  document.cookie = `shearwater_token=${encodeURIComponent(token)}; path=/; SameSite=Strict; max-age=31536000`;
}
{
  const m = location.hash.match(/(?:^#|&)token=([^&]+)/);
  if (m) { adoptToken(decodeURIComponent(m[1])); history.replaceState(null, "", location.pathname + location.search); }
}

// --- WebSocket ---------------------------------------------------------------------------------
function wsUrl() {
  const url = new URL("ws", location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  return url.href;
}

function connect() {
  ws = new WebSocket(wsUrl());
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { reconnectDelay = 250; showMessage(""); if (state.dataset) sendNow(false); };
  ws.onmessage = (ev) => (typeof ev.data === "string" ? onText(JSON.parse(ev.data)) : onFrame(ev.data));
  ws.onclose = () => {
    showMessage("connection lost; reconnecting", true);
    setTimeout(connect, reconnectDelay);
    reconnectDelay = Math.min(4000, reconnectDelay * 2);
  };
}

function update(moving) {
  return {
    type: "view", moving, client_seq: ++clientSeq,
    dataset: state.dataset, transfer_function: state.preset, method: state.method, compositing: state.compositing,
    width: state.size, height: state.size, view: { ...state.view },
  };
}

function sendNow(moving) {
  if (!ws || ws.readyState !== WebSocket.OPEN || !state.dataset) return;
  const msg = update(moving);
  sentAt.set(msg.client_seq, performance.now());
  if (sentAt.size > 200) sentAt.delete(sentAt.keys().next().value);
  ws.send(JSON.stringify(msg));
}

// At most one update per animation frame; the latest state wins.
function queueUpdate(moving) {
  sendMoving = moving;
  if (sendScheduled) return;
  sendScheduled = true;
  requestAnimationFrame(() => { sendScheduled = false; sendNow(sendMoving); });
}

function onText(msg) {
  if (msg.type === "error") {
    const e = msg.error || {};
    if (msg.status === 503) showMessage(`pool unavailable (${e.message}); retrying`, true);
    else showMessage(`${msg.status} ${e.field ? e.field + ": " : ""}${e.message}`, true);
  } else if (msg.type === "progress") {
    showProgress(msg.progress);
  }
}

function onFrame(buffer) {
  const view = new DataView(buffer);
  const n = view.getUint32(0);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, n)));
  const blob = new Blob([new Uint8Array(buffer, 4 + n)], { type: header.content_type });
  createImageBitmap(blob).then((bitmap) => {
    ctx.drawImage(bitmap, 0, 0, canvas.width, canvas.height);
    bitmap.close();
    framesDrawn++;
    canvas.dataset.frames = String(framesDrawn);
    canvas.dataset.quality = header.quality;
  }).catch((err) => showMessage(`cannot decode a frame: ${err}`, true));
  const now = performance.now();
  frameTimes.push(now);
  while (frameTimes.length && now - frameTimes[0] > 1000) frameTimes.shift();
  const sent = sentAt.get(header.client_seq);
  showOverlay(header, sent === undefined ? header.latency_ms : now - sent);
  if (header.quality === "still") showMessage("");
}

// --- Overlay -----------------------------------------------------------------------------------
function fmt(ms) { return typeof ms === "number" ? ms.toFixed(ms < 10 ? 2 : 1) : "-"; }

function showOverlay(h, latency) {
  $("fps").textContent = `${frameTimes.length.toFixed(1)} fps`;
  $("latency").textContent = `latency ${fmt(latency)} ms`;
  $("quality").textContent = `${h.quality} ${h.width}x${h.height}`;
  const rows = STAGES.filter((s) => typeof (h.timings_ms || {})[s] === "number")
    .map((s) => `<tr><td>${s}</td><td class="ms">${fmt(h.timings_ms[s])} ms</td></tr>`);
  const sm = h.server_ms || {};
  for (const [key, label] of [["queue", "queue"], ["pool", "pool round trip"], ["server", "server"]]) {
    if (typeof sm[key] === "number") rows.push(`<tr><td>${label}</td><td class="ms">${fmt(sm[key])} ms</td></tr>`);
  }
  $("stages").innerHTML = rows.join("");
  const p = h.partition || {};
  const bits = [`method ${p.method || h.method}`];
  if (p.case != null) bits.push(`case ${p.case}`);
  if (p.grid) bits.push(`grid ${p.grid.join("x")}`);
  if (p.principal_axis) bits.push(`axis ${p.principal_axis}`);
  if (h.ranks) bits.push(`${h.ranks} ranks`);
  if (h.repartitioned) bits.push("repartitioned");
  $("partition").textContent = bits.join(" · ");
}

function showMessage(text, isError = false) {
  const el = $("message");
  el.textContent = text;
  el.classList.toggle("error", Boolean(isError && text));
}

// --- Progress ----------------------------------------------------------------------------------
let progressHideTimer = null;

function showProgress(task) {
  const box = $("progress"), fill = $("progress-fill");
  if (!task) { box.hidden = true; return; }
  box.hidden = false;
  clearTimeout(progressHideTimer);
  $("progress-label").textContent = `${task.label}: ${task.stage}${task.message ? " (" + task.message + ")" : ""}`;
  const indeterminate = task.fraction == null && task.state === "running";
  fill.classList.toggle("indeterminate", indeterminate);
  fill.style.width = `${Math.round(100 * (task.state === "done" ? 1 : task.fraction || 0))}%`;
  fill.style.background = task.state === "failed" ? "#c55" : "";
  if (task.state !== "running") progressHideTimer = setTimeout(() => { box.hidden = true; }, 2500);
}

let uploading = false;
async function pollProgress() {
  try {
    const r = await fetch("progress?running=true");
    const { tasks } = await r.json();
    if (!uploading) {
      if (tasks.length) showProgress(tasks[tasks.length - 1]);
    }
  } catch (e) { /* the server is restarting; the next poll tells */ }
  setTimeout(pollProgress, 500);
}

// --- Pool status -------------------------------------------------------------------------------
async function pollHealth() {
  try {
    const r = await fetch("health");
    const h = await r.json();
    const p = h.pool;
    const resident = (h.datasets || []).map((d) => (typeof d === "string" ? d : d.name)).filter(Boolean);
    $("pool-status").textContent = p.state === "up"
      ? `pool: up, ${p.ranks} ranks${resident.length ? ", resident: " + resident.join(", ") : ""}`
      : `pool: ${p.state}${p.last_error ? " (" + p.last_error + ")" : ""}`;
    syncRanks(p.ranks || p.ranks_wanted);
  } catch (e) {
    $("pool-status").textContent = "pool: server unreachable";
  }
  setTimeout(pollHealth, 2000);
}

// --- Selectors ---------------------------------------------------------------------------------
function fill(select, items, selected) {
  select.innerHTML = "";
  for (const { value, label } of items) {
    const o = document.createElement("option");
    o.value = value; o.textContent = label;
    if (value === selected) o.selected = true;
    select.appendChild(o);
  }
}

function presetFor(dataset) {
  const p = presets.find((q) => q.tuned_for === dataset);
  return p ? p.name : "linear-grey";
}

async function loadDatasets(select) {
  const { datasets } = await (await fetch("datasets")).json();
  const names = datasets.map((d) => d.name);
  if (select && names.includes(select)) state.dataset = select;
  if (!state.dataset || !names.includes(state.dataset)) state.dataset = names.includes("cthead") ? "cthead" : names[0] || null;
  fill($("dataset"), datasets.map((d) => ({
    value: d.name, label: `${d.name}${d.dims ? " (" + d.dims.join("x") + ")" : ""}${d.origin === "uploaded" ? " *" : ""}`,
  })), state.dataset);
}

let ranksShown = null;
function syncRanks(ranks) {
  if (!ranks || ranks === ranksShown) return;
  ranksShown = ranks;
  const options = [...new Set([1, 2, 3, 4, 5, 6, 8, ranks])].sort((a, b) => a - b);
  fill($("ranks"), options.map((n) => ({ value: String(n), label: `${n}` })), String(ranks));
}

async function init() {
  const presetsReply = await fetch("presets");
  if (presetsReply.status === 401) {  // the server has an API token and we have none (or a stale one)
    const token = prompt("This Shearwater server needs its API token:");
    if (token) { adoptToken(token); location.reload(); }
    return;
  }
  const pr = await presetsReply.json();
  presets = pr.presets;
  fill($("method"), pr.methods.map((m) => ({ value: m, label: m })), state.method);
  fill($("compositing"), pr.compositors.map((m) => ({ value: m, label: m })), state.compositing);
  await loadDatasets();
  state.preset = presetFor(state.dataset);
  fill($("preset"), presets.map((p) => ({ value: p.name, label: `${p.name} (${p.tuned_for})` })), state.preset);
  state.size = Number($("size").value);
  canvas.width = canvas.height = state.size;

  $("dataset").onchange = (e) => {
    state.dataset = e.target.value;
    state.preset = presetFor(state.dataset);
    $("preset").value = state.preset;
    sendNow(false);
  };
  $("preset").onchange = (e) => { state.preset = e.target.value; sendNow(false); };
  $("method").onchange = (e) => { state.method = e.target.value; sendNow(false); };
  $("compositing").onchange = (e) => { state.compositing = e.target.value; sendNow(false); };
  $("size").onchange = (e) => { state.size = Number(e.target.value); canvas.width = canvas.height = state.size; sendNow(false); };
  $("ranks").onchange = async (e) => {
    const ranks = Number(e.target.value);
    const r = await fetch("pool", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ ranks }) });
    const body = await r.json();
    if (!r.ok) showMessage(`ranks: ${body.error.message}`, true);
    else { ranksShown = ranks; showMessage(`restarting the pool with ${ranks} ranks`); }
  };
  $("reset").onclick = () => { state.view = { ...DEFAULT_VIEW }; sendNow(false); };
  $("upload").onsubmit = onUpload;
  connect();
  pollHealth();
  pollProgress();
}

// --- Upload ------------------------------------------------------------------------------------
function onUpload(ev) {
  ev.preventDefault();
  const form = new FormData();
  const file = $("upload-file").files[0];
  if (!file) return;
  form.append("file", file);
  if ($("upload-sidecar").files[0]) form.append("sidecar", $("upload-sidecar").files[0]);
  if ($("upload-name").value) form.append("name", $("upload-name").value);
  const id = "up" + Math.random().toString(36).slice(2, 12);
  const xhr = new XMLHttpRequest();
  xhr.open("POST", "datasets");
  xhr.setRequestHeader("X-Progress-Id", id);
  uploading = true;
  xhr.upload.onprogress = (e) => showProgress({ label: `upload of ${file.name}`, stage: "sending", state: "running",
    fraction: e.lengthComputable ? 0.5 * e.loaded / e.total : null });
  xhr.onload = async () => {
    uploading = false;
    let body = {};
    try { body = JSON.parse(xhr.responseText); } catch (e) { /* not JSON */ }
    if (xhr.status === 201) {
      showProgress({ label: `upload of ${file.name}`, stage: "stored", state: "done", fraction: 1,
        message: body.dataset.name });
      await loadDatasets(body.dataset.name);
      state.preset = presetFor(state.dataset);
      $("preset").value = state.preset;
      sendNow(false);
    } else {
      const e = body.error || { message: xhr.statusText };
      showProgress({ label: `upload of ${file.name}`, stage: "failed", state: "failed", message: e.message });
      showMessage(`upload: ${e.field ? e.field + ": " : ""}${e.message}`, true);
    }
  };
  xhr.onerror = () => { uploading = false; showMessage("upload failed: connection error", true); };
  xhr.send(form);
}

// --- Interaction: drag to rotate (mouse, pen, one finger), wheel or pinch to zoom -------------------
canvas.addEventListener("pointerdown", (e) => {
  canvas.setPointerCapture(e.pointerId);
  pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
  canvas.classList.add("dragging");
  pinchDistance = null;
});

canvas.addEventListener("pointermove", (e) => {
  const p = pointers.get(e.pointerId);
  if (!p) return;
  if (pointers.size === 1) {
    state.view.azimuth += (e.clientX - p.x) * DRAG_DEG_PER_PX;
    state.view.elevation += (e.clientY - p.y) * DRAG_DEG_PER_PX;
  }
  p.x = e.clientX; p.y = e.clientY;
  if (pointers.size === 2) {
    const [a, b] = [...pointers.values()];
    const d = Math.hypot(a.x - b.x, a.y - b.y);
    if (pinchDistance) setZoom(state.view.zoom * d / pinchDistance);
    pinchDistance = d;
  }
  queueUpdate(true);
});

function endPointer(e) {
  if (!pointers.delete(e.pointerId)) return;
  pinchDistance = null;
  if (pointers.size === 0) {
    canvas.classList.remove("dragging");
    queueUpdate(false);   // the view rests: one full-quality frame
  }
}
canvas.addEventListener("pointerup", endPointer);
canvas.addEventListener("pointercancel", endPointer);

function setZoom(z) { state.view.zoom = Math.min(ZOOM_MAX, Math.max(ZOOM_MIN, z)); }

canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  setZoom(state.view.zoom * Math.exp(-e.deltaY * 0.0015));
  queueUpdate(true);
  clearTimeout(restTimer);
  restTimer = setTimeout(() => queueUpdate(false), 200);
}, { passive: false });

init().catch((err) => showMessage(`cannot start the viewer: ${err}`, true));
