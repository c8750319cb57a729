#!/usr/bin/env python3
"""The test samples of Lin, Yang & Chung (Table 1) derived from the shared data sets.

The paper used six volumes of the Chapel Hill test data set; the shared data
(../shared/data, README there) hold the originals of three (MRbrain, CThead,
engine). The others are made from them the way Table 1 describes, with the
filters numpy offers here:

  brain_small  128x128x84   mrbrain: 2x2 box average in x, y; z linear 109 -> 84 (paper: Gaussian filter)
  brain_large  256x256x109  mrbrain as is (paper: scaled 1.54x in z for display, the voxels unchanged)
  head_small   128x128x113  cthead: 2x2 box average in x, y (paper: box filter)
  head_medium  256x256x113  cthead as is
  head_large   256x256x225  cthead: z linear 113 -> 225, i.e. a midpoint between every two slices
                            (paper: cubic B-spline filter)
  engine       256x256x110  engine 256x256x128 cropped to the 110 consecutive slices that hold the most
                            non-zero voxels

Each is written as raw little-endian voxels + a JSON sidecar (the shared data's
format) with a `provenance` field (source, operation, date) into --out
(default var/paper_data, git-ignored). Existing outputs whose sidecar records
the same operation are kept, so a rerun costs nothing.
"""
from __future__ import annotations

import argparse
import datetime
import gzip
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared" / "data"


def load(name: str) -> tuple[np.ndarray, dict]:
    meta = json.loads((SHARED / f"{name}.json").read_text())
    raw = (SHARED / meta["file"]).read_bytes()
    if meta.get("compression") == "gzip":
        raw = gzip.decompress(raw)
    x, y, z = meta["dims"]
    vol = np.frombuffer(raw, np.dtype(meta["dtype"]).newbyteorder("<")).reshape(z, y, x)
    return vol, meta


def box_xy(vol: np.ndarray) -> np.ndarray:
    """2x2 box average in x and y (C order [z][y][x]), rounded to the input's integer type."""
    z, y, x = vol.shape
    v = vol.astype(np.float64).reshape(z, y // 2, 2, x // 2, 2).mean(axis=(2, 4))
    return np.rint(v).astype(vol.dtype)


def resample_z(vol: np.ndarray, nz: int) -> np.ndarray:
    """Linear interpolation along z onto nz slices spanning the same first and last slice."""
    z0 = vol.shape[0]
    pos = np.linspace(0.0, z0 - 1.0, nz)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, z0 - 1)
    w = (pos - lo)[:, None, None]
    v = vol[lo].astype(np.float64) * (1 - w) + vol[hi].astype(np.float64) * w
    return np.rint(v).astype(vol.dtype)


def crop_densest_z(vol: np.ndarray, nz: int) -> tuple[np.ndarray, int]:
    """The nz consecutive slices with the most non-zero voxels, and the first one's index."""
    per_slice = np.count_nonzero(vol, axis=(1, 2))
    windows = np.convolve(per_slice, np.ones(nz, dtype=np.int64), mode="valid")
    z0 = int(np.argmax(windows))
    return vol[z0:z0 + nz], z0


def derive(name: str) -> tuple[np.ndarray, list[float], str, str]:
    """(voxels [z][y][x], spacing, source data set, operation) of one paper sample."""
    if name in ("brain_small", "brain_large"):
        vol, meta = load("mrbrain")
        sx, sy, sz = meta["spacing"]
        if name == "brain_large":
            return vol, [sx, sy, sz], "mrbrain", "copied unchanged"
        out = resample_z(box_xy(vol), 84)
        return out, [2 * sx, 2 * sy, sz * (vol.shape[0] - 1) / (84 - 1)], "mrbrain", \
            "2x2 box average in x and y (256 -> 128), then linear interpolation along z (109 -> 84 slices, same extent)"
    if name in ("head_small", "head_medium", "head_large"):
        vol, meta = load("cthead")
        sx, sy, sz = meta["spacing"]
        if name == "head_medium":
            return vol, [sx, sy, sz], "cthead", "copied unchanged"
        if name == "head_small":
            return box_xy(vol), [2 * sx, 2 * sy, sz], "cthead", "2x2 box average in x and y (256 -> 128)"
        out = resample_z(vol, 225)
        return out, [sx, sy, sz * (vol.shape[0] - 1) / (225 - 1)], "cthead", \
            "linear interpolation along z (113 -> 225 slices, same extent: the original slices plus a midpoint between each two)"
    if name == "engine":
        vol, meta = load("engine")
        out, z0 = crop_densest_z(vol, 110)
        return out, list(meta["spacing"]), "engine", \
            f"cropped to slices z = {z0}..{z0 + 109} (the 110 consecutive slices with the most non-zero voxels)"
    raise ValueError(f"unknown sample {name!r} (valid: {', '.join(SAMPLES)})")


SAMPLES = ["brain_small", "brain_large", "head_small", "head_medium", "head_large", "engine"]
DESCRIPTIONS = {  # Table 1 of the paper
    "brain_small": "Brain (small), Lin-Yang-Chung Table 1: 128x128x84",
    "brain_large": "Brain (large), Lin-Yang-Chung Table 1: 256x256x109",
    "head_small": "Head (small), Lin-Yang-Chung Table 1: 128x128x113",
    "head_medium": "Head (medium), Lin-Yang-Chung Table 1: 256x256x113",
    "head_large": "Head (large), Lin-Yang-Chung Table 1: 256x256x225",
    "engine": "Engine, Lin-Yang-Chung Table 1: 256x256x110",
}


def write(name: str, out_dir: Path) -> Path:
    sidecar = out_dir / f"{name}.json"
    vol, spacing, source, operation = derive(name)
    src_meta = json.loads((SHARED / f"{source}.json").read_text())
    if sidecar.exists():
        old = json.loads(sidecar.read_text())
        if old.get("provenance", {}).get("operation") == operation and (out_dir / old["file"]).exists():
            return sidecar
    suffix = {"uint8": "u8", "uint16": "u16", "int16": "i16"}[vol.dtype.name]
    raw = out_dir / f"{name}.{suffix}.raw"
    raw.write_bytes(vol.astype(vol.dtype.newbyteorder("<")).tobytes())
    z, y, x = vol.shape
    meta = {
        "file": raw.name,
        "dims": [x, y, z],
        "dtype": vol.dtype.name,
        "endianness": "little",
        "spacing": [round(s, 6) for s in spacing],
        "axis_order": "x fastest, then y, then z (C order [z][y][x])",
        "value_range": [int(vol.min()), int(vol.max())],
        "source": src_meta["source"],
        "description": DESCRIPTIONS[name] + "; derived from the shared " + source + " data set",
        "license": src_meta["license"],
        "original_format": src_meta["original_format"],
        "orientation": src_meta["orientation"],
        "derived": operation,
        "provenance": {
            "source": f"../shared/data/{source}.json ({src_meta['dims'][0]}x{src_meta['dims'][1]}x{src_meta['dims'][2]})",
            "operation": operation,
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "script": "scripts/paper_data.py",
        },
    }
    sidecar.write_text(json.dumps(meta, indent=2) + "\n")
    return sidecar


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "var" / "paper_data", help="output folder (git-ignored)")
    ap.add_argument("samples", nargs="*", default=SAMPLES, help=f"which samples (default all: {' '.join(SAMPLES)})")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    for name in a.samples:
        path = write(name, a.out)
        meta = json.loads(path.read_text())
        print(f"{name}: {'x'.join(map(str, meta['dims']))} {meta['dtype']} <- {meta['provenance']['operation']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
