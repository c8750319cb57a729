#!/usr/bin/env python3
"""Plots and tabulates image error against frame time from bench_error_vs_time's JSON.

Usage: .venv/bin/python scripts/error_vs_time.py [--json results/error_vs_time.json]
                                                 [--png results/error_vs_time.png]
                                                 [--md results/error_vs_time.md]
                                                 [--dump-dir DIR [--side-by-side results/quality_side_by_side.png]]

One panel per data set: x = median frame time (ms), y = RMSE against the reference ray
caster (premultiplied RGB over black, 0..255), one labelled marker per configuration.
The markdown file holds the same numbers as a table per data set. With --dump-dir (the folder
bench_error_vs_time --dump-dir wrote), it also composes the side-by-side picture: per data set
and view, reference | default | interpolated slices (quality.slice_samples) | those post-classified
(RenderOptions::classification) | the three differences from the reference, amplified 4x.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

COLOUR = {"serial": "tab:blue", "interactive": "tab:orange", "raycast": "tab:purple", "engine": "tab:green"}
SERIAL_MARKER = {0.0: "o", 0.01: "D", 0.05: "v"}  # by min_opacity


def style(c: dict) -> tuple[str, str, str]:
    """(marker, colour, legend entry) of a configuration."""
    fam, p = c["family"], c["params"]
    if fam == "serial" and p.get("classification") == "post":
        return "h", "tab:brown", "serial, post-classified (RenderOptions::classification)"
    if fam == "serial" and p.get("slice_samples", 1) > 1:
        return "P", "tab:red", "serial, interpolated slices (quality.slice_samples)"
    if fam == "serial":
        mo = p["min_opacity"]
        return SERIAL_MARKER.get(mo, "o"), COLOUR[fam], f"serial, min opacity {mo:g}"
    if fam == "interactive":
        return "s", COLOUR[fam], "interactive (1/2 size, bilinear up)"
    if fam == "raycast":
        return "*", COLOUR[fam], "ray caster, coarser step (1 thread)"
    if fam == "engine":
        warp_over = p["compositing"] == "column_warp_over"
        return ("X" if warp_over else "^"), COLOUR[fam], (
            f"engine P={p['ranks']}, column_warp_over" if warp_over else f"engine P={p['ranks']}, exact compositing")
    return "x", "grey", fam


def short_label(c: dict) -> str | None:
    """A compact label for the plot; None for points left unlabelled (the legend says what they are)."""
    p = c["params"]
    if c["family"] == "serial" and p.get("classification") == "post":
        return f"post x{p['slice_samples']} ert {p['ert']:g}"
    if c["family"] == "serial" and p.get("slice_samples", 1) > 1:
        return f"slices x{p['slice_samples']} ert {p['ert']:g}"
    if c["family"] == "serial":
        return f"ert {p['ert']:g}" if p["min_opacity"] == 0 else None
    if c["family"] == "interactive":
        return "1/2" + (f" ert {p['ert']:g}" if p["ert"] != 1 else "")
    if c["family"] == "raycast":
        return f"step {p['step']:g}"
    grid = p.get("grid")
    name = p["method"] + (f" {grid[0]}x{grid[1]}" if grid else "")
    name += f" slices x{p['slice_samples']}" if p.get("slice_samples", 1) > 1 else ""
    return name + (" warp-over" if p["compositing"] == "column_warp_over" else "")


def plot(doc: dict, out: Path) -> None:
    sets = doc["datasets"]
    fig, axes = plt.subplots(len(sets), 1, figsize=(11, 5.4 * len(sets)), squeeze=False)
    for ax, ds in zip(axes[:, 0], sets):
        configs = [c for c in ds["configs"] if not c.get("skipped")]
        rmses = sorted(c["rmse"] for c in configs)
        # Degenerate settings (e.g. a min opacity above every opacity: an empty image) would squash
        # the rest; they are drawn on the top edge with their value.
        top = min(rmses[-1], 3 * rmses[len(rmses) // 2]) * 1.18
        seen = set()
        placed: dict[tuple[float, float], int] = {}  # label stacking for coinciding points
        off_labelled: set[float] = set()  # off-scale RMSE values already labelled (one label per value)
        for c in configs:
            marker, colour, legend = style(c)
            x, y = c["ms_median"], c["rmse"]
            off_scale = y > top
            yy = top * 0.97 if off_scale else y
            ax.scatter([x], [yy], marker=marker, color=colour, s=60 if marker == "*" else 42,
                       label=None if legend in seen else legend, zorder=3, edgecolor="black", linewidth=0.4)
            seen.add(legend)
            label = short_label(c)
            if off_scale:
                if round(y, 1) in off_labelled:
                    continue
                off_labelled.add(round(y, 1))
                same = [o for o in configs if round(o["rmse"], 1) == round(y, 1)]
                if c["family"] == "serial" and all(o["family"] == "serial" and
                                                   o["params"]["min_opacity"] == c["params"]["min_opacity"]
                                                   for o in same):
                    label = f"min opacity {c['params']['min_opacity']:g}, every ert: RMSE {y:.1f} (off scale)"
                else:
                    label = f"{c['name']}: RMSE {y:.1f} (off scale)"
            if label is None:
                continue
            key = (round(math.log10(max(x, 1e-3)) * 4) / 4, round(yy / top * 25))
            k = placed.get(key, 0)
            placed[key] = k + 1
            ax.annotate(label, (x, yy), xytext=(5, 3 - 8 * k), textcoords="offset points", fontsize=7.5,
                        color=colour)
        ref = ds["reference"]
        ax.set_xscale("log")
        ax.set_xlabel("median time per frame (ms, log scale)")
        ax.set_ylabel("RMSE vs reference (premultiplied RGB over black, 0..255)")
        ax.set_title(f"{ds['name']} ({ds['preset']}), {doc['size']}x{doc['size']}, {len(doc['views'])} views\n"
                     f"reference: ray casting, step {ref['step']:g}, {ref['ms_median']:.0f} ms/view "
                     f"({ref['threads']} threads); dotted: its own half-step RMSE {ref['half_step_rmse']:.2f}",
                     fontsize=9.5)
        ax.axhline(ref["half_step_rmse"], color="grey", linestyle=":", linewidth=0.9)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylim(0, top)
        xs = [c["ms_median"] for c in configs]
        ax.set_xlim(min(xs) / 1.3, max(xs) * 1.9)  # room for the labels on the right
        ax.legend(fontsize=8, loc="center right")
    fig.suptitle("Shearwater: image error against run time, per method and quality setting", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)


def table(doc: dict) -> str:
    lines = ["# Error against run time", "",
             f"Generated by `scripts/error_vs_time.py` from `results/error_vs_time.json` "
             f"(`bench_error_vs_time`, {doc['size']}x{doc['size']}, {len(doc['views'])} views: "
             + ", ".join(f"az {v['azimuth']:g}/el {v['elevation']:g}" for v in doc["views"]) + ").",
             "",
             f"- Error: {doc['metric']}.",
             f"- Time: {doc['time']}; {doc['repeats']} repeats per frame (serial), "
             f"{doc['engine_repeats']} (engine), machine with {doc['hardware_threads']} hardware threads.",
             "- `bias` = mean of (image - reference), 0..255; `voxels` = voxels composited summed over the "
             "views (ray caster: samples classified), a work measure free of timing noise.",
             "- `vs serial` = largest |difference| of the engine image from the exact serial image "
             "(ert 1, min opacity 0; for a slice_samples row, the serial image with the same setting), 0..255.",
             "- `slice_samples=n`: n - 1 slices interpolated between the voxel slices along the coarsest axis "
             "(request `quality.slice_samples`, capped at coarse / smallest spacing: 1 on isotropic data); "
             "the interpolated slices are shaded with the voxels' gradients interpolated.",
             "- `post`: post-classified compositing (each resampled value classified, `RenderOptions::classification`; "
             "not a request setting).",
             "- See `docs/quality.md` for the reference and the findings.", ""]
    for ds in doc["datasets"]:
        ref = ds["reference"]
        lines += [f"## {ds['name']} (`{ds['preset']}`, {ds['dims'][0]}x{ds['dims'][1]}x{ds['dims'][2]}, "
                  f"spacing {', '.join(f'{s:g}' for s in ds['spacing'])})", "",
                  f"Reference: step {ref['step']:g} smallest spacings, median {ref['ms_median']:.0f} ms per view "
                  f"({ref['threads']} threads); against itself at half the step: RMSE {ref['half_step_rmse']:.3f}, "
                  f"max {ref['half_step_max_abs']:.2f}.", "",
                  "| config | ms (median) | RMSE | max abs | bias | voxels | vs serial |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for c in ds["configs"]:
            if c.get("skipped"):
                lines.append(f"| {c['name']} | skipped: {c.get('skip_reason', '')} | | | | | |")
                continue
            vs = c.get("vs_serial_exact_max_abs")
            vs_text = "" if vs is None else f"{vs:.2g}"
            lines.append(f"| {c['name']} | {c['ms_median']:.2f} | {c['rmse']:.3f} | {c['max_abs']:.1f} | "
                         f"{c['mean_signed']:+.2f} | {c['voxels_composited']:.3g} | {vs_text} |")
        lines.append("")
    return "\n".join(lines)


def side_by_side(dump: Path, rows: list[list[str]], out: Path) -> None:
    """Reference | default | interpolated slices | post-classified | each one's |image - reference| x4."""
    import numpy as np
    from PIL import Image, ImageDraw

    heads = ["reference", "default (voxel slices)", "slice_samples 2", "+ post-classified", "|default - ref| x4",
             "|slices - ref| x4", "|post - ref| x4"]
    tiles = []
    for name, view in rows:
        stem = dump / f"{name}_view{view}"
        ref, old, new, post = (np.asarray(Image.open(f"{stem}_{kind}.png").convert("RGB")).astype(float)
                               for kind in ("reference", "serial", "slice_samples", "post"))
        diff = [np.clip(np.abs(x - ref) * 4, 0, 255) for x in (old, new, post)]
        tiles.append(np.concatenate([ref, old, new, post, *diff], axis=1).astype(np.uint8))
    h, w = tiles[0].shape[0], tiles[0].shape[1] // len(heads)
    canvas = Image.new("RGB", (len(heads) * w, 18 + len(tiles) * (h + 16)), "black")
    draw = ImageDraw.Draw(canvas)
    for n, head in enumerate(heads):
        draw.text((n * w + 6, 3), head, fill="white")
    for r, ((name, view), tile) in enumerate(zip(rows, tiles)):
        y = 18 + r * (h + 16)
        draw.text((6, y), f"{name}, view {view}", fill="white")
        canvas.paste(Image.fromarray(tile), (0, y + 14))
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(out)


# --error-sources: bench_error_vs_time --diagnose-post --dump-dir output, per cthead view: the reference,
# slice_samples 2 as it is, the same with its interpolated slices shaded by the original's gradients
# interpolated, and the post-classified emulation; then each one's signed error x4 (red: brighter than
# the reference, blue: darker).
ERROR_SOURCES = [
    ("slice_samples 2 (as is)", "slice_samples_2__shear_warp__own_central_differences"),
    ("+ interpolated gradients", "slice_samples_2__shear_warp__the_original_s_gradients_interpolated"),
    ("+ classified after interp.", "slice_samples_2__same__the_original_s_gradients_interpolated"),
]


def error_sources(dump: Path, name: str, views: list[str], out: Path) -> None:
    import numpy as np
    from PIL import Image, ImageDraw

    def load(stem: str, view: str):
        return np.asarray(Image.open(dump / f"{name}_v{view}_{stem}.png").convert("RGB")).astype(float)

    def signed(d):
        lum = d.mean(axis=2) * 4
        return np.stack([np.clip(lum, 0, 255), np.zeros_like(lum), np.clip(-lum, 0, 255)], axis=2)

    heads = ["reference"] + [h for h, _ in ERROR_SOURCES] + [f"error x4: {h}" for h, _ in ERROR_SOURCES]
    tiles = []
    for view in views:
        ref = load("reference", view)
        imgs = [load(stem, view) for _, stem in ERROR_SOURCES]
        tiles.append(np.concatenate([ref, *imgs, *(signed(i - ref) for i in imgs)], axis=1).astype(np.uint8))
    n = len(heads)
    h, w = tiles[0].shape[0], tiles[0].shape[1] // n
    canvas = Image.new("RGB", (n * w, 30 + len(tiles) * (h + 16)), "black")
    draw = ImageDraw.Draw(canvas)
    for k, head in enumerate(heads):
        words = head.split(": ")
        for line, text in enumerate(words):
            draw.text((k * w + 4, 2 + 12 * line), text, fill="white")
    for r, (view, tile) in enumerate(zip(views, tiles)):
        y = 30 + r * (h + 16)
        draw.text((6, y), f"{name}, view {view}", fill="white")
        canvas.paste(Image.fromarray(tile), (0, y + 14))
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=ROOT / "results" / "error_vs_time.json")
    ap.add_argument("--png", type=Path, default=ROOT / "results" / "error_vs_time.png")
    ap.add_argument("--md", type=Path, default=ROOT / "results" / "error_vs_time.md")
    ap.add_argument("--dump-dir", type=Path, help="bench_error_vs_time --dump-dir output: compose the side-by-side")
    ap.add_argument("--side-by-side", type=Path, default=ROOT / "results" / "quality_side_by_side.png")
    ap.add_argument("--views", default="cthead:0,cthead:1,cthead:3,mrbrain:1",
                    help="data set:view index rows of the side-by-side")
    ap.add_argument("--error-sources", type=Path,
                    help="bench_error_vs_time --diagnose-post --dump-dir output: compose "
                         "results/quality_error_sources.png (cthead views 0, 1, 3) and stop")
    args = ap.parse_args()
    if args.error_sources:
        out = ROOT / "results" / "quality_error_sources.png"
        error_sources(args.error_sources, "cthead", ["0", "1", "3"], out)
        print(f"wrote {out}")
        return
    doc = json.loads(args.json.read_text())
    plot(doc, args.png)
    args.md.write_text(table(doc))
    print(f"wrote {args.png} and {args.md}")
    if args.dump_dir:
        side_by_side(args.dump_dir, [v.split(":") for v in args.views.split(",")], args.side_by_side)
        print(f"wrote {args.side_by_side}")


if __name__ == "__main__":
    main()
