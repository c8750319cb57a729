# test_supervisor.py: the supervisor and pool client where no pool is needed: a missing binary, a pool
# process that exits at once, an endpoint nobody serves (timeouts, the stuck rule, closing fails waiters), the
# instance's endpoint lock, and the mpirun command line (loopback transports, hostfile, CURVE).
# The supervisor against the real pool is tested in tests/e2e/.
from __future__ import annotations

import asyncio
import os
import time

import pytest
import zmq.asyncio

from app.core.metrics import Metrics
from app.core.settings import Settings
from app.pool_client import PoolClient, PoolKeys, PoolTimeout, PoolUnavailable, header
from app.progress import ProgressTracker
from app.pool_instance import EndpointInUse, PoolInstance
from app.supervisor import Supervisor, descendants, pool_command, uses_ping_socket, wants_curve


def settings(tmp_path, **kw) -> Settings:
    values = dict(ranks=1, data_dirs=[tmp_path / "d"], upload_dir=tmp_path / "u",
                  pool_endpoint=f"ipc://{tmp_path}/pool.sock", startup_timeout_s=1.0, restart_backoff_max_s=0.5)
    values.update(kw)
    return Settings(**values)


async def wait_for(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.02)
    return False


async def test_missing_binary_means_503_and_a_clear_error(tmp_path):
    progress = ProgressTracker()
    sup = Supervisor(settings(tmp_path, swpool=tmp_path / "no-such-swpool"), Metrics(), progress)
    first = sup.start()
    assert await wait_for(lambda: sup.info().last_error is not None)
    assert "no-such-swpool" in sup.info().last_error
    assert sup.state in ("starting", "restarting")
    with pytest.raises(PoolUnavailable) as e:
        await sup.request(header("ping"))
    assert e.value.retry_after >= 1
    assert progress.get(first).state == "failed"
    t0 = time.monotonic()
    await sup.stop()
    assert time.monotonic() - t0 < 3 and sup.state == "stopped"


async def test_a_pool_that_exits_while_starting_is_noticed_at_once(tmp_path):
    sup = Supervisor(settings(tmp_path, mpirun="/bin/false", swpool="/bin/true", startup_timeout_s=20),
                     Metrics(), ProgressTracker())
    t0 = time.monotonic()
    sup.start()
    assert await wait_for(lambda: "exited with code 1" in (sup.info().last_error or ""), timeout=10)
    assert time.monotonic() - t0 < 10         # not the 20 s start-up timeout
    assert await wait_for(lambda: sup.info().restarts >= 1, timeout=10)  # and it tries again
    assert sup.state in ("starting", "restarting")
    await sup.stop()


async def test_client_timeouts_and_the_stuck_rule_without_a_pool(tmp_path):
    ctx = zmq.asyncio.Context()
    client = PoolClient(ctx, f"ipc://{tmp_path}/nobody.sock", generation=1)
    client.open()
    t0 = time.monotonic()
    with pytest.raises(PoolTimeout):
        await client.request(header("status"), timeout_s=0.1, budget_s=0.3)
    assert time.monotonic() - t0 < 0.5
    assert client.outstanding == 1            # the pool might still answer it: it stays accounted for
    assert client.stuck() is None             # within its budget
    with pytest.raises(PoolTimeout):          # a ping is answered out of turn: neither queued nor "being served"
        await client.request(header("ping"), timeout_s=0.1, budget_s=0.1)
    assert client.outstanding == 1
    await asyncio.sleep(0.35)
    assert "status" in client.stuck()
    waiter = asyncio.create_task(client.request(header("status"), timeout_s=10, budget_s=10))
    await asyncio.sleep(0.05)
    client.close(PoolUnavailable("gone", 4))
    with pytest.raises(PoolUnavailable) as e:
        await waiter
    assert e.value.retry_after == 4
    with pytest.raises(PoolUnavailable):
        await client.request(header("ping"), timeout_s=1, budget_s=1)
    ctx.term()


def test_descendants_of_this_process_are_found(tmp_path):
    import subprocess
    child = subprocess.Popen(["sleep", "5"])
    try:
        import os
        assert child.pid in descendants(os.getpid())
    finally:
        child.kill()
        child.wait()


def test_each_port_gets_its_own_endpoint_and_folder(tmp_path):
    a = Settings(port=8101, runtime_dir=None, data_dirs=[tmp_path])
    b = Settings(port=8102, runtime_dir=None, data_dirs=[tmp_path])
    assert a.pool_endpoint != b.pool_endpoint and a.runtime_dir != b.runtime_dir
    assert a.pool_endpoint == f"ipc://{a.runtime_dir}/pool.sock" and "8101" in a.runtime_dir.name


def test_a_live_owner_keeps_its_endpoint_and_a_dead_ones_is_taken_over(tmp_path):
    import os
    import subprocess
    import sys
    s = settings(tmp_path, runtime_dir=tmp_path / "run-a")
    other = settings(tmp_path, runtime_dir=tmp_path / "run-b", port=8002)  # its own folder, the same endpoint
    first = PoolInstance(s)
    first.acquire()
    with pytest.raises(EndpointInUse) as e:
        PoolInstance(other).acquire()
    assert f"pid {os.getpid()}" in str(e.value) and s.pool_endpoint in str(e.value)
    assert not (tmp_path / "run-b").exists()  # the refused server leaves nothing behind
    first.release()
    assert not (tmp_path / "run-a").exists() and not first.lock.exists()
    # A server that died holding the lock: the kernel dropped its flock, its file is stale and is taken over.
    code = ("import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o600); "
            "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, b'999999 1'); os._exit(0)")
    subprocess.run([sys.executable, "-c", code, str(first.lock)], check=True)
    assert first.lock.exists()
    (tmp_path / "pool.sock").write_text("")  # not a socket: left alone
    again = PoolInstance(other)
    again.acquire()
    assert first.lock.read_text().split() == [str(os.getpid()), "8002"]
    again.release()


def test_pool_command_keeps_open_mpi_on_loopback_unless_told(tmp_path):
    single = pool_command(settings(tmp_path), 2)
    for name in ("oob_tcp_if_include", "btl_tcp_if_include"):
        assert single[single.index(name) + 1] == "lo"
    assert single[single.index("btl") + 1] == "self,vader" and "--hostfile" not in single
    assert "--curve" not in single
    if os.geteuid() == 0:  # CI: the pool gets a network namespace with loopback only
        assert single[:2] == ["unshare", "--net"]
    hosts = tmp_path / "hosts"
    multi = settings(tmp_path, hostfile=hosts, ranks_per_host=2, mpi_interface="10.251.0.0/24",
                     pool_endpoint="tcp://10.251.0.2:5555")
    keys = PoolKeys.generate()
    cmd = pool_command(multi, 4, curve=keys)
    assert cmd[0] == "mpirun" and cmd[cmd.index("--hostfile") + 1] == str(hosts)
    assert cmd[cmd.index("--npernode") + 1] == "2" and cmd[cmd.index("btl") + 1] == "self,vader,tcp"
    assert cmd[cmd.index("oob_tcp_if_include") + 1] == "10.251.0.0/24"
    assert "--curve" in cmd and "SHEARWATER_POOL_SECRET_KEY" in cmd  # forwarded by name (-x) ...
    assert keys.pool_secret.decode() not in " ".join(cmd)               # ... never on the command line
    assert wants_curve(multi) and not wants_curve(settings(tmp_path))
    assert not wants_curve(settings(tmp_path, pool_endpoint="tcp://127.0.0.1:5555"))
    assert wants_curve(settings(tmp_path, pool_endpoint="tcp://127.0.0.1:5555", pool_curve=True))


def test_pool_command_passes_the_estimate_switch(tmp_path):
    on, off = pool_command(settings(tmp_path), 2), pool_command(settings(tmp_path, estimate=False), 2)
    assert on[on.index("--estimate") + 1] == "true"
    assert off[off.index("--estimate") + 1] == "false"


def test_a_tcp_endpoint_keeps_the_hosts_network(tmp_path):
    from app.pool_client import PoolError
    docker = settings(tmp_path, pool_endpoint="tcp://127.0.0.1:5555", pool_bind_endpoint="tcp://0.0.0.0:5555")
    assert pool_command(docker, 2)[0] == "mpirun"  # the frontend container must reach rank 0
    with pytest.raises(PoolError, match="pool_private_network needs an ipc:// endpoint"):
        pool_command(settings(tmp_path, pool_endpoint="tcp://127.0.0.1:5555", pool_private_network=True), 2)
    assert pool_command(settings(tmp_path, pool_private_network=False), 2)[0] == "mpirun"


def test_without_root_the_pool_gets_a_user_namespace_and_is_root_in_it(tmp_path, monkeypatch):
    import app.supervisor as sup
    monkeypatch.setattr(sup.os, "geteuid", lambda: 1000)
    monkeypatch.setattr(sup, "_namespace_works", lambda prefix: True)
    cmd = pool_command(settings(tmp_path), 2)
    assert cmd[:5] == ["unshare", "--user", "--map-root-user", "--net", "--"]
    assert "--allow-run-as-root" in cmd  # mpirun is root inside its user namespace
    monkeypatch.setattr(sup, "_namespace_works", lambda prefix: False)  # none can be made here: the host's network
    cmd = pool_command(settings(tmp_path), 2)
    assert cmd[0] == "mpirun" and "--allow-run-as-root" not in cmd


def test_pool_command_makes_waiting_ranks_yield_unless_told(tmp_path):
    """Open MPI's mpi_yield_when_idle on by default (a rank waiting inside MPI yields its core to the server
    and the other rank), off with settings.mpi_yield_when_idle = False."""
    on = pool_command(settings(tmp_path), 2)
    off = pool_command(settings(tmp_path, mpi_yield_when_idle=False), 2)
    assert on[on.index("mpi_yield_when_idle") - 1] == "--mca" and on[on.index("mpi_yield_when_idle") + 1] == "1"
    assert on.index("mpi_yield_when_idle") < on.index(str(settings(tmp_path).swpool))  # mpirun's option, not swpool's
    assert "mpi_yield_when_idle" not in off


def test_the_ping_sockets_file_goes_with_the_pool(tmp_path):
    """ENDPOINT.ping, like ENDPOINT, is removed when the instance clears the pool's files (a killed pool leaves
    both): the runtime folder is then empty and goes at release."""
    import socket as pysocket
    s = settings(tmp_path, runtime_dir=tmp_path / "run-p", pool_endpoint=f"ipc://{tmp_path}/run-p/pool.sock")
    inst = PoolInstance(s)
    inst.acquire()
    files = []
    for path in (tmp_path / "run-p" / "pool.sock", tmp_path / "run-p" / "pool.sock.ping"):
        sock = pysocket.socket(pysocket.AF_UNIX)
        sock.bind(str(path))  # a socket file nobody serves, as a killed pool leaves it
        files.append((path, sock))
    inst.release()
    for path, sock in files:
        sock.close()
        assert not path.exists(), path
    assert not (tmp_path / "run-p").exists()


def fake_swpool(tmp_path, knows_ping_endpoint: bool):
    path = tmp_path / ("swpool-new" if knows_ping_endpoint else "swpool-old")
    path.write_bytes(b"\x7fELF...--endpoint..." + (b"--ping-endpoint..." if knows_ping_endpoint else b""))
    return path


def test_pool_command_gives_an_ipc_pool_a_ping_socket_of_its_own(tmp_path):
    """A managed ipc pool gets --ping-endpoint ENDPOINT.ping (rank 0's main thread then owns the requests' socket)
    and the heartbeat connects there; tcp, settings.pool_ping_socket = False, an external pool, or a swpool build
    that does not know the option (a baseline of an A/B run): pings on the endpoint itself, no --ping-endpoint."""
    new, old = fake_swpool(tmp_path, True), fake_swpool(tmp_path, False)
    s = settings(tmp_path, swpool=new)
    cmd = pool_command(s, 2)
    assert cmd[cmd.index("--ping-endpoint") + 1] == f"ipc://{tmp_path}/pool.sock.ping" == s.ping_endpoint
    assert cmd.index("--ping-endpoint") > cmd.index(str(s.swpool))  # swpool's option, not mpirun's
    assert uses_ping_socket(s)
    assert "--ping-endpoint" not in pool_command(settings(tmp_path, swpool=old), 2)
    assert not uses_ping_socket(settings(tmp_path, swpool=old))
    assert "--ping-endpoint" not in pool_command(settings(tmp_path, swpool=new, pool_ping_socket=False), 2)
    assert settings(tmp_path, pool_ping_socket=False).ping_endpoint is None
    assert "--ping-endpoint" not in pool_command(settings(tmp_path, swpool=new, pool_endpoint="tcp://127.0.0.1:5555",
                                                          pool_private_network=False), 2)
    assert settings(tmp_path, pool_manage=False).ping_endpoint is None


async def test_the_heartbeat_pings_the_ping_socket(tmp_path):
    """The supervisor's start-up ping goes to the requests' endpoint, its heartbeat to ENDPOINT.ping: a stand-in
    pool (two ROUTERs) counts the pings each gets: the heartbeat's go to the ping socket."""
    fake = tmp_path / "fake-mpirun"  # stays up; the stand-in sockets below play rank 0
    fake.write_text("#!/bin/sh\nexec sleep 1000\n")
    fake.chmod(0o755)
    s = settings(tmp_path, mpirun=str(fake), swpool=fake_swpool(tmp_path, True), heartbeat_interval_s=0.05,
                 heartbeat_timeout_s=0.2, heartbeat_misses=2, startup_timeout_s=5)
    ctx = zmq.asyncio.Context()
    main, pings = ctx.socket(zmq.ROUTER), ctx.socket(zmq.ROUTER)
    seen = {"main": 0, "ping": 0}

    async def serve(sock, name):
        while True:
            frames = await sock.recv_multipart()
            seen[name] += 1
            h = __import__("json").loads(frames[-1])
            await sock.send_multipart(frames[:-1] + [__import__("json").dumps(
                {"v": 1, "id": h.get("id"), "type": "ping", "ok": True, "ranks": 1}).encode()])

    tasks = [asyncio.create_task(serve(main, "main")), asyncio.create_task(serve(pings, "ping"))]
    sup = Supervisor(s, Metrics(), ProgressTracker())
    try:
        sup.start()
        assert await wait_for(lambda: sup.info().pid is not None)  # after the instance cleared stale socket files
        main.bind(s.pool_endpoint)
        pings.bind(s.ping_endpoint)
        assert await wait_for(lambda: sup.state == "up", timeout=5), sup.info()
        assert await wait_for(lambda: seen["ping"] >= 4, timeout=5), seen
        assert sup.state == "up" and seen["main"] >= 1
    finally:
        await sup.stop()
        for t in tasks:
            t.cancel()
        main.close(0)
        pings.close(0)
        ctx.term()


async def test_a_render_the_pool_never_answers_ends_504_on_the_supervisors_own_timer(tmp_path):
    # render() puts no timer of its own around the supervisor (times_out_itself): its client's timer must end it.
    from app.catalog import DatasetCatalog
    from app.errors import ApiError
    from app.models import RenderRequest
    from app.render_service import render

    from pathlib import Path
    s = settings(tmp_path, request_timeout_s=0.2, data_dirs=[Path(__file__).resolve().parents[2] / "data"])
    sup = Supervisor(s, Metrics(), ProgressTracker())
    assert sup.times_out_itself
    ctx = zmq.asyncio.Context()
    sup._client = PoolClient(ctx, f"ipc://{tmp_path}/nobody.sock", generation=1)
    sup._client.open()
    sup._state, sup._ranks = "up", 1
    catalog = DatasetCatalog(s)
    assert await catalog.exists("cthead")
    t0 = time.monotonic()
    with pytest.raises(ApiError) as e:
        await render(RenderRequest(dataset="cthead", width=8, height=8), pool=sup, catalog=catalog, settings=s,
                     metrics=Metrics())
    assert e.value.status_code == 504 and time.monotonic() - t0 < 0.6
    sup._client.close(PoolUnavailable("done"))
    ctx.term()


def test_pool_command_passes_batch_rounds_only_when_set(tmp_path, monkeypatch):
    assert "--batch-rounds" not in pool_command(settings(tmp_path), 2)  # swpool's default (4); an older swpool still starts
    cmd = pool_command(settings(tmp_path, batch_rounds=3), 2)
    assert cmd[cmd.index("--batch-rounds") + 1] == "3"
    monkeypatch.setenv("SHEARWATER_BATCH_ROUNDS", "4")
    cmd = pool_command(Settings(ranks=1, data_dirs=[tmp_path / "d"], upload_dir=tmp_path / "u",
                                pool_endpoint=f"ipc://{tmp_path}/pool.sock"), 2)
    assert cmd[cmd.index("--batch-rounds") + 1] == "4"
    with pytest.raises(ValueError):
        settings(tmp_path, batch_rounds=0)
