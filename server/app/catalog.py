# catalog.py: the data sets the pool can load: NAME.json sidecars (raw data) and NAME.nrrd files in the data folders.
#
# Scans are plain file-system work, so they run in a worker thread; the result is
# cached for a moment. Every render checks its data set name: `exists` answers that from
# the last scan plus one stat of the file, so a render never waits for a rescan (which
# reads every sidecar) unless the name is new.
from __future__ import annotations

import asyncio
import time
from pathlib import Path

from app import json_depth
from app.core.settings import Settings
from app.models import DatasetInfo
from app.request_schema import dataset_name_error

CACHE_S = 1.0                    # a scan is reused this long
MAX_SIDECAR_BYTES = 1 << 20      # larger .json files are not sidecars


def read_sidecar(path: Path) -> dict | None:
    """The sidecar's JSON if `path` looks like a volume sidecar (file, dims, dtype), else None."""
    try:
        if path.stat().st_size > MAX_SIDECAR_BYTES:
            return None
        meta = json_depth.loads(path.read_bytes())  # nested too deep is not a sidecar either
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or not {"file", "dims", "dtype"} <= meta.keys():
        return None
    return meta


def _nrrd_info(path: Path) -> dict:
    try:
        import nrrd  # pynrrd
        header = nrrd.read_header(str(path))
    except Exception:  # noqa: BLE001 - an unreadable header just gives an entry without details
        return {}
    sizes = header.get("sizes")
    return {"dims": [int(s) for s in sizes] if sizes is not None else None, "dtype": str(header.get("type"))}


class DatasetCatalog:
    """Lists and finds data sets; uploads go to settings.upload_dir, which is searched last."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self._cache: tuple[float, dict[str, DatasetInfo]] | None = None
        self._files: dict[str, Path] = {}  # name -> the sidecar or .nrrd file the last scan found
        self._seen: dict[str, float] = {}  # name -> when exists() last saw its file (monotonic)

    def scan(self) -> dict[str, DatasetInfo]:
        """name -> info over every data folder; the first folder that has a name wins (as for the pool)."""
        found: dict[str, DatasetInfo] = {}
        files: dict[str, Path] = {}
        for folder in self.settings.pool_data_dirs:
            origin = "uploaded" if folder == self.settings.upload_dir else "bundled"
            try:
                entries = sorted(folder.iterdir())
            except OSError:
                continue
            for path in entries:
                if len(found) >= self.settings.max_datasets_listed:
                    break
                name = path.stem
                if name in found or dataset_name_error(name) is not None or not path.is_file():
                    continue
                if path.suffix == ".json":
                    meta = read_sidecar(path)
                    if meta is None:
                        continue
                    data = path.parent / str(meta.get("file", ""))
                    found[name] = DatasetInfo(
                        name=name, format="raw", origin=origin, dims=_ints(meta.get("dims")), dtype=str(meta.get("dtype")),
                        spacing=_floats(meta.get("spacing")), value_range=_floats(meta.get("value_range"), 2),
                        bytes=data.stat().st_size if data.is_file() else None,
                        description=_short(meta.get("description")))
                elif path.suffix == ".nrrd":
                    extra = _nrrd_info(path)
                    found[name] = DatasetInfo(name=name, format="nrrd", origin=origin, dims=extra.get("dims"),
                                              dtype=extra.get("dtype"), bytes=path.stat().st_size)
                else:
                    continue
                files[name] = path
        self._cache = (time.monotonic(), found)
        self._files = files
        return found

    async def all(self, fresh: bool = False) -> dict[str, DatasetInfo]:
        if not fresh and self._cache and time.monotonic() - self._cache[0] < CACHE_S:
            return self._cache[1]
        return await asyncio.to_thread(self.scan)

    async def find(self, name: str) -> DatasetInfo | None:
        found = await self.all()
        if name not in found:  # maybe uploaded a moment ago
            found = await self.all(fresh=True)
        return found.get(name)

    async def exists(self, name: str) -> bool:
        """Whether `name` is a data set, for the per-render check: a name the last scan found whose file
        is still there, without a rescan; anything else goes through find(). A file seen there within CACHE_S
        (as long as a scan is reused) is not looked at again: a stat per render was 2% of the server's time at
        8 clients (py-spy)."""
        now = time.monotonic()
        if now - self._seen.get(name, -CACHE_S) < CACHE_S:
            return True
        path = self._files.get(name)
        if path is not None and path.is_file():
            self._seen[name] = now
            return True
        self._seen.pop(name, None)
        if await self.find(name) is None:
            return False
        self._seen[name] = now  # a scan found its file just now
        return True

    def invalidate(self) -> None:
        self._cache = None
        self._seen.clear()


def _ints(value) -> list[int] | None:
    try:
        return [int(v) for v in value] if isinstance(value, list) else None
    except (TypeError, ValueError):
        return None


def _floats(value, n: int = 3) -> list[float] | None:
    try:
        return [float(v) for v in value] if isinstance(value, list) and len(value) == n else None
    except (TypeError, ValueError):
        return None


def _short(text) -> str | None:
    if not isinstance(text, str):
        return None
    return text if len(text) <= 200 else text[:197] + "..."
