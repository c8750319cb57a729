# quota.py: the disk the server's data sets take, bounded: the upload folder (settings.upload_dir)
# and the pool's decompression cache (settings.pool_cache_dir) together stay within
# settings.upload_quota_bytes, and nothing is written that the disk has no room for.
#
# An upload states what it will write (the stored raw file, a gzip payload's later cache entry,
# temporary copies) as soon as its header is read, before any of it is written: UploadRoom.need
# refuses it with 507 naming the quota or the free space. The quota counts what stays (stored
# files, cache entries, and whatever sits in the folders, temporaries of other uploads too);
# temporaries need free disk only. Cache entries are regenerable (the
# pool decompresses again on the next load), so they are given back first, least recently used
# first, before an upload is refused. Uploads being stored hold their bytes as reserved, so
# two at once cannot both take the last room.
from __future__ import annotations

import os
import re
import shutil
import threading
from dataclasses import dataclass
from pathlib import Path

from app.core.settings import Settings

# The pool's cache entry of a data set: NAME-SIZE-MTIME.raw, or its temporary .tmpPID
# (mpi_backend/src/distribution/home_slab.cpp, cache_entry_of).
CACHE_ENTRY_RE = re.compile(r"^(?P<name>.+)-[0-9]+--?[0-9]+\.raw(\.tmp[0-9]+)?$")
FREE_MARGIN_BYTES = 1 << 20  # left free on the upload folder's disk beyond what an upload writes


class QuotaError(Exception):
    """No room: `field` is the upload's form field, `message` names the limit (507)."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field
        self.message = message
        self.status = 507


@dataclass
class CacheEntry:
    path: Path
    name: str          # the data set it decompresses
    bytes: int
    used_at: float     # last access (atime, else mtime): least recently used first


def folder_bytes(folder: Path | None) -> int:
    """Bytes of the regular files under `folder` (0 if it does not exist)."""
    if folder is None:
        return 0
    total = 0
    for root, _, files in os.walk(folder):
        for name in files:
            try:
                total += os.lstat(os.path.join(root, name)).st_size
            except OSError:  # removed meanwhile
                pass
    return total


class DiskQuota:
    """Usage, room and cleanup of the upload folder and the pool's cache folder."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self._lock = threading.Lock()
        self._reserved = 0  # bytes promised to uploads being stored

    @property
    def limit(self) -> int:
        return self.settings.upload_quota_bytes

    def usage(self) -> int:
        """Bytes on disk now: uploads (temporaries included) and cache entries."""
        cache = self.settings.pool_cache_dir
        used = folder_bytes(self.settings.upload_dir)
        if cache is not None and cache != self.settings.upload_dir:
            used += sum(e.bytes for e in self.cache_entries())
        return used

    # --- the pool's cache
    def cache_entries(self) -> list[CacheEntry]:
        folder = self.settings.pool_cache_dir
        out: list[CacheEntry] = []
        if folder is None:
            return out
        try:
            files = list(os.scandir(folder))
        except OSError:
            return out
        for entry in files:
            m = CACHE_ENTRY_RE.match(entry.name)
            if not m or not entry.is_file(follow_symlinks=False):
                continue
            try:
                st = entry.stat(follow_symlinks=False)
            except OSError:
                continue
            out.append(CacheEntry(Path(entry.path), m.group("name"), st.st_size, max(st.st_atime, st.st_mtime)))
        return out

    def remove_cache_of(self, name: str) -> int:
        """Removes the cache entries of data set `name`; returns the bytes freed."""
        return self._remove([e for e in self.cache_entries() if e.name == name])

    def trim_cache(self, wanted: int) -> int:
        """Removes cache entries, least recently used first, until `wanted` bytes are freed or none are
        left; returns the bytes freed."""
        freed = 0
        for entry in sorted(self.cache_entries(), key=lambda e: e.used_at):
            if freed >= wanted:
                break
            freed += self._remove([entry])
        return freed

    @staticmethod
    def _remove(entries: list[CacheEntry]) -> int:
        freed = 0
        for entry in entries:
            try:
                entry.path.unlink()
                freed += entry.bytes
            except FileNotFoundError:
                pass
        return freed

    # --- room for an upload
    def room(self) -> "UploadRoom":
        """The room of one upload: what it asks for stays reserved until UploadRoom.close()."""
        return UploadRoom(self)

    def _release(self, room: "UploadRoom") -> None:
        with self._lock:
            self._reserved -= room.reserved
            room.reserved = 0

    def _take(self, room: "UploadRoom", stored: int, temp: int, cache: int, field: str) -> None:
        # The quota counts what stays (stored files and cache entries); temporaries only need the disk.
        need = stored + cache
        with self._lock:
            over = self.usage() + self._reserved + need - self.limit
            if over > 0:
                over -= self.trim_cache(over)
            if over > 0:
                used = self.usage() + self._reserved
                raise QuotaError(field, f"the upload would keep {need} bytes on disk ({stored} stored, {cache} for the "
                                        f"pool's decompression cache); {used} of the {self.limit} bytes of the upload "
                                        f"quota are in use (settings.upload_quota_bytes; DELETE /datasets/{{name}} "
                                        f"frees uploads)")
            folder = self.settings.upload_dir
            folder.mkdir(parents=True, exist_ok=True)
            cache_dir = self.settings.pool_cache_dir
            disk_need = stored + temp + (cache if cache_dir is not None and _same_device(cache_dir, folder) else 0)
            free = shutil.disk_usage(folder).free - self._reserved
            if disk_need + FREE_MARGIN_BYTES > free:
                raise QuotaError(field, f"the upload needs {disk_need} bytes of disk ({stored} stored, {temp} "
                                        f"temporary), the upload folder's disk has {max(free, 0)} bytes free")
            self._reserved += need
            room.reserved += need


class UploadRoom:
    """What one upload has been granted so far (UploadRoom.need adds to it)."""

    def __init__(self, quota: DiskQuota):
        self.quota = quota
        self.reserved = 0

    def need(self, stored: int, temp: int = 0, cache: int = 0, field: str = "file") -> None:
        """Grants `stored` bytes kept in the upload folder, `temp` bytes written there while storing, and
        `cache` bytes the pool's decompression cache will take for it; raises QuotaError (507) when they
        do not fit the quota or the disk."""
        self.quota._take(self, stored, temp, cache, field)

    def close(self) -> None:
        """The upload is stored (its files now count as used) or failed: its reservation ends."""
        self.quota._release(self)


def _same_device(a: Path, b: Path) -> bool:
    try:
        return _existing(a).stat().st_dev == _existing(b).stat().st_dev
    except OSError:
        return False


def _existing(path: Path) -> Path:
    """`path`, or its nearest existing parent (a folder not made yet lives on its parent's disk)."""
    while not path.exists() and path.parent != path:
        path = path.parent
    return path
