# test_settings.py: the Settings class (environment, config file, paths) and the mpirun command it gives.
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from app.core.settings import REPO_ROOT, Settings
from app.supervisor import pool_command


def test_defaults():
    s = Settings(_env_file=None)
    assert s.host == "127.0.0.1" and s.port == 8000
    assert s.ranks == (os.cpu_count() or 1)
    assert s.data_dirs == [REPO_ROOT / "data"] and s.upload_dir == REPO_ROOT / "var/datasets"
    assert s.pool_endpoint == f"ipc://{s.runtime_dir}/pool.sock" and s.bind_endpoint == s.pool_endpoint  # per port
    assert s.access_log is False  # a line per request cost ~0.1 ms of every render


def test_environment(monkeypatch):
    monkeypatch.setenv("SHEARWATER_PORT", "8123")
    monkeypatch.setenv("SHEARWATER_RANKS", "3")
    monkeypatch.setenv("SHEARWATER_DATA_DIRS", '["/srv/a", "rel"]')
    monkeypatch.setenv("SHEARWATER_POOL_BIND_ENDPOINT", "tcp://0.0.0.0:5555")
    s = Settings()
    assert s.port == 8123 and s.ranks == 3
    assert s.data_dirs == [Path("/srv/a"), REPO_ROOT / "rel"]  # relative paths are the repository's
    assert s.bind_endpoint == "tcp://0.0.0.0:5555"


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_config_file(monkeypatch, tmp_path, suffix):
    path = tmp_path / f"shearwater{suffix}"
    if suffix == ".toml":
        path.write_text('port = 9001\nranks = 4\nmax_upload_bytes = 1000\n')
    else:
        path.write_text(json.dumps({"port": 9001, "ranks": 4, "max_upload_bytes": 1000}))
    monkeypatch.setenv("SHEARWATER_CONFIG", str(path))
    monkeypatch.setenv("SHEARWATER_RANKS", "5")     # the environment wins over the file
    s = Settings()
    assert s.port == 9001 and s.ranks == 5 and s.max_upload_bytes == 1000


def test_bad_values_are_refused(monkeypatch):
    monkeypatch.setenv("SHEARWATER_PORT", "0")
    with pytest.raises(ValueError, match="port"):
        Settings()


def test_unknown_config_key_is_refused(monkeypatch, tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("prot = 1\n")
    monkeypatch.setenv("SHEARWATER_CONFIG", str(path))
    with pytest.raises(ValueError, match="prot"):
        Settings()


def test_pool_command(tmp_path):
    s = Settings(ranks=2, data_dirs=[tmp_path / "d"], upload_dir=tmp_path / "up", memory_limit_mb=512,
                 pool_bind_endpoint="tcp://0.0.0.0:5555")
    cmd = pool_command(s, 2)
    assert cmd[:3] == ["mpirun", "-np", "2"]
    assert cmd[cmd.index("--endpoint") + 1] == "tcp://0.0.0.0:5555"
    dirs = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--data-dir"]
    assert dirs == [str(tmp_path / "d"), str(tmp_path / "up")]
    assert cmd[cmd.index("--memory-limit-mb") + 1] == "512"
    assert ("--allow-run-as-root" in cmd) == (os.geteuid() == 0)
    assert "--oversubscribe" not in pool_command(s, 1)
    assert "--oversubscribe" in pool_command(s, (os.cpu_count() or 1) + 1)
    assert str(s.swpool) in cmd and s.swpool.is_absolute()


def test_upload_dir_inside_the_repo_is_git_ignored(tmp_path):
    from app.supervisor import prepare_upload_dir
    inside = REPO_ROOT / "var" / f"test-uploads-{os.getpid()}"
    try:
        prepare_upload_dir(Settings(upload_dir=inside))
        assert (inside / ".gitignore").read_text().splitlines()[-1] == "*"
    finally:
        import shutil
        shutil.rmtree(inside, ignore_errors=True)
        try:
            (REPO_ROOT / "var").rmdir()
        except OSError:
            pass
    outside = tmp_path / "up"
    prepare_upload_dir(Settings(upload_dir=outside))
    assert outside.is_dir() and not (outside / ".gitignore").exists()


@pytest.mark.parametrize("value, expected", [(None, False), ("true", True), ("false", False)])
def test_websocket_deflate_is_off_unless_asked_for(monkeypatch, tmp_path, value, expected):
    """`python -m app` hands settings.ws_per_message_deflate to uvicorn, whose own default is on: frames are PNG or
    JPEG already, so deflating them again costs the event loop 0.3-1.4 ms per frame (settings.py)."""
    import app.__main__ as entry

    monkeypatch.chdir(tmp_path)  # no config file of the repository's
    monkeypatch.setenv("SHEARWATER_RUNTIME_DIR", str(tmp_path))
    if value is None:
        monkeypatch.delenv("SHEARWATER_WS_PER_MESSAGE_DEFLATE", raising=False)
    else:
        monkeypatch.setenv("SHEARWATER_WS_PER_MESSAGE_DEFLATE", value)
    seen = {}
    monkeypatch.setattr(entry.uvicorn, "run", lambda app, **kw: seen.update(kw, app=app))
    assert entry.main() == 0
    assert seen["app"] == "app.main:app" and seen["ws_per_message_deflate"] is expected
