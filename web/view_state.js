// view_state.js: the viewer's whole state as a URL query, so a copied link reopens the same view.
//
//   ?dataset=cthead&tf=ct-bone&az=30&el=20&roll=0&zoom=1&blend=mip&method=auto&compositing=automatic
//    &size=512&ranks=2&crop=0,0,0,1,0.6,1&clip=90,0,12.5
//
// `tf` is a preset name, or `~` and the inline TF as base64url JSON. `crop` is min x, y, z then max x, y, z in
// normalized data coordinates; `clip` is the clip plane's normal as azimuth and elevation in degrees, then its
// offset in physical units about the volume's centre. Absent keys keep the viewer's defaults. (The token never
// goes here: it stays in the cookie.)
"use strict";

const INLINE = "~";

function base64url(text) {
  const bytes = new TextEncoder().encode(text);
  let bin = "";
  for (const b of bytes) bin += String.fromCharCode(b);
  return btoa(bin).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
}

function unbase64url(text) {
  const bin = atob(text.replace(/-/g, "+").replace(/_/g, "/"));
  return new TextDecoder().decode(Uint8Array.from(bin, (c) => c.charCodeAt(0)));
}

const num = (x) => String(x);   // shortest exact form: the link renders exactly what was shown

function numbers(text, count) {
  if (text == null) return null;
  const xs = text.split(",").map(Number);
  return xs.length === count && xs.every(Number.isFinite) ? xs : null;
}

/** state -> query string (without "?"). */
export function encodeState(s) {
  const q = new URLSearchParams();
  q.set("dataset", s.dataset);
  q.set("tf", typeof s.tf === "string" ? s.tf : INLINE + base64url(JSON.stringify(s.tf)));
  q.set("az", num(s.view.azimuth)); q.set("el", num(s.view.elevation));
  q.set("roll", num(s.view.roll)); q.set("zoom", num(s.view.zoom));
  q.set("blend", s.blend); q.set("method", s.method); q.set("compositing", s.compositing);
  q.set("size", String(s.size));
  if (s.ranks) q.set("ranks", String(s.ranks));
  q.set("crop", [...s.crop.min, ...s.crop.max].map(num).join(","));
  if (s.clip.enabled) q.set("clip", [s.clip.azimuth, s.clip.elevation, s.clip.offset].map(num).join(","));
  return q.toString();
}

/** query string -> the parts of the state it names (anything malformed is left out). */
export function decodeState(search) {
  const q = new URLSearchParams(search);
  const out = {};
  if (q.get("dataset")) out.dataset = q.get("dataset");
  const tf = q.get("tf");
  if (tf && tf.startsWith(INLINE)) {
    try { out.tf = JSON.parse(unbase64url(tf.slice(1))); } catch (e) { /* a damaged link: keep the preset */ }
  } else if (tf) {
    out.tf = tf;
  }
  const view = {};
  for (const [key, field] of [["az", "azimuth"], ["el", "elevation"], ["roll", "roll"], ["zoom", "zoom"]]) {
    const x = Number(q.get(key));
    if (q.has(key) && Number.isFinite(x)) view[field] = x;
  }
  if (Object.keys(view).length) out.view = view;
  for (const key of ["blend", "method", "compositing"]) if (q.get(key)) out[key] = q.get(key);
  for (const key of ["size", "ranks"]) {
    const n = Number(q.get(key));
    if (Number.isInteger(n) && n > 0) out[key] = n;
  }
  const crop = numbers(q.get("crop"), 6);
  if (crop) out.crop = { min: crop.slice(0, 3), max: crop.slice(3) };
  const clip = numbers(q.get("clip"), 3);
  if (clip) out.clip = { enabled: true, azimuth: clip[0], elevation: clip[1], offset: clip[2] };
  return out;
}
