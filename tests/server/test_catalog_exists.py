# test_catalog_exists.py: DatasetCatalog.exists, the per-render check, looks at a data set's file at most once per
# CACHE_S, and still finds a removed file missing after that (or at once after invalidate()).
from __future__ import annotations

import json
import time
from pathlib import Path

from app import catalog as catalog_module
from app.catalog import DatasetCatalog
from app.core.settings import Settings


def make(tmp_path: Path) -> tuple[DatasetCatalog, Path]:
    d = tmp_path / "d"
    d.mkdir()
    (d / "tiny.raw").write_bytes(bytes(8))
    side = d / "tiny.json"
    side.write_text(json.dumps({"file": "tiny.raw", "dims": [2, 2, 2], "dtype": "uint8", "spacing": [1, 1, 1]}))
    s = Settings(ranks=1, data_dirs=[d], upload_dir=tmp_path / "u", pool_endpoint=f"ipc://{tmp_path}/pool.sock")
    return DatasetCatalog(s), side


async def test_exists_stats_a_file_once_per_cache_period_and_sees_it_gone_after(tmp_path, monkeypatch):
    cat, side = make(tmp_path)
    assert await cat.exists("tiny") and not await cat.exists("other")
    stats = []
    real_is_file = Path.is_file
    monkeypatch.setattr(Path, "is_file", lambda self: stats.append(self) or real_is_file(self))
    for _ in range(5):
        assert await cat.exists("tiny")
    assert stats == []  # seen a moment ago: no stat per render
    side.unlink()
    assert await cat.exists("tiny")  # within CACHE_S, as a reused scan would say
    monkeypatch.setattr(catalog_module, "CACHE_S", 0.05)
    time.sleep(0.06)
    assert not await cat.exists("tiny")  # looked again: gone (and the rescan agrees)
    assert stats and stats[0].name == "tiny.json"


async def test_invalidate_forgets_what_exists_saw(tmp_path):
    cat, side = make(tmp_path)
    assert await cat.exists("tiny")
    side.unlink()
    cat.invalidate()
    assert not await cat.exists("tiny")
