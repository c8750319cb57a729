#!/usr/bin/env python3
"""Renders every data set in ../shared/data (and the bundled one) with a fitting preset
into results/gallery/, plus one contact sheet (results/gallery/gallery.png).

Usage: .venv/bin/python scripts/gallery.py [--swrender build/bin/swrender] [--data ../shared/data]
"""
import argparse
import json
import pathlib
import subprocess

from PIL import Image, ImageDraw

ROOT = pathlib.Path(__file__).resolve().parent.parent
# data set -> (preset, azimuth, elevation): views chosen to show each object's main feature.
PLAN = {
    "cthead": [("ct-bone", 30, 10), ("ct-skin", 200, 10), ("linear-grey", 0, 90)],
    "mrbrain": [("mr-brain", 90, 0), ("mr-brain", 20, 30)],
    "engine": [("engine", 30, 20), ("engine", 210, 40)],
    "aneurism": [("aneurism-vessels", 30, 20)],
    "bunny": [("ct-skin", 30, 20), ("ct-bone", 120, 20)],
    "bonsai_small": [("ct-soft-tissue", 30, 20), ("linear-grey", 0, 90)],
    "nucleon": [("linear-grey", 30, 20), ("ct-bone", 30, 20)],
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--swrender", default=str(ROOT / "build/bin/swrender"))
    ap.add_argument("--data", default=str(ROOT.parent / "shared/data"))
    ap.add_argument("--size", default="320x320")
    args = ap.parse_args()
    out = ROOT / "results/gallery"
    out.mkdir(parents=True, exist_ok=True)
    tiles, report = [], []
    for name, views in PLAN.items():
        meta = pathlib.Path(args.data) / f"{name}.json"
        if not meta.exists():
            meta = ROOT / "data" / f"{name}.json"
        for preset, az, el in views:
            png = out / f"{name}_{preset}_az{az}_el{el}.png"
            cmd = [args.swrender, str(meta), "--tf", preset, "--azimuth", str(az), "--elevation", str(el),
                   "--size", args.size, "--out", str(png), "--json"]
            res = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
            v = res["views"][0]
            report.append({"dataset": name, "preset": preset, "azimuth": az, "elevation": el,
                           "composite_ms": round(v["composite_ms"], 2), "warp_ms": round(v["warp_ms"], 2),
                           "voxels_composited": v["voxels_composited"], "file": png.name})
            tiles.append((png, f"{name} {preset} az{az} el{el}"))
    w, h = Image.open(tiles[0][0]).size
    cols = 5
    rows = (len(tiles) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * w, rows * (h + 18)), "black")
    draw = ImageDraw.Draw(sheet)
    for n, (png, label) in enumerate(tiles):
        x, y = (n % cols) * w, (n // cols) * (h + 18)
        sheet.paste(Image.open(png).convert("RGB"), (x, y))
        draw.text((x + 4, y + h + 3), label, fill="white")
    sheet.save(out / "gallery.png")
    (out / "gallery.json").write_text(json.dumps(report, indent=1))
    print(f"{len(tiles)} images in {out}; contact sheet {out / 'gallery.png'}")


if __name__ == "__main__":
    main()
