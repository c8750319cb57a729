// tf_editor.js: the transfer-function editor: opacity points dragged over the data set's histogram and
// colour stops on a bar below it, in the normalized domain (0 and 1 are the data set's value range, which is
// also the histogram's range: GET /datasets/{name}/histogram).
//
// The opacity axis is a cube root (alpha = y^3): presets use alphas from 0.005 (see-through tissue) to 1
// (surfaces), and a linear axis would flatten the first to the floor. The editor never talks to the server:
// it calls onChange(moving) and the viewer sends the inline TF (coalesced to one update per animation frame
// while moving, a still frame at rest).
"use strict";

const AXIS_POWER = 3;              // alpha = y^AXIS_POWER, y in [0, 1] up the plot
const GRID_ALPHAS = [0.001, 0.01, 0.1, 1];
const PAD = 6;                     // CSS pixels around the plot
const BAR_H = 14;                  // colour bar height
const GAP = 6;                     // between the plot and the bar
const HIT_PX = 8;                  // how close a pointer must be to grab a point
const DIGITS = 4;                  // decimals kept (values and alphas)

const round = (x) => Number(x.toFixed(DIGITS));
const clamp01 = (x) => Math.min(1, Math.max(0, x));

// A colour point [v, grey] or [v, r, g, b] as [v, r, g, b].
function rgbPoint(p) { return p.length === 2 ? [p[0], p[1], p[1], p[1]] : p.slice(0, 4); }

function hex(rgb) {
  return "#" + rgb.map((c) => Math.round(clamp01(c) * 255).toString(16).padStart(2, "0")).join("");
}

function fromHex(text) {
  return [1, 3, 5].map((i) => round(parseInt(text.slice(i, i + 2), 16) / 255));
}

// Piecewise-linear lookup as the renderer does it (constant beyond the ends, the right point wins at a step).
export function lookup(points, v, width) {
  if (!points.length) return width === 1 ? [0] : [1, 1, 1];
  if (v < points[0][0]) return points[0].slice(1);
  for (let i = points.length - 1; i >= 0; i--) {
    if (v >= points[i][0]) {
      const a = points[i], b = points[i + 1];
      if (!b || b[0] === a[0]) return a.slice(1);
      const t = (v - a[0]) / (b[0] - a[0]);
      return a.slice(1).map((x, k) => x + t * (b[k + 1] - x));
    }
  }
  return points[0].slice(1);
}

export class TfEditor {
  constructor(canvas, colorInput, removeButton, readout, onChange) {
    this.canvas = canvas;
    this.readout = readout;        // shows the point under the pointer: value (and the data value), alpha
    this.ctx = canvas.getContext("2d");
    this.colorInput = colorInput;
    this.removeButton = removeButton;
    this.onChange = onChange;
    this.opacity = [];             // [[v, alpha]] sorted by v
    this.color = [];               // [[v, r, g, b]] sorted by v
    this.shading = { enabled: false };
    this.gradientOpacity = null;   // [[g, factor]] (issue 12's gradient opacity), not edited here
    this.base = "custom";          // the preset this TF started from
    this.histogram = null;         // heights in [0, 1] per bin (log counts over their maximum)
    this.valueRange = null;        // the data set's [min, max]: normalized 0 and 1
    this.drag = null;              // {kind: "opacity" | "color", index}
    this.selected = null;          // index of the selected colour stop
    this.drawQueued = false;
    this.cssW = 0; this.cssH = 0;
    canvas.addEventListener("pointerdown", (e) => this.down(e));
    canvas.addEventListener("pointermove", (e) => this.move(e));
    canvas.addEventListener("pointerup", (e) => this.up(e));
    canvas.addEventListener("pointercancel", (e) => this.up(e));
    canvas.addEventListener("dblclick", (e) => this.remove(e));
    canvas.addEventListener("contextmenu", (e) => { e.preventDefault(); this.remove(e); });
    colorInput.addEventListener("input", () => this.recolor(true));
    colorInput.addEventListener("change", () => this.recolor(false));
    removeButton.addEventListener("click", () => this.removeSelectedStop());
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
  }

  // --- TfEditor Public Methods
  /** Starts from an inline TF (a preset's copy or a link's). */
  load(tf, base) {
    this.opacity = (tf.opacity || []).map((p) => (Array.isArray(p) ? [p[0], p[1]] : [p.value, p.alpha]));
    this.color = (tf.color || []).map((p) => rgbPoint(Array.isArray(p) ? p
      : [p.value, ...(p.rgb || [p.grey, p.grey, p.grey])]));
    this.shading = tf.shading ? structuredClone(tf.shading) : { enabled: false };
    this.gradientOpacity = tf.gradient_opacity ? structuredClone(tf.gradient_opacity) : null;  // kept as it came
    this.base = base || tf.name || "custom";
    this.selected = null;
    this.syncStopControls();
    this.queueDraw();
  }

  /** The inline TF as the protocol takes it (docs/transfer_functions.md). */
  transferFunction() {
    return {
      name: this.base, domain: "normalized",
      opacity: this.opacity.map(([v, a]) => [round(v), round(a)]),
      color: this.color.map((p) => p.map(round)),
      shading: this.shading,
      ...(this.gradientOpacity ? { gradient_opacity: this.gradientOpacity } : {}),
    };
  }

  /** Histogram heights: log10(1 + count) per bin, over the data set's value range [min, max]. */
  setHistogram(logCounts, valueRange) {
    this.valueRange = valueRange || null;
    const top = logCounts ? Math.max(...logCounts, 1e-9) : 1;
    this.histogram = logCounts ? logCounts.map((c) => c / top) : null;
    this.canvas.dataset.bins = String(logCounts ? logCounts.length : 0);
    this.queueDraw();
  }

  /** CSS-pixel positions of the opacity points (tests and tooling read them from data-points). */
  pointPositions() { return this.opacity.map(([v, a]) => [this.xOf(v), this.yOfAlpha(a)]); }

  // --- Geometry
  plotH() { return this.cssH - 2 * PAD - BAR_H - GAP; }
  xOf(v) { return PAD + v * (this.cssW - 2 * PAD); }
  vOf(x) { return clamp01((x - PAD) / (this.cssW - 2 * PAD)); }
  yOfAlpha(a) { return PAD + (1 - Math.pow(a, 1 / AXIS_POWER)) * this.plotH(); }
  alphaOf(y) { return Math.pow(clamp01(1 - (y - PAD) / this.plotH()), AXIS_POWER); }
  barTop() { return this.cssH - PAD - BAR_H; }

  local(e) {
    const r = this.canvas.getBoundingClientRect();
    return { x: e.clientX - r.left, y: e.clientY - r.top };
  }

  nearestOpacity(p) {
    let best = -1, bestD = HIT_PX;
    this.opacity.forEach(([v, a], i) => {
      const d = Math.hypot(this.xOf(v) - p.x, this.yOfAlpha(a) - p.y);
      if (d <= bestD) { best = i; bestD = d; }
    });
    return best;
  }

  nearestStop(p) {
    if (p.y < this.barTop() - GAP) return -1;
    let best = -1, bestD = HIT_PX;
    this.color.forEach(([v], i) => {
      const d = Math.abs(this.xOf(v) - p.x);
      if (d <= bestD) { best = i; bestD = d; }
    });
    return best;
  }

  // --- Pointer editing
  down(e) {
    const p = this.local(e);
    this.canvas.setPointerCapture(e.pointerId);
    if (p.y >= this.barTop() - GAP / 2) {                 // the colour bar: pick or add a stop
      let i = this.nearestStop(p);
      if (i < 0) {
        const v = round(this.vOf(p.x));
        i = this.insert(this.color, [v, ...lookup(this.color, v, 3)]);
      }
      this.selected = i;
      this.drag = { kind: "color", index: i };
      this.syncStopControls();
    } else {                                              // the plot: pick or add an opacity point
      let i = this.nearestOpacity(p);
      if (i < 0) i = this.insert(this.opacity, [round(this.vOf(p.x)), round(this.alphaOf(p.y))]);
      this.drag = { kind: "opacity", index: i };
      this.changed(true);
    }
    this.queueDraw();
  }

  move(e) {
    const p = this.local(e);
    this.showReadout(p);
    if (!this.drag) return;
    const list = this.drag.kind === "opacity" ? this.opacity : this.color;
    const i = this.drag.index;
    const lo = i > 0 ? list[i - 1][0] : 0, hi = i < list.length - 1 ? list[i + 1][0] : 1;  // stay sorted
    list[i][0] = round(Math.min(hi, Math.max(lo, this.vOf(p.x))));
    if (this.drag.kind === "opacity") list[i][1] = round(this.alphaOf(p.y));
    this.changed(true);
    this.queueDraw();
  }

  up(e) {
    if (!this.drag) return;
    this.drag = null;
    this.changed(false);
  }

  showReadout(p) {
    const i = this.drag && this.drag.kind === "opacity" ? this.drag.index : this.nearestOpacity(p);
    const [v, a] = i >= 0 ? this.opacity[i] : [this.vOf(p.x), this.alphaOf(p.y)];
    const r = this.valueRange;
    const data = r ? ` (${Number((r[0] + v * (r[1] - r[0])).toPrecision(5))})` : "";
    this.readout.textContent = `value ${v.toFixed(3)}${data} · alpha ${a.toPrecision(3)}${i >= 0 ? "" : " (click adds)"}`;
  }

  remove(e) {
    const p = this.local(e);
    const s = this.nearestStop(p);
    if (s >= 0) { this.selected = s; this.removeSelectedStop(); return; }
    const i = this.nearestOpacity(p);
    if (i >= 0 && this.opacity.length > 1) {
      this.opacity.splice(i, 1);
      this.changed(false);
      this.queueDraw();
    }
  }

  removeSelectedStop() {
    if (this.selected == null || this.color.length <= 1) return;
    this.color.splice(this.selected, 1);
    this.selected = null;
    this.syncStopControls();
    this.changed(false);
    this.queueDraw();
  }

  recolor(moving) {
    if (this.selected == null) return;
    this.color[this.selected] = [this.color[this.selected][0], ...fromHex(this.colorInput.value)];
    this.changed(moving);
    this.queueDraw();
  }

  insert(list, point) {
    let i = list.findIndex((q) => q[0] > point[0]);
    if (i < 0) i = list.length;
    list.splice(i, 0, point);
    return i;
  }

  changed(moving) {
    if (this.base && !this.base.endsWith(" (edited)")) this.base = `${this.base} (edited)`;
    this.onChange(moving);
  }

  syncStopControls() {
    const has = this.selected != null && this.color[this.selected];
    this.colorInput.disabled = !has;
    this.removeButton.disabled = !has || this.color.length <= 1;
    if (has) this.colorInput.value = hex(this.color[this.selected].slice(1));
  }

  // --- Drawing (at most once per animation frame)
  resize() {
    const r = this.canvas.getBoundingClientRect();
    this.cssW = r.width || 232; this.cssH = r.height || 150;
    const dpr = window.devicePixelRatio || 1;
    this.canvas.width = Math.round(this.cssW * dpr);
    this.canvas.height = Math.round(this.cssH * dpr);
    this.ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    this.queueDraw();
  }

  queueDraw() {
    if (this.drawQueued) return;
    this.drawQueued = true;
    requestAnimationFrame(() => { this.drawQueued = false; this.draw(); });
  }

  gradient() {
    const g = this.ctx.createLinearGradient(this.xOf(0), 0, this.xOf(1), 0);
    const stops = this.color.length ? this.color : [[0, 1, 1, 1]];
    for (const [v, ...rgb] of stops) g.addColorStop(clamp01(v), hex(rgb));
    return g;
  }

  draw() {
    const c = this.ctx, w = this.cssW, ph = this.plotH();
    c.clearRect(0, 0, w, this.cssH);
    c.fillStyle = "#151515";
    c.fillRect(PAD, PAD, w - 2 * PAD, ph);
    if (this.histogram) {                                   // log-scale bars
      const n = this.histogram.length, bw = (w - 2 * PAD) / n;
      c.fillStyle = "#3c3c3c";
      this.histogram.forEach((hgt, i) => { if (hgt > 0) c.fillRect(PAD + i * bw, PAD + ph * (1 - hgt), Math.max(bw, 1), ph * hgt); });
    }
    c.strokeStyle = "#2b2b2b"; c.fillStyle = "#777"; c.font = "9px ui-monospace, monospace";
    for (const a of GRID_ALPHAS) {
      const y = this.yOfAlpha(a);
      c.beginPath(); c.moveTo(PAD, y); c.lineTo(w - PAD, y); c.stroke();
      c.fillText(String(a), PAD + 2, y + (a === 1 ? 9 : -2));
    }
    if (this.opacity.length) {                              // the opacity curve, filled with the colours
      const pts = this.pointPositions();
      const floor = PAD + ph;
      c.beginPath();
      c.moveTo(this.xOf(0), floor);
      c.lineTo(this.xOf(0), pts[0][1]);
      for (const [x, y] of pts) c.lineTo(x, y);
      c.lineTo(this.xOf(1), pts[pts.length - 1][1]);
      c.lineTo(this.xOf(1), floor);
      c.closePath();
      c.globalAlpha = 0.45; c.fillStyle = this.gradient(); c.fill(); c.globalAlpha = 1;
      c.beginPath();
      c.moveTo(this.xOf(0), pts[0][1]);
      for (const [x, y] of pts) c.lineTo(x, y);
      c.lineTo(this.xOf(1), pts[pts.length - 1][1]);
      c.strokeStyle = "#eee"; c.lineWidth = 1.5; c.stroke(); c.lineWidth = 1;
      pts.forEach(([x, y], i) => {
        c.beginPath(); c.arc(x, y, 4, 0, 2 * Math.PI);
        c.fillStyle = this.drag && this.drag.kind === "opacity" && this.drag.index === i ? "#fc6" : "#fff";
        c.fill(); c.strokeStyle = "#000"; c.stroke();
      });
    }
    const top = this.barTop();                              // the colour bar and its stops
    c.fillStyle = this.gradient(); c.fillRect(PAD, top, w - 2 * PAD, BAR_H);
    this.color.forEach(([v], i) => {
      const x = this.xOf(v);
      c.beginPath(); c.moveTo(x, top - 1); c.lineTo(x - 4, top - 6); c.lineTo(x + 4, top - 6); c.closePath();
      c.fillStyle = i === this.selected ? "#fc6" : "#ddd"; c.fill();
    });
    this.canvas.dataset.points = JSON.stringify(this.pointPositions().map(([x, y]) => [Math.round(x), Math.round(y)]));
  }
}
