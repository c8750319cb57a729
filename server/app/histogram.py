# histogram.py: value counts of a data set's stored voxels, for the viewer's transfer-function editor.
#
# The bins span the data set's value range [min, max] as the renderer computes it (the min and max of the
# voxels, io/volume_io.cpp), so bin i covers normalized transfer-function values [i/N, (i+1)/N]: the
# editor draws opacity points straight over the bars. Bins follow numpy.histogram (equal widths, the last
# bin closed).
#
# Memory stays bounded whatever the volume: uncompressed voxels are read through numpy.memmap and
# compressed ones (gzip raw, gzip/bzip2 NRRD) are inflated in chunks with a byte limit (the declared size),
# CHUNK_VOXELS values at a time. Integer data (u8, u16, i16) is counted once per distinct value (at most
# 65536 counters), from which any bin count follows exactly; float data is binned per request. Results are
# cached per data set file (path, size, modification time) in small LRU maps.
from __future__ import annotations

import asyncio
import math
import sys
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.catalog import DatasetCatalog, read_sidecar
from app.errors import ApiError
from app.models import HistogramResponse
from app.uploads import DTYPES, UploadError, _nrrd_data_offset, inflate_bounded

MAX_BINS = 4096                  # bins per histogram (GET /datasets/{name}/histogram?bins=N)
DEFAULT_BINS = 256
CHUNK_VOXELS = 1 << 20           # values examined at a time (4 MiB of float32)
CACHED_DATASETS = 16             # integer data sets whose value counts are kept
CACHED_FLOAT_HISTOGRAMS = 64     # (float data set, bins) histograms kept


@dataclass(frozen=True)
class VoxelSource:
    """Where a data set's voxels are and how they are stored."""

    path: Path                   # the file holding the voxels
    dtype: np.dtype              # with its byte order
    voxels: int                  # dims product
    offset: int = 0              # bytes before the voxels (NRRD header, byte skip)
    compression: str = "none"    # none | gzip | bzip2
    skip: int = 0                # inflated bytes before the voxels (a compressed NRRD's byte skip)

    def key(self) -> tuple:
        st = self.path.stat()
        return (str(self.path), st.st_size, st.st_mtime_ns)


def _bad(name: str, message: str) -> ApiError:
    return ApiError(422, "bad_dataset", f"data set {name}: {message}", field="name")


def _dtype(name: str, text: str, little: bool) -> np.dtype:
    numpy_name = DTYPES.get(text)
    if numpy_name is None:
        raise _bad(name, f"voxel type {text!r} is not one of uint8, uint16, int16, float32")
    return np.dtype(numpy_name).newbyteorder("<" if little else ">")


def source_of(name: str, file: Path) -> VoxelSource:
    """The voxel source behind a catalog entry: a JSON sidecar (raw data beside it) or an attached NRRD."""
    if file.suffix == ".json":
        meta = read_sidecar(file)
        if meta is None:
            raise _bad(name, "the sidecar cannot be read")
        data = (file.parent / str(meta["file"])).resolve()
        if data.parent != file.parent.resolve():  # a sidecar names a file beside it, never a path elsewhere
            raise _bad(name, "the sidecar's file must lie beside it")
        dims = meta["dims"]
        compression = str(meta.get("compression") or "none").lower()
        if compression not in ("none", "raw", "gzip", "gz"):
            raise _bad(name, f"compression {compression!r} is not supported")
        return VoxelSource(data, _dtype(name, str(meta["dtype"]), meta.get("endianness", "little") == "little"),
                           int(np.prod([int(d) for d in dims])), 0,
                           "gzip" if compression in ("gzip", "gz") else "none")
    import nrrd  # pynrrd
    from nrrd.reader import _determine_datatype

    try:
        header = nrrd.read_header(str(file))
        dtype = _determine_datatype(header)
        offset = _nrrd_data_offset(file)
    except (UploadError, Exception) as e:  # noqa: BLE001 - pynrrd raises several types
        raise _bad(name, f"the NRRD header cannot be read ({type(e).__name__})") from None
    if "data file" in header or "datafile" in header:
        raise _bad(name, "a detached NRRD (data file: ...) is not supported")
    encoding = str(header.get("encoding", "raw")).lower()
    compression = {"raw": "none", "gzip": "gzip", "gz": "gzip", "bzip2": "bzip2", "bz2": "bzip2"}.get(encoding)
    if compression is None:
        raise _bad(name, f"NRRD encoding {encoding!r} is not supported")
    skip = max(int(header.get("byte skip", 0) or 0), 0)
    little = dtype.byteorder == "<" or (dtype.byteorder in "=|" and sys.byteorder == "little")
    dtype = _dtype(name, dtype.newbyteorder("=").name, little)
    voxels = int(np.prod([int(s) for s in header["sizes"]]))
    if compression == "none":
        return VoxelSource(file, dtype, voxels, offset + skip, "none")
    return VoxelSource(file, dtype, voxels, offset, compression, skip)  # the skip counts in the inflated data


class _ChunkSink:
    """A file-like `write` target for inflate_bounded: cuts the inflated bytes into whole values."""

    def __init__(self, dtype: np.dtype, skip: int, visit: Callable[[np.ndarray], None]):
        self.dtype, self.skip, self.visit = dtype, skip, visit
        self.carry = b""
        self.values = 0

    def write(self, data: bytes) -> None:
        if self.skip:
            cut = min(self.skip, len(data))
            data, self.skip = data[cut:], self.skip - cut
        data = self.carry + data
        whole = len(data) - len(data) % self.dtype.itemsize
        self.carry = data[whole:]
        if whole:
            values = np.frombuffer(data[:whole], self.dtype)
            self.values += values.size
            self.visit(values)


def for_each_chunk(name: str, src: VoxelSource, visit: Callable[[np.ndarray], None]) -> None:
    """Calls `visit` on consecutive runs of the voxel values (at most CHUNK_VOXELS at a time for memmapped
    data, one inflated block for compressed data); fails unless exactly `src.voxels` values are there."""
    item = src.dtype.itemsize
    expected = src.voxels * item
    try:
        if src.compression == "none":
            have = src.path.stat().st_size - src.offset
            if have < expected:
                raise _bad(name, f"truncated voxel file: {expected} bytes expected, {have} found")
            values = np.memmap(src.path, dtype=src.dtype, mode="r", offset=src.offset, shape=(src.voxels,))
            for start in range(0, src.voxels, CHUNK_VOXELS):
                visit(np.asarray(values[start:start + CHUNK_VOXELS]))
            del values
            return
        with open(src.path, "rb") as f:
            f.seek(src.offset)  # an NRRD's header comes first
            sink = _ChunkSink(src.dtype, src.skip, visit)
            inflate_bounded(f, sink, expected + src.skip, "name", "the voxel data", gz=src.compression == "gzip")
    except UploadError as e:
        raise _bad(name, e.message) from None
    except OSError as e:
        raise _bad(name, f"the voxel file cannot be read ({e.strerror or type(e).__name__})") from None
    if sink.values != src.voxels:
        raise _bad(name, f"truncated voxel data: {src.voxels} values expected, {sink.values} found")


# --- Counting
@dataclass(frozen=True)
class ValueCounts:
    """Integer data: every distinct value and how many voxels have it."""

    values: np.ndarray           # sorted distinct values (int64)
    counts: np.ndarray           # voxels per value (int64)


def value_counts(name: str, src: VoxelSource) -> ValueCounts:
    """One pass: bincount over the whole range of the integer type (at most 65536 counters)."""
    info = np.iinfo(src.dtype)
    counts = np.zeros(int(info.max) - int(info.min) + 1, np.int64)

    def visit(chunk: np.ndarray) -> None:
        counts[:] += np.bincount((chunk.astype(np.int64) - int(info.min)), minlength=counts.size)

    for_each_chunk(name, src, visit)
    present = np.flatnonzero(counts)
    return ValueCounts(present.astype(np.int64) + int(info.min), counts[present])


def float_range(name: str, src: VoxelSource) -> tuple[float, float, int]:
    """min, max over the finite values and the number of non-finite ones."""
    lo, hi, nonfinite = math.inf, -math.inf, 0

    def visit(chunk: np.ndarray) -> None:
        nonlocal lo, hi, nonfinite
        finite = chunk[np.isfinite(chunk)]
        nonfinite += chunk.size - finite.size
        if finite.size:
            lo, hi = min(lo, float(finite.min())), max(hi, float(finite.max()))

    for_each_chunk(name, src, visit)
    return (0.0, 0.0, nonfinite) if lo > hi else (lo, hi, nonfinite)


def _bin(values: np.ndarray, bins: int, lo: float, hi: float, weights: np.ndarray | None = None) -> np.ndarray:
    """numpy.histogram over [lo, hi]; a single-valued range puts everything in bin 0 (normalized value 0,
    as the renderer reads a zero span)."""
    if hi <= lo:
        out = np.zeros(bins, np.int64)
        out[0] = int(weights.sum()) if weights is not None else values.size
        return out
    counts, _ = np.histogram(values, bins=bins, range=(lo, hi), weights=weights)
    return np.rint(counts).astype(np.int64)  # float weights below 2^53 sum exactly


def float_histogram(name: str, src: VoxelSource, bins: int, lo: float, hi: float) -> np.ndarray:
    total = np.zeros(bins, np.int64)

    def visit(chunk: np.ndarray) -> None:
        total[:] += _bin(chunk[np.isfinite(chunk)], bins, lo, hi)

    for_each_chunk(name, src, visit)
    return total


# --- Cache
class HistogramCache:
    """Histograms per data set file; one computation at a time (bounded CPU and memory)."""

    def __init__(self) -> None:
        self._ints: OrderedDict[tuple, ValueCounts] = OrderedDict()
        self._ranges: OrderedDict[tuple, tuple[float, float, int]] = OrderedDict()
        self._floats: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()
        self.computed = 0        # passes over voxel data so far (tests read it)

    @staticmethod
    def _remember(cache: OrderedDict, key: tuple, value, limit: int):
        cache[key] = value
        cache.move_to_end(key)
        while len(cache) > limit:
            cache.popitem(last=False)
        return value

    def _counts(self, name: str, file: Path, bins: int) -> tuple[VoxelSource, np.ndarray, float, float, int]:
        """(source, counts, lo, hi, non-finite voxels), blocking."""
        with self._lock:
            src = source_of(name, file)
            return (src, *self._counts_of(name, src, bins))

    def _counts_of(self, name: str, src: VoxelSource, bins: int) -> tuple[np.ndarray, float, float, int]:
        key = src.key()
        if src.dtype.kind in "ui":
            vc = self._ints.get(key)
            if vc is None:
                self.computed += 1
                vc = self._remember(self._ints, key, value_counts(name, src), CACHED_DATASETS)
            self._ints.move_to_end(key)
            if vc.values.size == 0:
                return np.zeros(bins, np.int64), 0.0, 0.0, 0
            lo, hi = float(vc.values[0]), float(vc.values[-1])
            return _bin(vc.values.astype(np.float64), bins, lo, hi, vc.counts.astype(np.float64)), lo, hi, 0
        lo_hi = self._ranges.get(key)
        if lo_hi is None:
            self.computed += 1
            lo_hi = self._remember(self._ranges, key, float_range(name, src), CACHED_DATASETS)
        lo, hi, nonfinite = lo_hi
        counts = self._floats.get((key, bins))
        if counts is None:
            self.computed += 1
            counts = self._remember(self._floats, (key, bins), float_histogram(name, src, bins, lo, hi),
                                    CACHED_FLOAT_HISTOGRAMS)
        return counts, lo, hi, nonfinite

    async def histogram(self, catalog: DatasetCatalog, name: str, bins: int, log: bool) -> HistogramResponse:
        """`name` must be known to the catalog (the route checks): its last scan holds the file."""
        file = catalog._files[name]
        src, counts, lo, hi, nonfinite = await asyncio.to_thread(self._counts, name, file, bins)
        return HistogramResponse(
            dataset=name, dtype=src.dtype.newbyteorder("=").name, voxels=src.voxels, nonfinite=nonfinite,
            value_range=[lo, hi], bins=bins, bin_width=(hi - lo) / bins, counts=counts.tolist(),
            log_counts=np.log10(1.0 + counts).round(6).tolist() if log else None)


histograms = HistogramCache()    # the server's one cache (keys are file paths, so test apps can share it)

