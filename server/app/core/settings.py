# settings.py: the one Settings class of the Shearwater server (environment SHEARWATER_*, optional config file).
#
# Precedence, highest first: keyword arguments (tests), environment variables
# (SHEARWATER_PORT=8001; lists as JSON: SHEARWATER_DATA_DIRS='["data", "/srv/volumes"]'),
# the config file named by SHEARWATER_CONFIG (TOML or JSON, same keys without the
# prefix), then the defaults below. Relative paths are relative to the repository root.
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from pydantic import Field, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    JsonConfigSettingsSource,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
)

from app.names import Residency

REPO_ROOT = Path(__file__).resolve().parents[3]  # server/app/core/settings.py -> repository root


def default_runtime_base() -> Path:
    """Where instance folders go: $XDG_RUNTIME_DIR, /run/shearwater as root, else a 0700 folder in the temp dir."""
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg and os.access(xdg, os.W_OK):
        return Path(xdg)
    if hasattr(os, "geteuid") and os.geteuid() == 0 and os.access("/run", os.W_OK):
        return Path("/run/shearwater")
    return Path(tempfile.gettempdir()) / f"shearwater-{os.getuid() if hasattr(os, 'getuid') else 'user'}"


def _config_file() -> Path | None:
    """The config file named by SHEARWATER_CONFIG, or None."""
    name = os.environ.get("SHEARWATER_CONFIG")
    return Path(name) if name else None


class Settings(BaseSettings):
    """Everything the server and its pool supervisor can be told; see README "Service"."""

    model_config = SettingsConfigDict(env_prefix="SHEARWATER_", extra="forbid", validate_default=True)

    # --- HTTP
    host: str = "127.0.0.1"                 # interface uvicorn binds (never public unless asked)
    port: int = Field(8000, ge=1, le=65535)  # TCP port uvicorn binds
    log_level: str = "info"                  # uvicorn log level
    access_log: bool = False                 # uvicorn's line per request: off, it cost ~0.1 ms of every render

    # --- access (app/core/guard.py)
    api_token: str | None = Field(None, repr=False)  # when set: every route but /health and the viewer's files needs it
    allow_open: bool = False                 # True: a non-loopback host may be bound without an api_token
    allowed_hosts: list[str] = []            # Host names served besides the loopback names and `host`; "*": any
    allowed_origins: list[str] = []          # Origins (scheme://host[:port]) allowed besides the same origin; "*": any
    pool_restart_interval_s: float = Field(10.0, ge=0)  # POST /pool: at most one restart per this many seconds

    # --- data
    data_dirs: list[Path] = [Path("data")]          # folders of NAME.json / NAME.nrrd data sets, searched in order
    upload_dir: Path = Path("var/datasets")          # server-owned folder for uploads (also a --data-dir of the pool)
    default_dataset: str = "cthead"                  # preloaded at pool start and shown first by the viewer
    web_dir: Path = Path("web")                      # the viewer's static files
    results_dir: Path = Path("results")              # measurements served at /results (error_vs_time.png)

    # --- pool (swpool under mpirun)
    pool_autostart: bool = True                      # start (or connect to) the pool at start-up; False in route tests
    pool_manage: bool = True                         # True: spawn and restart mpirun; False: connect to an external pool
    ranks: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=1, le=256)  # MPI ranks (-np)
    max_ranks: int = Field(16, ge=1, le=256)         # largest rank count the API may ask for (POST /pool)
    # where the server's DEALER connects; None = this instance's own ipc socket, runtime_dir/pool.sock
    pool_endpoint: str | None = None
    pool_bind_endpoint: str | None = None            # swpool --endpoint (what rank 0 binds); None = pool_endpoint
    # this instance's folder (0700: endpoint, lock, Open MPI's session files); None = a folder keyed by port
    # under $XDG_RUNTIME_DIR, /run/shearwater (root) or the temporary folder (docs/multihost.md)
    runtime_dir: Path | None = None
    mpirun: str = "mpirun"                           # mpirun executable
    mpirun_args: list[str] = ["--mca", "pml", "ob1"]  # extra mpirun options (the supervisor adds btl and interfaces)
    # --- across hosts (docs/multihost.md)
    hostfile: Path | None = None                     # mpirun --hostfile; None = every rank on this host
    ranks_per_host: int | None = Field(None, ge=1)   # mpirun --npernode; None = Open MPI fills each host's slots
    mpi_interface: str = "lo"                        # interface name or subnet (CIDR) of Open MPI's TCP traffic
    # single host: mpirun in a network namespace of its own with loopback only (Open MPI's out-of-band listeners
    # bind every address whatever oob_tcp_if_include says); None = when it can be made (root or user namespaces)
    pool_private_network: bool | None = None
    pool_curve: bool | None = None                   # CURVE on the tcp:// endpoint; None = when it is not loopback
    swpool: Path = Path("build/bin/swpool")          # the pool binary
    memory_limit_mb: int | None = Field(None, ge=1)  # swpool --memory-limit-mb (resident data per rank), None = pool default
    # swpool --cache-dir (decompressed gzip payloads, one entry per data set; counted in upload_quota_bytes and
    # trimmed least recently used first), None = the pool's default (/tmp/shearwater-cache, shared by instances)
    pool_cache_dir: Path | None = Path("var/cache")
    # swpool --residency: "replicated" (every rank holds the whole classified volume: a moving view
    # moves no data), "distributed" (each rank its share plus its module), "auto" (replicated when
    # memory_limit_mb holds a replica and its encodings, about 24 bytes per voxel; else distributed).
    residency: Residency = "auto"
    # swpool --frame-batches: while several renders wait, each rank renders one alone (the same
    # pixels; more frames per second under many clients, each frame at one rank's speed).
    frame_batches: bool = True
    # swpool --batch-rounds: frames per rank a batch may hold while more renders wait than there are ranks (each rank
    # renders them in a row and sends each on; the ranks meet once per batch). None: swpool's own default (4).
    batch_rounds: int | None = Field(None, ge=1, le=16)
    # swpool --ping-endpoint (a managed pool on an ipc:// endpoint): rank 0's main thread owns the requests'
    # socket itself, with no hop through its socket thread per request, and the heartbeat's pings go to a
    # socket of their own (ENDPOINT.ping), which the socket thread answers while the main thread renders.
    pool_ping_socket: bool = True
    # Open MPI's mpi_yield_when_idle: a rank waiting inside MPI (the other rank's half of a frame, a batch's
    # reply) calls sched_yield between polls instead of spinning at full speed. The server, the clients and
    # the other rank share the cores with it: spinning took 3-6 ms of CPU per frame at 8 clients on 2 cores.
    mpi_yield_when_idle: bool = True
    # swpool --estimate: each frame's expected error against the reference (estimated_rmse) from
    # calibrations rank 0 runs while the pool is idle (docs/estimate.md); benchmarks that run several
    # pools side by side turn it off, since one pool's calibration runs while another is measured.
    estimate: bool = True

    # --- supervision (seconds)
    startup_timeout_s: float = Field(30.0, gt=0)      # pool start until its first ping reply
    heartbeat_interval_s: float = Field(1.0, gt=0)    # ping period while the pool is idle
    heartbeat_timeout_s: float = Field(3.0, gt=0)     # a ping unanswered this long (once served) is a miss
    heartbeat_misses: int = Field(2, ge=1)            # consecutive misses that mean the pool is dead
    render_timeout_s: float = Field(30.0, gt=0)       # a render the pool is serving may take this long, then it is stuck
    load_timeout_s: float = Field(120.0, gt=0)        # a load (read + classify) may take this long
    request_timeout_s: float = Field(150.0, gt=0)     # hard cap on any wait for the pool, queueing included
    stop_timeout_s: float = Field(3.0, gt=0)          # clean shutdown grace before SIGKILL
    restart_backoff_max_s: float = Field(10.0, gt=0)  # restart delay doubles after each failed start, up to this
    retry_after_s: int = Field(2, ge=1)               # Retry-After sent with 503 while the pool (re)starts
    max_queue_depth: int = Field(32, ge=1)            # requests outstanding at the pool; beyond, renders wait:
    busy_answer_delay_s: float = Field(0.25, ge=0, le=10)  # a render waits at most this for a place (no CPU; the
                                                      # longest-unserved client first: core/busy_line.py), then 503
                                                      # (clients retrying at once cannot spin the server: core/shed.py)
    busy_held_max: int = Field(1024, ge=0)            # renders waiting at once; beyond, refused at once

    # --- limits
    max_upload_bytes: int = Field(512 * 1024 * 1024, ge=1)  # POST /datasets body, multipart overhead included
    upload_quota_bytes: int = Field(16 * 1024 ** 3, ge=1)    # upload_dir + pool_cache_dir on disk (app/quota.py)
    max_body_bytes: int = Field(1024 * 1024, ge=1)           # any other request body (JSON)
    max_pixels: int = Field(8192 * 8192, ge=1)               # width * height of one render
    # server memory for the images of replies in flight (app/core/reply_memory.py): a render that alone needs more
    # is refused 413, one that needs more than is left 503 + Retry-After; 2 GiB holds two 8192^2 float frames
    max_reply_memory_bytes: int = Field(2 << 30, ge=1)
    max_voxels: int = Field(1 << 31, ge=1)                   # voxels of an uploaded volume
    max_datasets_listed: int = Field(1000, ge=1)             # GET /datasets entries
    # uploads checked and converted at once (NRRD and NIfTI hold about twice their volume in server memory while
    # converted: at most this many times 2 x max_upload_bytes); the others wait, their bodies spooled on disk
    max_concurrent_uploads: int = Field(2, ge=1)

    # --- WebSocket streaming
    ws_rest_ms: float = Field(200.0, ge=0)             # no view update for this long = the view rests: still frame
    ws_interactive_scale: float = Field(1.0, gt=0, le=1)  # interactive frames at this fraction of the size (1: full size)
    ws_interactive_jpeg_quality: int = Field(70, ge=1, le=100)
    ws_interactive_ert: float = Field(0.95, gt=0, le=1)   # early ray termination while the view moves
    ws_max_message_bytes: int = Field(64 * 1024, ge=1)    # largest client message
    ws_max_clients: int = Field(64, ge=1)
    # permessage-deflate (RFC 7692) off by default: frames are PNG / JPEG already, so deflating them again saves
    # 23-36% of their bytes at 0.3 ms (256x256 JPEG) to 1.4 ms (256x256 PNG) per frame on the event loop's one
    # thread, which every client shares (measured: README, this setting's row). On for slow links, at that CPU cost.
    ws_per_message_deflate: bool = False

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        path = _config_file()
        if path is not None:
            if path.suffix.lower() == ".json":
                sources.append(JsonConfigSettingsSource(settings_cls, json_file=path))
            else:
                sources.append(TomlConfigSettingsSource(settings_cls, toml_file=path))
        return tuple(sources)

    @field_validator("data_dirs", "upload_dir", "web_dir", "results_dir", "swpool", "pool_cache_dir", "hostfile",
                     "runtime_dir", mode="after")
    @classmethod
    def _absolute(cls, value: Any) -> Any:
        """Relative paths are taken from the repository root, so the cwd does not matter."""
        if value is None:
            return value
        if isinstance(value, list):
            return [p if p.is_absolute() else (REPO_ROOT / p) for p in value]
        return value if value.is_absolute() else (REPO_ROOT / value)

    @field_validator("api_token", mode="after")
    @classmethod
    def _no_empty_token(cls, value: str | None) -> str | None:
        """An empty token (SHEARWATER_API_TOKEN= from an unset compose variable) means no token."""
        return value or None

    @model_validator(mode="after")
    def _check(self) -> "Settings":
        if self.ranks > self.max_ranks:
            self.max_ranks = self.ranks
        if not self.data_dirs:
            raise ValueError("data_dirs must name at least one folder")
        if self.runtime_dir is None:
            self.runtime_dir = default_runtime_base() / f"shearwater-{self.port}"
        if self.pool_endpoint is None:
            self.pool_endpoint = f"ipc://{self.runtime_dir / 'pool.sock'}"
        return self

    @property
    def bind_endpoint(self) -> str:
        """The endpoint swpool binds (--endpoint)."""
        return self.pool_bind_endpoint or self.pool_endpoint

    @property
    def ping_bind_endpoint(self) -> str | None:
        """swpool --ping-endpoint (what rank 0 binds for pings), or None: pings on the endpoint itself."""
        return ping_endpoint_of(self.bind_endpoint) if self.pool_ping_socket and self.pool_manage else None

    @property
    def ping_endpoint(self) -> str | None:
        """Where the heartbeat connects (None: the requests' endpoint)."""
        return ping_endpoint_of(self.pool_endpoint) if self.ping_bind_endpoint is not None else None

    @property
    def pool_data_dirs(self) -> list[Path]:
        """Every --data-dir of the pool: the data folders, then the upload folder."""
        dirs = list(self.data_dirs)
        if self.upload_dir not in dirs:
            dirs.append(self.upload_dir)
        return dirs


def ping_endpoint_of(endpoint: str | None) -> str | None:
    """The ping socket beside an ipc:// endpoint (ipc://PATH.ping); None for any other transport."""
    return f"{endpoint}.ping" if endpoint and endpoint.startswith("ipc://") else None
