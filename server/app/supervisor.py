# supervisor.py: starts the MPI rank pool, watches it, and restarts it when it dies or sticks.
#
# One task runs the cycle  start -> watch -> tear down -> (back off) -> start ...
#   start:    spawn `mpirun -np N ... swpool --endpoint E --data-dir D...` in its own
#             session (managed mode), connect a fresh DEALER, ping until a reply.
#   watch:    until mpirun exits, the pool sticks (the request it serves ran over its
#             budget), pings go unanswered, or a restart is asked for. Heartbeat pings
#             travel on a DEALER of their own: on the requests' connection a ping reply
#             waits behind a large reply in transit (a 1 GiB float frame took 8 s to
#             arrive on a busy host, and the pool was restarted as dead after it).
#   teardown: fail every waiter with PoolUnavailable (503 + Retry-After), kill the
#             process group and any rank left over, reap.
# In connect-only mode (settings.pool_manage = False: Docker, the pool in another
# container) nothing is spawned; the cycle reconnects instead of restarting.
from __future__ import annotations

import asyncio
import functools
import logging
import math
import os
import shutil
import signal
import subprocess
import time
from collections import deque
from pathlib import Path
from typing import Any, Awaitable, Callable

import zmq

from app.core.busy_line import current_admission
from app.core.metrics import Metrics
from app.core.settings import REPO_ROOT, Settings
from app.errors import scrub
from app.models import PoolInfo
from app.pool_client import (CLIENT_PUBLIC_ENV, POOL_SECRET_ENV, PoolBusy, PoolClient, PoolError, PoolKeys, PoolReply,
                             PoolTimeout, PoolUnavailable, header)
from app.pool_instance import EndpointInUse, PoolInstance
from app.progress import ProgressTask, ProgressTracker

log = logging.getLogger("shearwater.supervisor")

STARTUP_PING_S = 0.25   # ping period while waiting for a new pool
WATCH_TICK_S = 0.1      # how often the watch loop checks for a stuck pool
OUTPUT_LINES = 40       # lines of mpirun output kept for the log (never in a body)


def pool_command(settings: Settings, ranks: int, instance: PoolInstance | None = None,
                 curve: PoolKeys | None = None) -> list[str]:
    """The mpirun command line that starts the pool with `ranks` ranks (its CURVE keys travel in the environment)."""
    instance = instance or PoolInstance(settings)
    prefix = private_network_prefix(settings)
    cmd = [*prefix, settings.mpirun, "-np", str(ranks)]
    if settings.hostfile is not None:
        cmd += ["--hostfile", str(settings.hostfile)]
        if settings.ranks_per_host is not None:
            cmd += ["--npernode", str(settings.ranks_per_host)]
    if ranks > (os.cpu_count() or 1) or settings.hostfile is not None:
        cmd.append("--oversubscribe")  # a hostfile's slots bound a host's ranks only when the user says so
    if (hasattr(os, "geteuid") and os.geteuid() == 0) or USER_NAMESPACE[-1] in prefix:  # root in there too
        cmd.append("--allow-run-as-root")
    # Open MPI's out-of-band (mpirun <-> orted <-> ranks) and byte transports only on settings.mpi_interface:
    # loopback by default, so nothing of the pool listens on an address other hosts reach (issue 10).
    cmd += ["--mca", "btl", "self,vader,tcp" if settings.hostfile is not None else "self,vader",
            "--mca", "oob_tcp_if_include", settings.mpi_interface, "--mca", "btl_tcp_if_include", settings.mpi_interface]
    if settings.hostfile is None:  # session files and segments where this instance removes them (pool_instance.py)
        cmd += ["--mca", "orte_tmpdir_base", str(instance.mpi_dir),
                "--mca", "btl_vader_backing_directory", str(instance.shm_dir)]
    if settings.mpi_yield_when_idle:  # waits inside MPI yield the core (Open MPI spins at full speed otherwise)
        cmd += ["--mca", "mpi_yield_when_idle", "1"]
    if curve is not None:
        cmd += ["-x", POOL_SECRET_ENV, "-x", CLIENT_PUBLIC_ENV]  # forwarded to every rank, never on a command line
    cmd += list(settings.mpirun_args)
    cmd += [str(settings.swpool), "--endpoint", settings.bind_endpoint]
    if uses_ping_socket(settings):
        cmd += ["--ping-endpoint", settings.ping_bind_endpoint]
    if curve is not None:
        cmd.append("--curve")
    for d in settings.pool_data_dirs:
        cmd += ["--data-dir", str(d)]
    if settings.memory_limit_mb is not None:
        cmd += ["--memory-limit-mb", str(settings.memory_limit_mb)]
    if settings.pool_cache_dir is not None:
        cmd += ["--cache-dir", str(settings.pool_cache_dir)]
    cmd += ["--residency", settings.residency]
    cmd += ["--frame-batches", "true" if settings.frame_batches else "false"]
    if settings.batch_rounds is not None:  # only when set: a swpool older than the option keeps working
        cmd += ["--batch-rounds", str(settings.batch_rounds)]
    cmd += ["--estimate", "true" if settings.estimate else "false"]
    return cmd


@functools.lru_cache(maxsize=16)
def _binary_has(path: str, mtime_ns: int, size: int, text: bytes) -> bool:
    try:
        with open(path, "rb") as f:
            return text in f.read()
    except OSError:
        return False


def uses_ping_socket(settings: Settings) -> bool:
    """Whether the pool gets --ping-endpoint: settings.ping_bind_endpoint is set and the swpool binary knows the
    option (an older build, e.g. a baseline in an A/B run, would refuse it and never start; it keeps its pings on
    the endpoint). The binary is read once per path and modification time."""
    if settings.ping_bind_endpoint is None:
        return False
    try:
        st = os.stat(settings.swpool)
    except OSError:
        return False
    return _binary_has(str(settings.swpool), st.st_mtime_ns, st.st_size, b"--ping-endpoint")


USER_NAMESPACE = ("--user", "--map-root-user")  # unshare's options for a user namespace (not as root)
# Brings loopback up in the new network namespace, then becomes the command (mpirun): its pid stays the one spawned.
LOOPBACK_UP = 'ip link set lo up && exec "$@"'


def private_network_prefix(settings: Settings) -> list[str]:
    """The command prefix that starts a single-host pool in a network namespace of its own with loopback only.

    Open MPI 4.1 binds its out-of-band listeners (mpirun, orted) to every address, whatever oob_tcp_if_include
    says (that only picks the addresses it advertises). In a namespace whose only interface is loopback nothing
    of the pool can be reached from another host; the ipc socket and the shared memory work across it. As root
    `unshare --net`; otherwise in a user namespace of its own, where the user is root (needed to bring loopback
    up: capabilities do not survive exec for another user id) and files it makes stay the user's. [] with a
    hostfile, when settings.pool_private_network is false, or (when it is None) for a tcp:// endpoint (other
    hosts or containers reach it: docker-compose) or where no namespace can be made."""
    if settings.hostfile is not None or settings.pool_private_network is False:
        return []
    if not settings.bind_endpoint.startswith("ipc://"):
        if settings.pool_private_network:
            raise PoolError("settings.pool_private_network needs an ipc:// endpoint (a tcp:// one could not be "
                            "reached from outside the pool's network namespace)")
        return []
    root = hasattr(os, "geteuid") and os.geteuid() == 0
    prefix = ["unshare", "--net"] if root else ["unshare", *USER_NAMESPACE, "--net"]
    prefix += ["--", "sh", "-c", LOOPBACK_UP, "sh"]
    if _namespace_works(tuple(prefix)):
        return prefix
    if settings.pool_private_network:
        raise PoolError("settings.pool_private_network is true but no network namespace can be made here "
                        "(needs root, or unprivileged user namespaces, and iproute2)")
    log.warning("the pool runs in the host's network namespace: Open MPI's out-of-band listeners bind every "
                "address (no network namespace can be made here; settings.pool_private_network)")
    return []


@functools.lru_cache(maxsize=4)
def _namespace_works(prefix: tuple[str, ...]) -> bool:
    try:
        return subprocess.run([*prefix, "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


PARENT_DEATH = ("setpriv", "--pdeathsig", "TERM")  # util-linux: the pool gets SIGTERM when its parent dies


def dying_with_the_server(cmd: list[str], mpirun: str) -> list[str]:
    """`cmd` with mpirun started through `setpriv --pdeathsig TERM`: when the server dies, however it dies (SIGKILL,
    OOM killer), mpirun gets SIGTERM and stops its ranks. The pool runs in a session of its own, so nothing else
    tells it; an orphaned pool kept its ranks' memory (250 MB each for CThead) and its socket for ever, and the next
    server on the port started a second one beside it. The signal is set right before mpirun, after unshare: a new
    user namespace changes the credentials, which clears it. The process keeps its pid through every exec, so its
    parent stays the server. Unchanged where setpriv is missing."""
    if shutil.which(PARENT_DEATH[0]) is None or mpirun not in cmd:
        return cmd
    at = cmd.index(mpirun)
    return [*cmd[:at], *PARENT_DEATH, *cmd[at:]]


def wants_curve(settings: Settings) -> bool:
    """settings.pool_curve, or by default: when the server reaches rank 0 over tcp at an address not on loopback."""
    if settings.pool_curve is not None:
        return settings.pool_curve
    endpoint = settings.pool_endpoint or ""
    if not endpoint.startswith("tcp://"):
        return False
    host = endpoint[len("tcp://"):].rsplit(":", 1)[0].strip("[]")
    return not (host == "localhost" or host.startswith("127.") or host == "::1")


def public_endpoint(endpoint: str) -> str:
    """The endpoint as /health shows it: an ipc:// socket by its file name only (no folders in a body)."""
    scheme, sep, rest = endpoint.partition("://")
    return f"{scheme}://{rest.rsplit('/', 1)[-1]}" if scheme == "ipc" and sep else endpoint


def prepare_upload_dir(settings: Settings) -> None:
    """Creates the upload folder; inside the repository it gets a `*` .gitignore (uploads are never committed)."""
    folder = settings.upload_dir
    folder.mkdir(parents=True, exist_ok=True)
    ignore = folder / ".gitignore"
    if not ignore.exists():
        try:
            folder.relative_to(REPO_ROOT)
        except ValueError:
            return
        ignore.write_text("# server-owned uploads (settings.upload_dir): never committed\n*\n")


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state letter, parent pid) of a live process from /proc, None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = text[text.rfind(")") + 2:].split()
    return rest[0], int(rest[1])


def descendants(pid: int) -> list[int]:
    """Every live (not zombie) descendant of `pid`, found through /proc."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            stat = _proc_stat(int(entry))
            if stat and stat[0] != "Z":
                children.setdefault(stat[1], []).append(int(entry))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def alive(pid: int) -> bool:
    stat = _proc_stat(pid)
    return stat is not None and stat[0] != "Z"


def terminate(proc: subprocess.Popen, grace_s: float) -> bool:
    """SIGTERM to a process started in its own session, SIGKILL to its group after `grace_s`; True if SIGTERM did."""
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(grace_s)
        return True
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)
        return False


def swpool_descendants(pid: int) -> list[int]:
    return [p for p in descendants(pid) if is_swpool(p)]


def is_swpool(pid: int) -> bool:
    """True if `pid` runs the swpool binary (guards against a recycled pid before a kill)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].endswith(b"swpool")
    except OSError:
        return False


class Supervisor:
    """The real PoolService: owns the mpirun process and the DEALER to it."""

    # request() awaits nothing but its client's request, which holds one timer for the send and the reply
    # (PoolClient.request: PoolTimeout after timeout_s): render() needs no second one around it.
    times_out_itself = True

    def __init__(self, settings: Settings, metrics: Metrics, progress: ProgressTracker):
        self.settings = settings
        self.metrics = metrics
        self.progress = progress
        self.managed = settings.pool_manage
        self.ranks_wanted = settings.ranks
        self.instance = PoolInstance(settings) if self.managed else None
        # New each server start, handed to the pool it spawns: so only when it spawns one (managed).
        self.keys = PoolKeys.generate() if self.managed and wants_curve(settings) else None
        self.on_up: list[Callable[[], Awaitable[None]]] = []  # run (in the background) after every start
        self.on_place_freed: list[Callable[[], None]] = []     # called when a request leaves the queue
        self._state = "stopped"
        self._ranks: int | None = None
        self._context = zmq.Context()  # plain sockets: PoolClient reads them from the event loop itself
        self._client: PoolClient | None = None
        self._heartbeat: PoolClient | None = None  # the pings' own connection to the same pool
        self._served_s: dict[str, float] = {}      # data set -> longest load or request it took this generation
        self._proc: asyncio.subprocess.Process | None = None
        self._rank_pids: list[int] = []
        self._task: asyncio.Task | None = None
        self._wake = asyncio.Event()
        self._restart_reason: str | None = None
        self._stopping = False
        self._generation = 0
        self._restarts = 0
        self._up_since: float | None = None
        self._last_error: str | None = None
        self._backoff = 0.0
        self._output: deque[str] = deque(maxlen=OUTPUT_LINES)
        self._start_progress: ProgressTask | None = None  # progress of the current or next start
        self._background: set[asyncio.Task] = set()
        metrics.queue_depth.set_function(lambda: self._client.outstanding if self._client else 0)

    # --- PoolService
    @property
    def state(self) -> str:
        return self._state

    @property
    def ranks(self) -> int | None:
        return self._ranks if self._state == "up" else None

    def info(self) -> PoolInfo:
        client = self._client
        last = max((c.last_reply_at for c in (client, self._heartbeat) if c and c.last_reply_at), default=None)
        return PoolInfo(
            state=self._state, managed=self.managed, endpoint=public_endpoint(self.settings.pool_endpoint),
            ranks=self._ranks, ranks_wanted=self.ranks_wanted,
            pid=self._proc.pid if self._proc and self._proc.returncode is None else None,
            generation=self._generation, restarts=self._restarts,
            uptime_s=(time.monotonic() - self._up_since) if self._up_since and self._state == "up" else None,
            last_heartbeat_s=(time.monotonic() - last) if last else None,
            queue_depth=client.outstanding if client else 0, last_error=self._last_error,
            retry_after_s=None if self._state == "up" else self.retry_after())

    def retry_after(self) -> int:
        return max(self.settings.retry_after_s, int(math.ceil(self._backoff)))

    def queue_full(self, extra: int = 0) -> str | None:
        """Why a render would be refused as busy right now (max_queue_depth reached, counting `extra` places
        given to renders on their way: core/busy_line.py), or None."""
        client = self._client
        if self._state != "up" or client is None or client.outstanding + extra < self.settings.max_queue_depth:
            return None
        return (f"{client.outstanding + extra} requests are already waiting for the pool "
                f"(limit {self.settings.max_queue_depth})")

    async def request(self, request: dict[str, Any], *, timeout_s: float | None = None,
                      budget_s: float | None = None) -> PoolReply:
        client = self._client
        if self._state != "up" or client is None:
            raise PoolUnavailable(f"the pool is {self._state}; retry shortly", self.retry_after())
        if (busy := self.queue_full()) is not None:
            raise PoolBusy(busy, 1)
        if budget_s is None:
            budget_s = self.budget(request)
        timeout_s = min(timeout_s or self.settings.request_timeout_s, self.settings.request_timeout_s)
        if (admission := current_admission.get()) is not None:
            admission.enqueued()  # client.request puts it in the queue before its first await: no gap
        try:
            reply = await client.request(request, timeout_s=timeout_s, budget_s=budget_s)
        except PoolUnavailable as e:
            raise PoolUnavailable(str(e), self.retry_after()) from None
        finally:
            for hook in self.on_place_freed:
                hook()
        dataset = request.get("dataset")
        if isinstance(dataset, str) and client is self._client:  # what this data set costs in this pool
            served = max(0.0, reply.round_trip_ms - reply.queue_ms) / 1000.0
            self._served_s[dataset] = min(max(served, self._served_s.get(dataset, 0.0)), self.settings.load_timeout_s)
        return reply

    def budget(self, request: dict[str, Any]) -> float:
        """How long the pool may serve `request` before it counts as stuck (the watch loop then restarts it).

        A load: settings.load_timeout_s. A render (or any request naming a data set): settings.render_timeout_s
        plus the longest this data set's load or requests took in this pool: the first render of a large data set
        builds its per-rank modules (19 s of repartition after a 57 s load for 512x512x1024 at P = 2) and ran past
        a flat 30 s, so a healthy pool was restarted under every client. A data set this pool has not served yet
        may be loaded by the render itself: load_timeout_s more."""
        kind = request.get("type")
        if kind == "load":
            return self.settings.load_timeout_s
        dataset = request.get("dataset")
        if not isinstance(dataset, str):
            return self.settings.render_timeout_s
        return self.settings.render_timeout_s + self._served_s.get(dataset, self.settings.load_timeout_s)

    async def restart(self, ranks: int | None = None) -> str:
        if not self.managed:
            raise PoolError("the pool is not managed by this server (settings.pool_manage is false)")
        if ranks is not None:
            self.ranks_wanted = ranks
        task = self._new_progress(f"restarting the pool with {self.ranks_wanted} ranks", "stopping")
        self._restart_reason = f"restart requested ({self.ranks_wanted} ranks)"
        self._wake.set()
        return task.id

    # --- Life cycle
    def start(self) -> str:
        """Starts the supervision task; returns the progress id of the first start."""
        if self.instance is not None:
            try:
                self.instance.acquire()
            except EndpointInUse as e:
                log.error("%s", e)
                raise
        task = self._new_progress(f"starting the pool ({self.ranks_wanted} ranks)", "spawning")
        self._task = asyncio.create_task(self._run(), name="pool-supervisor")
        return task.id

    async def stop(self) -> None:
        """Stops the pool cleanly (shutdown request, then signals) and the supervision task."""
        self._stopping = True
        self._wake.set()
        if self._task is not None:
            try:
                await asyncio.wait_for(self._task, self.settings.stop_timeout_s + 5)
            except (asyncio.TimeoutError, asyncio.CancelledError):
                self._task.cancel()
        for t in list(self._background):
            t.cancel()
        await self._teardown("server stopping", clean=True)
        self._state = "stopped"
        self._context.term()
        if self.instance is not None:
            self.instance.release()

    def _new_progress(self, label: str, stage: str) -> ProgressTask:
        if self._start_progress is not None:
            self._start_progress.fail("superseded by a newer start")
        self._start_progress = self.progress.start("pool_start", label, stage)
        return self._start_progress

    def _end_progress(self, ok: bool, message: str) -> None:
        if self._start_progress is not None:
            (self._start_progress.done if ok else self._start_progress.fail)(message)
            self._start_progress = None

    async def _run(self) -> None:
        while not self._stopping:
            if self._start_progress is None:
                self._new_progress(f"starting the pool ({self.ranks_wanted} ranks)", "spawning")
            ok = await self._start_once(self._start_progress)
            if ok:
                self._backoff = 0.0
                reason = await self._watch()
            else:
                reason = self._restart_reason or self._last_error or "start failed"
                if self._restart_reason is None:
                    self._backoff = min(max(0.5, self._backoff * 2), self.settings.restart_backoff_max_s)
            await self._teardown(reason, clean=self._stopping or reason.startswith("restart requested"))
            if self._stopping:
                break
            self._restarts += 1
            self._state = "restarting"
            label = ("requested" if reason.startswith("restart requested") else
                     "exited" if "exited" in reason else "stuck" if "stuck" in reason else
                     "heartbeat" if "ping" in reason else "start_failed")
            self.metrics.pool_restarts.labels(label).inc()
            if label != "requested":
                self._last_error = reason
                log.warning("pool %s: %s; restarting in %.1f s", "down" if ok else "failed to start", reason, self._backoff)
            if self._backoff and self._restart_reason is None:
                self._wake.clear()
                try:
                    await asyncio.wait_for(self._wake.wait(), self._backoff)
                except asyncio.TimeoutError:
                    pass

    async def _start_once(self, progress: ProgressTask) -> bool:
        self._generation += 1
        self._state = "starting" if self._generation == 1 else "restarting"
        self._served_s.clear()  # a new pool holds nothing
        self._restart_reason = None
        self._wake.clear()
        ranks = self.ranks_wanted
        self._output.clear()
        if self.managed:
            if not Path(self.settings.swpool).exists():
                log.error("the pool binary %s does not exist", self.settings.swpool)
                self._last_error = (f"the pool binary {Path(self.settings.swpool).name} (settings.swpool) does not "
                                    f"exist; build mpi_backend first: bash scripts/setup.sh")
                self._end_progress(False, self._last_error)
                return False
            cmd = dying_with_the_server(pool_command(self.settings, ranks, self.instance, self.keys), self.settings.mpirun)
            progress.update("spawning mpirun", 0.1)  # the command line goes to the log only
            log.info("starting the pool: %s", " ".join(cmd))
            prepare_upload_dir(self.settings)
            try:
                self._proc = await asyncio.create_subprocess_exec(
                    *cmd, stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
                    stderr=asyncio.subprocess.STDOUT, start_new_session=True,
                    env={**os.environ, **self.keys.pool_environment()} if self.keys else None)
            except OSError as e:
                log.error("cannot run %s: %s", cmd[0], e)
                self._last_error = f"cannot run mpirun (settings.mpirun): {e.strerror or type(e).__name__}"
                self._end_progress(False, self._last_error)
                return False
            self._spawn(self._pipe_output(self._proc), "pool-output")
        client = PoolClient(self._context, self.settings.pool_endpoint, self._generation, curve=self.keys)
        client.open()
        self._client = client
        # The heartbeat on the ping socket when the pool has one (rank 0's socket thread answers it during a render;
        # on the requests' endpoint rank 0's main thread does, in turn); no reply ring there.
        pings = self.settings.ping_endpoint if uses_ping_socket(self.settings) else None
        self._heartbeat = PoolClient(self._context, pings or self.settings.pool_endpoint,
                                     self._generation, curve=self.keys, reply_ring=False)
        self._heartbeat.open()
        progress.update("waiting for the ranks", 0.3)
        deadline = time.monotonic() + self.settings.startup_timeout_s
        while time.monotonic() < deadline and not self._stopping and self._restart_reason is None:
            if self._proc is not None and self._proc.returncode is not None:
                log.warning("the pool exited with code %s while starting; its last output: %s",
                            self._proc.returncode, " | ".join(list(self._output)[-5:]))
                self._last_error = f"the pool exited with code {self._proc.returncode} while starting (see the server log)"
                break
            try:
                reply = await client.request(header("ping"), timeout_s=STARTUP_PING_S * 4, budget_s=1e9)
            except PoolTimeout:
                continue
            except PoolError as e:
                self._last_error = f"the pool refused a ping while starting: {scrub(str(e))}"
                await asyncio.sleep(STARTUP_PING_S)
                continue
            ranks_seen = reply.header.get("ranks")
            self._ranks = ranks_seen if isinstance(ranks_seen, int) else ranks
            if self._proc is not None:  # remembered so that ranks orphaned by a dead mpirun can be killed
                self._rank_pids = await asyncio.to_thread(swpool_descendants, self._proc.pid)
            self._state = "up"
            self._up_since = time.monotonic()
            self.metrics.pool_up.set(1)
            self.metrics.pool_ranks.set(self._ranks)
            log.info("pool up: generation %d, %d ranks, endpoint %s", self._generation, self._ranks, client.endpoint)
            self._end_progress(True, f"the pool is up with {self._ranks} ranks")
            for hook in self.on_up:
                self._spawn(hook(), "pool-on-up")
            return True
        else:
            if not self._stopping and self._restart_reason is None:
                self._last_error = f"the pool did not answer a ping within {self.settings.startup_timeout_s:g} s"
        if self._restart_reason is not None:
            return False
        self._end_progress(False, self._last_error or "start failed")
        return False

    async def _watch(self) -> str:
        """Returns why the pool must be torn down."""
        assert self._client is not None and self._heartbeat is not None
        client, heartbeat = self._client, self._heartbeat
        exit_wait = asyncio.create_task(self._proc.wait()) if self._proc is not None else None
        misses = 0
        ping: asyncio.Task | None = None
        last_ping = time.monotonic()
        try:
            while True:
                waiters = [asyncio.create_task(self._wake.wait())]
                if exit_wait is not None:
                    waiters.append(exit_wait)
                done, _ = await asyncio.wait(waiters, timeout=WATCH_TICK_S, return_when=asyncio.FIRST_COMPLETED)
                waiters[0].cancel()
                if exit_wait is not None and exit_wait.done():
                    log.warning("the pool exited with code %s; its last output: %s", exit_wait.result(),
                                " | ".join(list(self._output)[-3:]))
                    return f"the pool exited with code {exit_wait.result()}"
                if self._stopping:
                    return "server stopping"
                if self._restart_reason is not None:
                    return self._restart_reason
                self._wake.clear()
                stuck = client.stuck()
                if stuck:
                    return f"pool stuck: {stuck}"
                if ping is not None and ping.done():
                    ok = not ping.cancelled() and ping.exception() is None
                    misses = 0 if ok else misses + 1
                    ping = None
                    if misses >= self.settings.heartbeat_misses:
                        return f"the pool did not answer {misses} pings in a row"
                now = time.monotonic()
                # Pinged while renders are outstanding too: rank 0's socket thread answers a ping at once, even
                # in the middle of a long render (pool/zmq_request_source.h), so silence means a dead pool.
                if ping is None and now - last_ping >= self.settings.heartbeat_interval_s:
                    last_ping = now
                    ping = asyncio.create_task(self._ping(heartbeat))
        finally:
            if ping is not None:
                ping.cancel()
            if exit_wait is not None and not exit_wait.done():
                exit_wait.cancel()

    async def _ping(self, client: PoolClient) -> None:
        t0 = time.monotonic()
        timeout = self.settings.heartbeat_timeout_s
        await client.request(header("ping"), timeout_s=timeout, budget_s=timeout)
        self.metrics.heartbeat_latency.observe(time.monotonic() - t0)

    async def _teardown(self, reason: str, clean: bool) -> None:
        self.metrics.pool_up.set(0)
        if self._state == "up":
            self._state = "restarting" if not self._stopping else "stopped"
        self._up_since = None
        client, self._client = self._client, None
        heartbeat, self._heartbeat = self._heartbeat, None
        proc, self._proc = self._proc, None
        if heartbeat is not None:
            heartbeat.close(PoolUnavailable(f"the pool went down ({reason})", self.retry_after()))
        if client is not None:
            if clean and proc is not None and proc.returncode is None:
                try:  # a clean stop first: swpool finalizes MPI
                    await client.request(header("shutdown"), timeout_s=1.0, budget_s=1.0)
                except PoolError:
                    pass
            client.close(PoolUnavailable(f"the pool went down ({reason}); retry shortly", self.retry_after()))
        if proc is None:
            return
        ranks = await asyncio.to_thread(descendants, proc.pid) if proc.returncode is None else []  # while linked
        if clean and proc.returncode is None:
            try:
                await asyncio.wait_for(proc.wait(), self.settings.stop_timeout_s)
            except asyncio.TimeoutError:
                pass
        if proc.returncode is None:
            ranks = ranks or await asyncio.to_thread(descendants, proc.pid)
            self._signal_group(proc.pid, signal.SIGTERM)
            try:
                await asyncio.wait_for(proc.wait(), 1.0)
            except asyncio.TimeoutError:
                pass
        if proc.returncode is None:
            self._signal_group(proc.pid, signal.SIGKILL)
        ranks = sorted(set(ranks) | set(self._rank_pids))
        self._rank_pids = []
        for pid in ranks:  # ranks outside mpirun's group, or orphaned by a killed mpirun (few: cheap /proc reads)
            if alive(pid) and is_swpool(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass
        try:
            await asyncio.wait_for(proc.wait(), 5.0)
        except asyncio.TimeoutError:
            log.error("mpirun (pid %d) did not exit after SIGKILL", proc.pid)
        for _ in range(50):  # ranks orphaned by a killed mpirun leave within about 1 s (STACK-NOTES)
            if not any(alive(pid) and is_swpool(pid) for pid in ranks):
                break
            await asyncio.sleep(0.1)
        if self.instance is not None:
            self.instance.clean_pool_files()  # what ZeroMQ and Open MPI leave after an unclean death

    @staticmethod
    def _signal_group(pgid: int, sig: int) -> None:
        try:
            os.killpg(pgid, sig)
        except OSError:
            pass

    async def _pipe_output(self, proc: asyncio.subprocess.Process) -> None:
        assert proc.stdout is not None
        while True:
            line = await proc.stdout.readline()
            if not line:
                return
            text = line.decode(errors="replace").rstrip()
            log.info("pool: %s", text)
            if text.strip("- "):  # mpirun frames its messages with rules of dashes
                self._output.append(text)

    def _spawn(self, coro, name: str) -> None:
        t = asyncio.create_task(coro, name=name)
        self._background.add(t)
        t.add_done_callback(self._background.discard)
        t.add_done_callback(lambda t: t.cancelled() or t.exception() is None or
                            log.warning("%s failed: %s", t.get_name(), t.exception()))
