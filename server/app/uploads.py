# uploads.py: turns an uploaded volume (raw + JSON sidecar, NRRD, NIfTI) into a raw + JSON
# sidecar data set in the server's upload folder, under a name the server chooses.
#
# Everything here is blocking file and numpy work: callers run it in a worker thread.
# Nothing from the client becomes a path: the stored files are NAME.json and
# NAME.<dtype>.raw[.gz] in settings.upload_dir, NAME checked against the protocol's
# data set name pattern and made unique over every data folder.
from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import time
import zlib
from pathlib import Path
from typing import Any, BinaryIO, Literal, Protocol

import numpy as np

from app import json_depth
from app.request_schema import dataset_name_error

UploadFormat = Literal["raw", "nrrd", "nifti"]
MAX_AXIS = 8192                  # voxels per axis (the pool's max_volume_axis)
CHUNK = 1 << 20                  # bytes per read while validating
MAX_SIDECAR_BYTES = 1 << 20      # a JSON sidecar larger than this is refused
DTYPES = {"uint8": "uint8", "u8": "uint8", "uint16": "uint16", "u16": "uint16", "int16": "int16", "i16": "int16",
          "float32": "float32", "f32": "float32"}  # accepted sidecar names -> numpy name
SHORT = {"uint8": "u8", "uint16": "u16", "int16": "i16", "float32": "f32"}  # file name part
SIDECAR_KEYS_KEPT = ("description", "license", "orientation", "axis_order")  # free text kept from a client sidecar


NO_FINITE_VALUE = ("the volume has no finite value (every voxel is NaN or infinite): its value range, which the "
                   "transfer functions are defined over, does not exist")


class Room(Protocol):
    """Disk room for an upload (app/quota.py UploadRoom): asked for before anything is written."""

    def need(self, stored: int, temp: int = 0, cache: int = 0, field: str = "file") -> None: ...


def stored_files(folder: Path, name: str) -> list[Path]:
    """The files data set `name` is stored as in the upload folder: NAME.json and NAME.<dtype>.raw[.gz]
    (the names this module writes; a data set "a" never matches "a.b"'s files)."""
    payload = re.compile(re.escape(name) + r"\.(" + "|".join(SHORT.values()) + r")\.raw(\.gz)?")
    try:
        files = list(folder.iterdir())
    except OSError:
        return []
    return [p for p in files if p.name == f"{name}.json" or payload.fullmatch(p.name)]


def _stored_itemsize(dtype: np.dtype, field: str) -> int:
    """Bytes per voxel once stored (_normalize's conversion)."""
    return _normalize(np.zeros(0, dtype), field)[0].dtype.itemsize


class UploadError(Exception):
    """A bad upload; `field` names the form field (name, file, sidecar, format)."""

    def __init__(self, field: str, message: str, status: int = 422):
        super().__init__(message)
        self.field = field
        self.message = message
        self.status = status


# --- Names
def has_path(name: str) -> bool:
    return "/" in name or "\\" in name or name in (".", "..") or "\x00" in name


def base_name(name: str | None, filename: str | None) -> str:
    """The data set name asked for: `name` if given (checked), else derived from the file's name."""
    if name:
        if has_path(name):
            raise UploadError("name", f"name must be a plain data set name, not a path: got {name!r}")
        refusal = dataset_name_error(name)  # the pool's rule, from proto/schema/request.json
        if refusal is not None:
            raise UploadError("name", f"name {refusal}")
        return name
    if filename and has_path(filename):
        raise UploadError("file", f"the file name must not contain a path: got {filename!r}")
    stem = (filename or "upload").lower()
    for ext in (".gz", ".nii", ".nrrd", ".nhdr", ".raw", ".json", ".bin", ".u8", ".u16", ".i16", ".f32"):
        stem = stem.removesuffix(ext)
    stem = re.sub(r"[^a-z0-9_.-]+", "-", stem)
    stem = re.sub(r"\.{2,}", ".", stem)[:100].strip("-._") or "upload"  # single dots between parts, as names need
    return stem if dataset_name_error(stem) is None else "upload"


def unique_name(base: str, taken: set[str]) -> str:
    if base not in taken:
        return base
    for n in range(2, 10000):
        candidate = f"{base[:120]}-{n}"
        if candidate not in taken:
            return candidate
    raise UploadError("name", f"too many data sets named {base!r}", status=409)


# --- Formats
def detect_format(head: bytes) -> UploadFormat | None:
    """NRRD and NIfTI-1/2 by their magic, also gzip-compressed; None for anything else (raw data)."""
    if head[:2] == b"\x1f\x8b":
        try:
            head = zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(head, 1024)
        except zlib.error:
            return None
    if head.startswith(b"NRRD"):
        return "nrrd"
    if len(head) >= 348 and head[344:348] in (b"n+1\x00", b"ni1\x00"):
        return "nifti"
    if len(head) >= 8 and head[4:8] in (b"n+2\x00", b"ni2\x00"):
        return "nifti"
    return None


def _check_dims(dims: Any, field: str, max_voxels: int) -> list[int]:
    if (not isinstance(dims, (list, tuple)) or len(dims) != 3
            or any(isinstance(d, bool) or not isinstance(d, (int, np.integer)) for d in dims)):
        raise UploadError(field, f"dims must be 3 integers [x, y, z], got {dims!r}")
    dims = [int(d) for d in dims]
    for axis, d in zip("xyz", dims):
        if not 1 <= d <= MAX_AXIS:
            raise UploadError(field, f"dims: axis {axis} has {d} voxels; each axis must be in [1, {MAX_AXIS}]")
    voxels = dims[0] * dims[1] * dims[2]
    if voxels > max_voxels:
        raise UploadError(field, f"dims {dims[0]}x{dims[1]}x{dims[2]} give {voxels} voxels, over the limit of "
                                 f"{max_voxels} (settings.max_voxels)", status=413)
    return dims


def _check_bytes(declared: int, field: str, what: str, max_bytes: int | None) -> None:
    """The volume's declared (uncompressed) size against the limit, before anything is allocated or inflated."""
    if max_bytes is not None and declared > max_bytes:
        raise UploadError(field, f"{what} declares {declared} bytes of voxels, over the limit of {max_bytes} bytes "
                                 f"(settings.max_upload_bytes)", status=413)


def inflate_bounded(src: BinaryIO, out: BinaryIO, limit: int, field: str = "file", what: str = "the gzip stream",
                    gz: bool = True) -> int:
    """Streams `src` (gzip, or bzip2 with gz False) into `out`, never more than `limit` bytes: a stream that
    inflates further is refused as soon as it passes the limit (a decompression bomb costs one chunk)."""
    import bz2

    inflater = zlib.decompressobj(16 + zlib.MAX_WBITS) if gz else bz2.BZ2Decompressor()
    total = 0
    try:
        while True:
            block = src.read(CHUNK)
            if not block:
                break
            while block:
                data = inflater.decompress(block, CHUNK)
                block = inflater.unconsumed_tail if gz else b""
                total += len(data)
                if total > limit:
                    raise UploadError(field, f"{what} inflates to more than the {limit} bytes its header declares")
                out.write(data)
                if not gz:  # BZ2Decompressor keeps its own buffer: drain it
                    while not inflater.eof and inflater.needs_input is False:
                        data = inflater.decompress(b"", CHUNK)
                        total += len(data)
                        if total > limit:
                            raise UploadError(field, f"{what} inflates to more than the {limit} bytes its header declares")
                        out.write(data)
            if inflater.eof:
                break
    except (zlib.error, OSError, EOFError) as e:
        raise UploadError(field, f"{what} is not valid compressed data ({type(e).__name__})") from None
    if not inflater.eof:
        raise UploadError(field, f"{what} is truncated")
    return total


def _check_spacing(spacing: Any, field: str) -> list[float]:
    if spacing is None:
        return [1.0, 1.0, 1.0]
    if (not isinstance(spacing, (list, tuple)) or len(spacing) != 3
            or any(isinstance(s, bool) or not isinstance(s, (int, float, np.floating, np.integer)) for s in spacing)):
        raise UploadError(field, f"spacing must be 3 numbers [sx, sy, sz], got {spacing!r}")
    out = [float(s) for s in spacing]
    if any(not math.isfinite(s) or s <= 0 for s in out):
        raise UploadError(field, f"spacing must be finite and > 0, got {out}")
    return out


def parse_sidecar(raw: bytes, max_voxels: int, max_bytes: int | None = None) -> dict[str, Any]:
    """A client's JSON sidecar, checked; returns the normalized fields (without `file`)."""
    if len(raw) > MAX_SIDECAR_BYTES:
        raise UploadError("sidecar", f"the sidecar must be at most {MAX_SIDECAR_BYTES} bytes")
    try:
        meta = json_depth.loads(raw)
    except json_depth.JsonTooDeep as e:
        raise UploadError("sidecar" + (f".{e.field}" if e.field else ""), f"the sidecar: {e.message}") from None
    except ValueError as e:
        raise UploadError("sidecar", f"the sidecar is not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise UploadError("sidecar", "the sidecar must be a JSON object")
    if "dims" not in meta:
        raise UploadError("sidecar.dims", "sidecar.dims is required")
    dims = _check_dims(meta["dims"], "sidecar.dims", max_voxels)
    dtype = DTYPES.get(str(meta.get("dtype")))
    if dtype is None:
        raise UploadError("sidecar.dtype", f"sidecar.dtype must be one of uint8, uint16, int16, float32, got {meta.get('dtype')!r}")
    endianness = meta.get("endianness", "little")
    if endianness not in ("little", "big"):
        raise UploadError("sidecar.endianness", f'sidecar.endianness must be "little" or "big", got {endianness!r}')
    compression = str(meta.get("compression") or "none").lower()
    if compression in ("gz",):
        compression = "gzip"
    if compression in ("raw", ""):
        compression = "none"
    if compression not in ("gzip", "none"):
        raise UploadError("sidecar.compression", f'sidecar.compression must be "gzip" or "none", got {compression!r}')
    _check_bytes(dims[0] * dims[1] * dims[2] * np.dtype(dtype).itemsize, "sidecar.dims", "the sidecar", max_bytes)
    out = {"dims": dims, "dtype": dtype, "endianness": endianness,
           "spacing": _check_spacing(meta.get("spacing"), "sidecar.spacing"), "compression": compression}
    for key in SIDECAR_KEYS_KEPT:
        if isinstance(meta.get(key), str):
            out[key] = meta[key][:2000]
    return out


def _scan_payload(src: BinaryIO, gz: bool, expected: int, dtype: np.dtype) -> tuple[float, float]:
    """Reads the (maybe gzip) payload, checks it has exactly `expected` bytes, returns its value range."""
    inflater = zlib.decompressobj(16 + zlib.MAX_WBITS) if gz else None
    total = 0
    carry = b""
    lo, hi = math.inf, -math.inf
    item = dtype.itemsize

    def feed(data: bytes) -> None:
        nonlocal total, carry, lo, hi
        total += len(data)
        if total > expected:
            raise UploadError("file", f"payload larger than expected: the dims and dtype call for {expected} bytes, "
                                      f"the file has more; the dims do not match the data")
        data = carry + data
        cut = len(data) - len(data) % item
        carry = data[cut:]
        if cut:
            values = np.frombuffer(data[:cut], dtype)
            if values.dtype.kind == "f":
                values = values[np.isfinite(values)]
            if values.size:
                lo, hi = min(lo, float(values.min())), max(hi, float(values.max()))

    while True:
        block = src.read(CHUNK)
        if not block:
            break
        if inflater is None:
            feed(block)
            continue
        try:
            data = inflater.decompress(block, CHUNK)
            feed(data)
            while inflater.unconsumed_tail:
                feed(inflater.decompress(inflater.unconsumed_tail, CHUNK))
            if inflater.eof and inflater.unused_data:
                raise UploadError("file", "the gzip stream has trailing data (a multi-member gzip is not supported)")
        except zlib.error as e:
            raise UploadError("file", f"the file is not valid gzip data: {e}") from None
    if inflater is not None and not inflater.eof:
        raise UploadError("file", "the gzip stream is truncated")
    if total < expected:
        raise UploadError("file", f"truncated payload: the dims and dtype call for {expected} bytes, got {total}")
    if lo > hi:  # every value was NaN or infinite (integers always have a range)
        raise UploadError("file", NO_FINITE_VALUE)
    return lo, hi


def _write_atomic(path: Path, data_writer) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            data_writer(f)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _write_sidecar(dest: Path, name: str, meta: dict[str, Any]) -> dict[str, Any]:
    text = json.dumps(meta, indent=2).encode()
    _write_atomic(dest / f"{name}.json", lambda f: f.write(text))
    return meta


def store_raw(sidecar: bytes, data: BinaryIO, dest: Path, name: str, max_voxels: int,
              max_bytes: int | None = None, room: Room | None = None) -> dict[str, Any]:
    """Raw voxels + a client sidecar -> NAME.<dtype>.raw[.gz] + NAME.json (the file name is the server's)."""
    meta = parse_sidecar(sidecar, max_voxels, max_bytes)
    dims, dtype = meta["dims"], np.dtype(meta["dtype"]).newbyteorder("<" if meta["endianness"] == "little" else ">")
    expected = dims[0] * dims[1] * dims[2] * dtype.itemsize
    gz = meta["compression"] == "gzip"
    if room is not None:  # the payload as received; a gzip one is decompressed into the pool's cache at load
        size = data.seek(0, os.SEEK_END)
        data.seek(0)
        room.need(stored=size, cache=expected if gz else 0)
    lo, hi = _scan_payload(data, gz, expected, dtype)
    data.seek(0)
    file_name = f"{name}.{SHORT[meta['dtype']]}.raw" + (".gz" if gz else "")
    _write_atomic(dest / file_name, lambda f: shutil.copyfileobj(data, f, CHUNK))
    out = {"file": file_name, "dims": dims, "dtype": meta["dtype"], "endianness": meta["endianness"],
           "spacing": meta["spacing"], "compression": meta["compression"], "uncompressed_bytes": expected,
           "value_range": [lo, hi], "source": f"uploaded to the Shearwater server {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())} (raw + JSON)"}
    for key in SIDECAR_KEYS_KEPT:
        if key in meta:
            out[key] = meta[key]
    return _write_sidecar(dest, name, out)


def _normalize(array: np.ndarray, field: str) -> tuple[np.ndarray, str | None]:
    """A dtype the pool reads (uint8, uint16, int16, float32), and a note if it had to convert."""
    kind, size = array.dtype.kind, array.dtype.itemsize
    if array.dtype == np.bool_:
        return array.astype(np.uint8), "converted from bool to uint8"
    if (kind, size) in (("u", 1), ("u", 2), ("i", 2)) or (kind == "f" and size == 4):
        return array.astype(array.dtype.newbyteorder("<"), copy=False), None
    if kind == "i" and size == 1:
        return array.astype(np.int16), "converted from int8 to int16"
    if kind in "uif":
        return array.astype(np.float32), f"converted from {array.dtype.name} to float32"
    raise UploadError(field, f"voxel type {array.dtype} is not supported (use an integer or floating-point volume)")


def write_volume(array_xyz: np.ndarray, spacing: list[float], dest: Path, name: str, origin: str,
                 derived: list[str]) -> dict[str, Any]:
    """`array_xyz` indexed [x, y, z] -> NAME.<dtype>.raw (x fastest) + NAME.json."""
    array, note = _normalize(array_xyz, "file")
    if note:
        derived.append(note)
    finite = array[np.isfinite(array)] if array.dtype.kind == "f" else array
    if not finite.size:
        raise UploadError("file", NO_FINITE_VALUE)
    lo, hi = float(finite.min()), float(finite.max())
    dtype_name = array.dtype.newbyteorder("=").name
    file_name = f"{name}.{SHORT[dtype_name]}.raw"
    raw = np.asfortranarray(array).tobytes(order="F")  # x fastest, then y, then z
    _write_atomic(dest / file_name, lambda f: f.write(raw))
    meta = {"file": file_name, "dims": [int(d) for d in array.shape], "dtype": dtype_name, "endianness": "little",
            "spacing": spacing, "compression": "none", "uncompressed_bytes": len(raw), "value_range": [lo, hi],
            "source": f"uploaded to the Shearwater server {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())} ({origin})"}
    if derived:
        meta["derived"] = "; ".join(derived)
    return _write_sidecar(dest, name, meta)


NRRD_HEADER_MAX = 1 << 20  # bytes of NRRD header text at most


def _nrrd_data_offset(src: Path) -> int:
    """Where an attached NRRD's data starts: after the first empty line of its header."""
    with open(src, "rb") as f:
        head = f.read(NRRD_HEADER_MAX)
    ends = [i + n for i, n in ((head.find(b"\n\n"), 2), (head.find(b"\n\r\n"), 3)) if i >= 0]
    if not ends:
        raise UploadError("file", f"the NRRD header has no end (an empty line) within {NRRD_HEADER_MAX} bytes")
    return min(ends)


def store_nrrd(src: Path, dest: Path, name: str, max_voxels: int, max_bytes: int | None = None,
               room: Room | None = None) -> dict[str, Any]:
    """An NRRD file, validated with pynrrd, stored as raw + JSON. The header's sizes and type are checked
    against the bytes received and the limits first; compressed data is inflated into a raw NRRD with
    a byte limit (the declared size) before pynrrd reads it."""
    import nrrd
    from nrrd.reader import _determine_datatype

    try:
        header = nrrd.read_header(str(src))
    except Exception as e:  # noqa: BLE001 - pynrrd raises several types
        raise UploadError("file", f"not a valid NRRD header ({type(e).__name__})") from None
    if int(header.get("dimension", 0)) != 3:
        raise UploadError("file", f"the NRRD must be 3-dimensional, got dimension {header.get('dimension')}")
    dims = _check_dims(list(header.get("sizes", [])), "file", max_voxels)
    if "data file" in header or "datafile" in header:
        raise UploadError("file", "a detached NRRD (data file: ...) cannot be uploaded; attach the data")
    try:
        itemsize = _determine_datatype(header).itemsize
    except Exception as e:  # noqa: BLE001
        raise UploadError("file", f"the NRRD type is not supported ({type(e).__name__})") from None
    declared = dims[0] * dims[1] * dims[2] * itemsize
    _check_bytes(declared, "file", "the NRRD header", max_bytes)
    offset = _nrrd_data_offset(src)
    encoding = str(header.get("encoding", "raw")).lower()
    skip = max(int(header.get("byte skip", 0) or 0), 0)
    if room is not None:  # the stored raw file, and the inflated copy pynrrd reads
        stored = dims[0] * dims[1] * dims[2] * _stored_itemsize(_determine_datatype(header), "file")
        room.need(stored=stored, temp=0 if encoding == "raw" else offset + skip + declared)
    with tempfile.TemporaryDirectory(dir=dest) as tmp:
        readable = src
        if encoding == "raw":
            have = src.stat().st_size - offset - skip
            if have < declared:
                raise UploadError("file", f"truncated NRRD data: the header declares {declared} bytes, the file has {have}")
        elif encoding in ("gzip", "gz", "bzip2", "bz2"):
            readable = Path(tmp) / "volume.nrrd"
            with open(src, "rb") as f, open(readable, "wb") as out:
                text = f.read(offset).decode("latin-1")
                text = re.sub(r"(?im)^encoding:.*$", "encoding: raw", text, count=1)
                out.write(text.encode("latin-1"))
                f.seek(offset)
                got = inflate_bounded(f, out, declared + skip, "file", "the NRRD data", gz=encoding.startswith("g"))
            if got < declared + skip:
                raise UploadError("file", f"truncated NRRD data: the header declares {declared} bytes, it inflates to {got - skip}")
        try:
            data, header = nrrd.read(str(readable), index_order="F")  # data[x, y, z]
        except Exception as e:  # noqa: BLE001
            raise UploadError("file", f"cannot read the NRRD data ({type(e).__name__})") from None
    if "spacings" in header:
        spacing = [float(s) for s in header["spacings"]]
    elif "space directions" in header:
        spacing = [float(np.linalg.norm(v)) for v in np.asarray(header["space directions"], dtype=float)]
    else:
        spacing = [1.0, 1.0, 1.0]
    return write_volume(data, _check_spacing(spacing, "file"), dest, name, "NRRD", [])


NIFTI1_HEADER, NIFTI2_HEADER = 348, 540  # header sizes (sizeof_hdr)


def nifti_header(head: bytes):
    """The NIfTI-1 or -2 header at the start of `head` (uncompressed), parsed by nibabel without reading data."""
    import io

    import nibabel as nib

    for cls, size in ((nib.Nifti1Header, NIFTI1_HEADER), (nib.Nifti2Header, NIFTI2_HEADER)):
        if len(head) < size:
            continue
        for order in ("<", ">"):
            if int.from_bytes(head[:4], "little" if order == "<" else "big") == size:
                try:
                    return cls.from_fileobj(io.BytesIO(head[:size]))
                except Exception:  # noqa: BLE001 - nibabel raises several types
                    break
    raise UploadError("file", "not a valid NIfTI file: its header cannot be read")


def store_nifti(src: Path, dest: Path, name: str, max_voxels: int, max_bytes: int | None = None,
                room: Room | None = None) -> dict[str, Any]:
    """A NIfTI-1/2 file (.nii or .nii.gz), read with nibabel, stored as raw + JSON. The header's shape and
    type are checked against the limits and the bytes received before nibabel reads a voxel; a .nii.gz
    is inflated first, never beyond the size its header declares."""
    import nibabel as nib

    with open(src, "rb") as f:
        head = f.read(4096)
    gz = head[:2] == b"\x1f\x8b"
    try:
        head = zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(head, NIFTI2_HEADER) if gz else head[:NIFTI2_HEADER]
    except zlib.error:
        raise UploadError("file", "not a valid NIfTI file: the gzip stream cannot be read") from None
    hdr = nifti_header(head)
    shape = tuple(int(s) for s in hdr.get_data_shape())
    if len(shape) == 4 and shape[3] == 1:
        shape = shape[:3]
    if len(shape) != 3:
        raise UploadError("file", f"the NIfTI image must be a 3-D volume, got shape {shape}")
    dims = _check_dims(list(shape), "file", max_voxels)
    try:
        itemsize = hdr.get_data_dtype().itemsize
    except Exception:  # noqa: BLE001
        raise UploadError("file", "the NIfTI voxel type is not supported") from None
    declared = dims[0] * dims[1] * dims[2] * itemsize
    _check_bytes(declared, "file", "the NIfTI header", max_bytes)
    offset = int(hdr.get_data_offset())
    if room is not None:  # the stored raw file (float32 when scaled), and a .nii.gz's inflated copy
        slope, inter = hdr.get_slope_inter()
        scaled = (slope is not None and slope == slope and slope != 1) or (inter is not None and inter == inter and inter != 0)
        itemsize = 4 if scaled else _stored_itemsize(hdr.get_data_dtype(), "file")
        room.need(stored=dims[0] * dims[1] * dims[2] * itemsize, temp=offset + declared if gz else 0)
    with tempfile.TemporaryDirectory(dir=dest) as tmp:
        link = Path(tmp) / "volume.nii"  # nibabel picks the reader by extension
        if gz:
            with open(src, "rb") as f, open(link, "wb") as out:
                got = inflate_bounded(f, out, offset + declared, "file", "the NIfTI file")
        else:
            got = src.stat().st_size
            os.link(src, link) if src.stat().st_dev == Path(tmp).stat().st_dev else shutil.copyfile(src, link)
        if got < offset + declared:
            raise UploadError("file", f"truncated NIfTI data: the header declares {declared} bytes of voxels after "
                                      f"byte {offset}, the file has {max(got - offset, 0)}")
        try:
            img = nib.load(str(link))
        except Exception as e:  # noqa: BLE001
            raise UploadError("file", f"not a valid NIfTI file ({type(e).__name__})") from None
        slope, inter = img.dataobj.slope, img.dataobj.inter
        try:
            if (slope not in (None, 1) and not (isinstance(slope, float) and math.isnan(slope))) or inter not in (None, 0):
                data = np.asarray(img.get_fdata(dtype=np.float32))
                derived = [f"NIfTI scaling applied (slope {slope}, intercept {inter})"]
            else:
                data = np.asarray(img.dataobj)
                derived = []
        except Exception as e:  # noqa: BLE001 - truncated data and the like
            raise UploadError("file", f"cannot read the NIfTI data ({type(e).__name__})") from None
        data = data.reshape(shape, order="F") if data.ndim != 3 else data
        spacing = [abs(float(z)) or 1.0 for z in img.header.get_zooms()[:3]]
        return write_volume(data, _check_spacing(spacing, "file"), dest, name, "NIfTI", derived)
