# pool_instance.py: what one server instance owns on its host for its pool: a folder, a lock, and the files
# the pool makes; taken at start-up, cleaned after every pool death, removed at a clean stop.
#
# Each server gets its own endpoint by default (settings.runtime_dir, keyed by port: .../shearwater-PORT/pool.sock),
# so two servers on one host never share a pool. The endpoint's lock is an flock on ENDPOINT.lock held for the
# server's life: the kernel drops it when the server dies however it dies, so a live owner is told from a stale file
# without trusting a pid, and a stale file is simply taken over. The pid and port written in it only name the owner
# in the refusal.
#
# Files the pool makes go where this instance can remove them: Open MPI's session folder (orte_tmpdir_base =
# runtime_dir/mpi; it otherwise stays in /tmp as ompi.HOST.UID after a SIGKILL), its shared-memory segments
# (btl_vader_backing_directory = /dev/shm/shearwater-PORT-UID; otherwise vader_segment.* stay in /dev/shm), and
# the ipc socket file that ZeroMQ removes only on a clean close.
from __future__ import annotations

import fcntl
import logging
import os
import re
import shutil
import stat
from pathlib import Path

from app.core.settings import Settings, default_runtime_base

log = logging.getLogger("shearwater.instance")

SHM_ROOT = Path("/dev/shm")


class EndpointInUse(RuntimeError):
    """Another live server owns the pool endpoint: this one refuses to start."""


def ipc_path(endpoint: str) -> Path | None:
    """The socket file of an ipc:// endpoint, None for any other transport."""
    return Path(endpoint[len("ipc://"):]) if endpoint.startswith("ipc://") else None


def lock_path(settings: Settings) -> Path:
    """ENDPOINT.lock beside an ipc socket; for tcp, a file named after the endpoint in the runtime base folder."""
    endpoint = settings.bind_endpoint
    sock = ipc_path(endpoint)
    if sock is not None:
        return sock.with_name(sock.name + ".lock")
    return default_runtime_base() / ("endpoint-" + re.sub(r"[^A-Za-z0-9.]+", "_", endpoint) + ".lock")


def endpoint_refusal(settings: Settings) -> str | None:
    """Why this server may not start its pool (another live server owns the endpoint), or None; checked before
    uvicorn starts so the refusal is one line. PoolInstance.acquire is what actually holds the endpoint."""
    if not settings.pool_manage or not settings.pool_autostart:
        return None
    lock = lock_path(settings)
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return None  # no lock file: nobody holds it
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return None
    except BlockingIOError:
        return str(_in_use(settings.bind_endpoint, os.pread(fd, 200, 0)))
    finally:
        os.close(fd)


def _in_use(endpoint: str, owner_text: bytes) -> EndpointInUse:
    owner = owner_text.decode(errors="replace").split()
    who = f"pid {owner[0]}, port {owner[1]}" if len(owner) >= 2 else "another process"
    return EndpointInUse(
        f"the pool endpoint {endpoint} belongs to a running server ({who}); give this server its own (leave "
        f"settings.pool_endpoint unset: each port gets one, or set SHEARWATER_POOL_ENDPOINT) instead of taking "
        f"over another server's pool")


class PoolInstance:
    """The runtime folder, endpoint lock and pool-made files of one server."""

    def __init__(self, settings: Settings):
        assert settings.runtime_dir is not None  # Settings fills it
        self.settings = settings
        self.runtime_dir: Path = settings.runtime_dir
        self.mpi_dir = self.runtime_dir / "mpi"                     # orte_tmpdir_base
        uid = os.getuid() if hasattr(os, "getuid") else 0
        base = SHM_ROOT if SHM_ROOT.is_dir() and os.access(SHM_ROOT, os.W_OK) else self.runtime_dir
        self.shm_dir = base / f"shearwater-{settings.port}-{uid}"   # btl_vader_backing_directory
        self.socket = ipc_path(settings.bind_endpoint)
        self.ping_socket = ipc_path(settings.ping_bind_endpoint or "")  # swpool --ping-endpoint's file, if any
        self.lock = lock_path(settings)
        self._lock_fd: int | None = None
        self._made: list[Path] = []                                 # folders this instance created, removed at release

    # --- PoolInstance Public Methods
    def acquire(self) -> None:
        """Takes the endpoint's lock (or raises EndpointInUse naming the owner), makes the folders, clears leftovers."""
        for folder in (self.runtime_dir, self.lock.parent, self.mpi_dir, self.shm_dir):
            self._mkdir(folder)
        fd = os.open(self.lock, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 200, 0)
            os.close(fd)
            self._remove_made()
            raise _in_use(self.settings.bind_endpoint, owner) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {self.settings.port}\n".encode(), 0)
        self._lock_fd = fd
        self.clean_pool_files()  # a dead owner's socket, session and segments

    def clean_pool_files(self) -> None:
        """Removes what a pool left (socket file, Open MPI session files, shared-memory segments); pool down only."""
        for sock in (self.socket, self.ping_socket):
            if sock is None:
                continue
            try:
                if stat.S_ISSOCK(sock.lstat().st_mode):
                    sock.unlink()
            except FileNotFoundError:
                pass
        for folder in (self.mpi_dir, self.shm_dir):
            for entry in list(folder.iterdir()) if folder.is_dir() else []:
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    entry.unlink(missing_ok=True)

    def release(self) -> None:
        """After the pool is down: removes its files, the folders made here and the lock, then drops the lock."""
        if self._lock_fd is None:
            return
        self.clean_pool_files()
        self.lock.unlink(missing_ok=True)  # while held: nobody else can be between taking it and writing it
        self._remove_made()
        os.close(self._lock_fd)
        self._lock_fd = None

    def _remove_made(self) -> None:
        for folder in reversed(self._made):
            try:
                folder.rmdir()  # only if empty: a folder shared with another instance stays
            except OSError:
                pass
        self._made = []

    def _mkdir(self, folder: Path) -> None:
        missing = []
        for p in [folder, *folder.parents]:
            if p.exists():
                break
            missing.append(p)
        for p in reversed(missing):
            p.mkdir(mode=0o700, exist_ok=True)
            self._made.append(p)
