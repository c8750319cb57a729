// viewer.js: the orbit viewer. Streams view updates over the WebSocket /ws and draws the frames it gets back.
//
// Messages (server/app/stream.py): we send {"type": "view", moving, client_seq, dataset, view, ...} at most
// once per animation frame while dragging (the view, the transfer-function editor, the crop and clip sliders);
// the server coalesces them, answers with interactive frames while `moving` is true and one full-quality frame
// once the view rests. A frame is binary: a 4-byte big-endian header length, the JSON header (timings_ms,
// server_ms, client_seq, ...), then the image. The whole state is mirrored in the URL (view_state.js).
import { TfEditor } from "./tf_editor.js";
import { decodeState, encodeState } from "./view_state.js";

const $ = (id) => document.getElementById(id);
const canvas = $("view");
const ctx = canvas.getContext("2d");

const DEFAULT_VIEW = { azimuth: 30, elevation: 20, roll: 0, zoom: 1 };
const DRAG_DEG_PER_PX = 0.4;       // rotation per dragged pixel
const KEY_DEG = 5;                 // rotation per arrow key press
const KEY_ZOOM = 1.1;              // zoom factor per + or - press
const REST_MS = 200;               // a wheel or key gesture rests this long after its last event
const URL_SYNC_MS = 250;           // the URL follows the state this long after its last change
const HISTOGRAM_BINS = 256;
const ZOOM_MIN = 0.05, ZOOM_MAX = 50;
const STAGES = ["repartition", "render", "warp", "composite", "encode", "total"];
const FULL_CROP = { min: [0, 0, 0], max: [1, 1, 1] };

const state = {
  dataset: null, tf: null, method: "auto", compositing: "automatic", size: 512, blend: "composite",
  view: { ...DEFAULT_VIEW },
  crop: structuredClone(FULL_CROP),
  clip: { enabled: false, azimuth: 90, elevation: 0, offset: 0 },  // normal angles (degrees), offset (physical)
  ranks: null,
};
const linked = decodeState(location.search);  // what a copied link asks for
const touched = new Set();         // optional request fields sent once (from then on always sent)
let presets = [];                  // [{name, tuned_for, description}]
let presetTfs = {};                // name -> inline TF (web/presets.json)
let datasets = [];                 // GET /datasets entries
let editor = null;                 // the TfEditor
let ws = null;                     // the WebSocket
let reconnectDelay = 250;          // ms, doubles up to 4 s
let clientSeq = 0;                 // number of our latest update
const sentAt = new Map();          // client_seq -> performance.now() when sent
const frameTimes = [];             // arrival times of the frames of the last second
let sendScheduled = false;         // an update is queued for the next animation frame
let sendMoving = false;            // `moving` flag of the queued update
let restTimer = null;              // sends moving: false after a wheel or key gesture
let urlTimer = null;               // the pending URL update
const pointers = new Map();        // pointerId -> {x, y}
let pinchDistance = null;          // distance between two touch points at the last move
let framesDrawn = 0;
let framesArrived = 0;             // frames received, in the order the server sent them
let arrivalDrawn = 0;              // the arrival number of the frame on the canvas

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
  ws.onclose = (ev) => {
    // 1013: the server has as many viewers as it takes (its reason says so); ask again in a while, not at
    // once (the refused connection opened first, which reset the delay).
    const full = ev.code === 1013;
    showMessage(full ? `${ev.reason || "too many viewers"}; retrying in 5 s` : "connection lost; reconnecting", true);
    setTimeout(connect, full ? 5000 : reconnectDelay);
    reconnectDelay = Math.min(4000, reconnectDelay * 2);
  };
}

const isFullCrop = (c) => [0, 1, 2].every((k) => c.min[k] <= 0 && c.max[k] >= 1);

function clipPlane() {
  const az = state.clip.azimuth * Math.PI / 180, el = state.clip.elevation * Math.PI / 180;
  const n = [Math.cos(el) * Math.sin(az), Math.sin(el), Math.cos(el) * Math.cos(az)].map((x) => Number(x.toFixed(6)));
  return { normal: n, offset: state.clip.offset };
}

// The render fields of the state (a WebSocket update and POST /render take the same). blend, crop and
// clip_planes are left out while they have their defaults and were never sent, so the request stays the
// one older servers take.
function renderFields() {
  const f = {
    dataset: state.dataset, transfer_function: state.tf, method: state.method, compositing: state.compositing,
    view: { ...state.view },
  };
  const optional = {
    blend: [state.blend !== "composite", state.blend],
    crop: [!isFullCrop(state.crop), structuredClone(state.crop)],
    clip_planes: [state.clip.enabled, state.clip.enabled ? [clipPlane()] : []],
  };
  for (const [key, [set, value]] of Object.entries(optional)) {
    if (set) touched.add(key);
    if (touched.has(key)) f[key] = value;
  }
  return f;
}

function update(moving) {
  return { type: "view", moving, client_seq: ++clientSeq, ...renderFields(), width: state.size, height: state.size };
}

function sendNow(moving) {
  if (!ws || ws.readyState !== WebSocket.OPEN || !state.dataset) return;
  const msg = update(moving);
  sentAt.set(msg.client_seq, performance.now());
  if (sentAt.size > 200) sentAt.delete(sentAt.keys().next().value);
  ws.send(JSON.stringify(msg));
  canvas.dataset.sent = String(msg.client_seq);
  scheduleUrlSync();
}

function scheduleUrlSync() {
  clearTimeout(urlTimer);
  urlTimer = setTimeout(() => history.replaceState(null, "", "?" + encodeState(state) + location.hash), URL_SYNC_MS);
}

// At most one update per animation frame; the latest state wins. A still update sent meanwhile (a slider's
// or the editor's change right after its last input) already carries the state: the queued moving one is
// dropped, so the last word the server gets is "at rest".
function queueUpdate(moving) {
  sendMoving = moving;
  if (sendScheduled) return;
  sendScheduled = true;
  const queuedAt = clientSeq;
  requestAnimationFrame(() => {
    sendScheduled = false;
    if (sendMoving && clientSeq !== queuedAt && !pointers.size) return;
    sendNow(sendMoving);
  });
}

// A wheel or key gesture: interactive frames while it lasts, a still frame once it rests.
function gesture() {
  queueUpdate(true);
  clearTimeout(restTimer);
  restTimer = setTimeout(() => queueUpdate(false), REST_MS);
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
  const arrival = ++framesArrived;
  createImageBitmap(blob).then((bitmap) => {
    // Decodes finish in any order (the still PNG can beat the interactive JPEG sent just before it): a frame
    // that arrived before the one on the canvas is dropped, so the canvas never goes back to an older view.
    if (arrival < arrivalDrawn) { bitmap.close(); return; }
    arrivalDrawn = arrival;
    ctx.drawImage(bitmap, 0, 0, canvas.width, canvas.height);
    bitmap.close();
    framesDrawn++;
    canvas.dataset.frames = String(framesDrawn);
    canvas.dataset.quality = header.quality;
    canvas.dataset.shown = String(header.client_seq);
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
  // The pool's expected error of this frame against the reference ray caster (docs/estimate.md).
  $("estimate").textContent = typeof h.estimated_rmse === "number" ? `RMSE ~${h.estimated_rmse.toFixed(2)}`
    : h.estimate ? `RMSE ${h.estimate}` : "";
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
  ({ datasets } = await (await fetch("datasets")).json());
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
  state.ranks = ranks;
  const options = [...new Set([1, 2, 3, 4, 5, 6, 8, ranks])].sort((a, b) => a - b);
  fill($("ranks"), options.map((n) => ({ value: String(n), label: `${n}` })), String(ranks));
  if (linked.ranks && linked.ranks !== ranks) {  // a link made with another rank count: ask for it once
    const wanted = linked.ranks;
    delete linked.ranks;
    restartPool(wanted);
  }
}

async function restartPool(ranks) {
  const r = await fetch("pool", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ ranks }) });
  const body = await r.json();
  if (!r.ok) showMessage(`ranks: ${body.error.message}`, true);
  else { ranksShown = ranks; state.ranks = ranks; showMessage(`restarting the pool with ${ranks} ranks`); scheduleUrlSync(); }
}

// --- Transfer function: a preset by name until the editor changes it, then inline ------------------
function usePreset(name) {
  state.tf = name;
  $("preset").value = name;
  $("tf-name").textContent = "";
  if (presetTfs[name]) editor.load(presetTfs[name], name);
}

function useInline(tf) {
  state.tf = tf;
  const base = String(tf.name || "custom").replace(/ \(edited\)$/, "");
  if (presetTfs[base]) $("preset").value = base;
  $("tf-name").textContent = "(edited)";
  editor.load(tf, tf.name);
}

async function loadHistogram() {
  const name = state.dataset;
  editor.setHistogram(null, null);
  try {
    const r = await fetch(`datasets/${encodeURIComponent(name)}/histogram?bins=${HISTOGRAM_BINS}&log=true`);
    const body = await r.json();
    if (!r.ok) throw new Error(body.error ? body.error.message : r.statusText);
    if (name === state.dataset) editor.setHistogram(body.log_counts, body.value_range);
  } catch (e) {
    showMessage(`histogram: ${e.message || e}`, true);
  }
}

// --- Crop box and clip plane ------------------------------------------------------------------------
const cropInput = (end, k) => $(`crop-${end}-${k}`);

function showCropClip() {
  for (const k of [0, 1, 2]) { cropInput("min", k).value = state.crop.min[k]; cropInput("max", k).value = state.crop.max[k]; }
  $("clip-on").checked = state.clip.enabled;
  for (const key of ["azimuth", "elevation", "offset"]) {
    $(`clip-${key}`).value = state.clip[key];
    showClipValue(key);
  }
  if (!isFullCrop(state.crop) || state.clip.enabled) $("crop-box").open = true;
}

function showClipValue(key) {
  $(`clip-${key}-value`).textContent = state.clip[key].toFixed(key === "offset" ? 1 : 0);
}

// The offset slider spans the volume's half diagonal in physical units (clip offsets are about its centre).
function fitClipRange() {
  const d = datasets.find((q) => q.name === state.dataset);
  const dims = (d && d.dims) || [256, 256, 256], spacing = (d && d.spacing) || [1, 1, 1];
  const half = Math.ceil(0.5 * Math.hypot(...dims.map((n, k) => n * spacing[k])));
  const slider = $("clip-offset");
  slider.min = String(-half); slider.max = String(half); slider.step = "any";
  slider.value = state.clip.offset;
}

function wireCropClip() {
  for (const k of [0, 1, 2]) {
    for (const end of ["min", "max"]) {
      const input = cropInput(end, k);
      const read = (moving) => {
        let x = Number(input.value);
        // min never passes max (and the other way round)
        x = end === "min" ? Math.min(x, state.crop.max[k]) : Math.max(x, state.crop.min[k]);
        input.value = x;
        state.crop[end][k] = x;
        moving ? queueUpdate(true) : sendNow(false);
      };
      input.oninput = () => read(true);
      input.onchange = () => read(false);
    }
  }
  $("clip-on").onchange = (e) => { state.clip.enabled = e.target.checked; sendNow(false); };
  for (const key of ["azimuth", "elevation", "offset"]) {
    const input = $(`clip-${key}`);
    const read = (moving) => {
      state.clip[key] = Number(input.value);
      showClipValue(key);
      if (!state.clip.enabled) return;
      moving ? queueUpdate(true) : sendNow(false);
    };
    input.oninput = () => read(true);
    input.onchange = () => read(false);
  }
}

// --- Screenshot: the same render fields at full size, as PNG, from POST /render --------------------
async function screenshot() {
  const choice = $("shot-size").value;
  const side = choice === "view" ? state.size : Number(choice);
  const button = $("screenshot");
  button.disabled = true;
  try {
    const r = await fetch("render", {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ ...renderFields(), width: side, height: side, format: "png" }),
    });
    if (!r.ok) {
      const body = await r.json().catch(() => ({}));
      const e = body.error || { message: r.statusText };
      throw new Error(`${r.status} ${e.field ? e.field + ": " : ""}${e.message}`);
    }
    const url = URL.createObjectURL(await r.blob());
    const a = document.createElement("a");
    const v = state.view;
    a.href = url;
    a.download = `shearwater-${state.dataset}-az${Math.round(v.azimuth)}-el${Math.round(v.elevation)}-${side}x${side}.png`;
    document.body.appendChild(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  } catch (e) {
    showMessage(`screenshot: ${e.message || e}`, true);
  } finally {
    button.disabled = false;
  }
}

// --- Start-up ------------------------------------------------------------------------------------
// A link's state over the defaults; anything the page cannot offer (an unknown data set or method) falls back.
function applyLinked() {
  if (linked.view) state.view = { ...DEFAULT_VIEW, ...linked.view };
  for (const key of ["method", "compositing", "blend"]) {
    const select = $(key);
    if (linked[key] && [...select.options].some((o) => o.value === linked[key])) state[key] = linked[key];
    select.value = state[key];
  }
  if (linked.size && [...$("size").options].some((o) => Number(o.value) === linked.size)) state.size = linked.size;
  $("size").value = String(state.size);
  if (linked.crop) state.crop = linked.crop;
  if (linked.clip) state.clip = linked.clip;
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
  presetTfs = await (await fetch("presets.json")).json();
  editor = new TfEditor($("tf-canvas"), $("tf-color"), $("tf-remove"), $("tf-readout"), (moving) => {
    useInlineFromEditor();
    moving ? queueUpdate(true) : sendNow(false);
  });
  fill($("method"), pr.methods.map((m) => ({ value: m, label: m })), state.method);
  fill($("compositing"), pr.compositors.map((m) => ({ value: m, label: m })), state.compositing);
  await loadDatasets(linked.dataset);
  fill($("preset"), presets.map((p) => ({ value: p.name, label: `${p.name} (${p.tuned_for})` })), presetFor(state.dataset));
  applyLinked();
  if (linked.tf && typeof linked.tf === "object") useInline(linked.tf);
  else usePreset(linked.tf && presets.some((p) => p.name === linked.tf) ? linked.tf : presetFor(state.dataset));
  canvas.width = canvas.height = state.size;
  fitClipRange();
  showCropClip();
  loadHistogram();

  $("dataset").onchange = (e) => {
    state.dataset = e.target.value;
    usePreset(presetFor(state.dataset));
    fitClipRange();
    loadHistogram();
    sendNow(false);
  };
  $("preset").onchange = (e) => { usePreset(e.target.value); sendNow(false); };
  $("tf-revert").onclick = () => { usePreset($("preset").value); sendNow(false); };
  $("blend").onchange = (e) => { state.blend = e.target.value; sendNow(false); };
  $("method").onchange = (e) => { state.method = e.target.value; sendNow(false); };
  $("compositing").onchange = (e) => { state.compositing = e.target.value; sendNow(false); };
  $("size").onchange = (e) => { state.size = Number(e.target.value); canvas.width = canvas.height = state.size; sendNow(false); };
  $("ranks").onchange = (e) => restartPool(Number(e.target.value));
  $("reset").onclick = resetView;
  $("screenshot").onclick = screenshot;
  $("copy-link").onclick = async () => {
    const link = location.origin + location.pathname + "?" + encodeState(state);
    try { await navigator.clipboard.writeText(link); showMessage("link copied"); } catch (e) { showMessage(link); }
  };
  $("overlay-toggle").onclick = toggleOverlay;
  wireCropClip();
  $("upload").onsubmit = onUpload;
  connect();
  pollHealth();
  pollProgress();
}

function useInlineFromEditor() {
  state.tf = editor.transferFunction();
  $("tf-name").textContent = "(edited)";
}

function resetView() { state.view = { ...DEFAULT_VIEW }; sendNow(false); }

function toggleOverlay() {
  const overlay = $("overlay");
  const collapsed = overlay.classList.toggle("collapsed");
  const button = $("overlay-toggle");
  button.textContent = collapsed ? "+" : "\u2212";
  button.setAttribute("aria-expanded", String(!collapsed));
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
      usePreset(presetFor(state.dataset));
      fitClipRange();
      loadHistogram();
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
  gesture();
}, { passive: false });

// --- Keyboard: arrows rotate, + and - zoom, r resets, o folds the overlay (not while typing in a field) ---
const KEYS = {
  ArrowLeft: () => { state.view.azimuth -= KEY_DEG; }, ArrowRight: () => { state.view.azimuth += KEY_DEG; },
  ArrowUp: () => { state.view.elevation -= KEY_DEG; }, ArrowDown: () => { state.view.elevation += KEY_DEG; },
  "+": () => setZoom(state.view.zoom * KEY_ZOOM), "=": () => setZoom(state.view.zoom * KEY_ZOOM),
  "-": () => setZoom(state.view.zoom / KEY_ZOOM), _: () => setZoom(state.view.zoom / KEY_ZOOM),
};

document.addEventListener("keydown", (e) => {
  if (e.ctrlKey || e.metaKey || e.altKey || e.target.closest("input, select, textarea, [contenteditable]")) return;
  if (KEYS[e.key]) {
    e.preventDefault();
    KEYS[e.key]();
    gesture();
  } else if (e.key === "r" || e.key === "R") {
    resetView();
  } else if (e.key === "o") {
    toggleOverlay();
  }
});

init().catch((err) => showMessage(`cannot start the viewer: ${err}`, true));
