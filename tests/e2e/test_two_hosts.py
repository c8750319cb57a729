# test_two_hosts.py (issue 11): the pool across two hosts made on this machine, through the server, as root (CI is).
#
# scripts/two_hosts.py makes the hosts (two network namespaces joined by a veth pair, 10.251.0.0/24), starts the
# service on one with its pool from a hostfile across both (rank 0 on the far host, reached over TCP with CURVE),
# renders an orbit with every merge method, and the same orbit on a single-host pool. Here: ranks ran in both
# namespaces, bytes crossed the link, every image equals the single-host one byte for byte, and nothing is left.
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO
from tests.e2e.conftest import SWPOOL

spec = importlib.util.spec_from_file_location("two_hosts", REPO / "scripts/two_hosts.py")
two_hosts = importlib.util.module_from_spec(spec)
sys.modules["two_hosts"] = two_hosts  # its dataclasses look their module up
spec.loader.exec_module(two_hosts)

RANKS = 2
FRAMES = 2      # views per method: 4 methods x 2 views on each pool
SIZE = 128


def netns_in_use() -> set[str]:
    """The network namespaces some process is in."""
    found = set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                found.add(os.readlink(f"/proc/{entry}/ns/net"))
            except OSError:
                pass
    return found


def test_the_pool_runs_across_two_hosts_and_renders_what_one_host_does(tmp_path, monkeypatch):
    assert os.geteuid() == 0, "network namespaces need root (CI runs as root)"
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    monkeypatch.setattr(two_hosts, "SWPOOL", SWPOOL)
    summary = None
    try:
        two_hosts.make_hosts()
        summary = two_hosts.compare_orbits(RANKS, FRAMES, SIZE, REPO / "data", tmp_path)
    finally:
        two_hosts.remove_hosts()
    # Torn down: no namespace, no process in them, no veth end left (also after a failure: `finally` above).
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()
    assert not set(two_hosts.HOSTS) & set(listed)
    assert not set(summary["namespaces"]) & netns_in_use(), "a process outlived its namespace"
    assert subprocess.run(["ip", "link", "show", "swva"], capture_output=True).returncode != 0
    # Ranks ran in both namespaces (by their processes and by what they report), none in this one.
    assert len(summary["namespaces"]) == 2 and os.readlink("/proc/self/ns/net") not in summary["namespaces"]
    assert summary["hosts"] == sorted(two_hosts.HOSTS)
    # Bytes crossed the link: at least every frame's compositing exchange and its image back to the server.
    assert summary["link_bytes"] > len(two_hosts.METHODS) * FRAMES * SIZE * SIZE * 4, summary
    # Bitwise equal to the single-host pool for every merge method and view.
    assert set(summary["methods"]) == {"sheared", "1d", "1d-balanced", "2d Pv=1"}
    for name, m in summary["methods"].items():
        assert m["equal"] == m["frames"] == FRAMES, (name, m)
    assert not any(Path(tmp_path).glob("run-*")), "the servers removed their runtime folders"


def test_curve_admits_the_servers_key_only(tmp_path):
    """rank 0 as the CURVE server (swpool --curve), as the supervisor starts it for a tcp:// endpoint off loopback."""
    import json
    import time

    import zmq

    from app.core.settings import Settings
    from app.pool_client import PoolKeys
    from app.supervisor import pool_command, terminate
    from tests.e2e.conftest import free_port

    endpoint = f"tcp://127.0.0.1:{free_port()}"
    settings = Settings(port=free_port(), ranks=1, swpool=SWPOOL, data_dirs=[REPO / "data"], upload_dir=tmp_path / "u",
                        runtime_dir=tmp_path / "run", pool_endpoint=endpoint, pool_curve=True)
    keys = PoolKeys.generate()
    proc = subprocess.Popen(pool_command(settings, 1, curve=keys), env={**os.environ, **keys.pool_environment()},
                            stdout=open(tmp_path / "pool.log", "wb"), stderr=subprocess.STDOUT, start_new_session=True)
    ctx = zmq.Context()

    def ping(public: bytes | None, secret: bytes | None, wait_s: float) -> dict | None:
        sock = ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.SNDTIMEO, 250)  # a refused handshake leaves no peer to queue for
        if public is not None:
            sock.curve_serverkey, sock.curve_publickey, sock.curve_secretkey = keys.pool_public, public, secret
        sock.connect(endpoint)
        deadline = time.monotonic() + wait_s
        try:
            while time.monotonic() < deadline:
                try:
                    sock.send_multipart([b"", json.dumps({"v": 1, "type": "ping", "id": "k"}).encode()])
                except zmq.Again:
                    continue
                if sock.poll(250):
                    return json.loads(sock.recv_multipart()[1])
            return None
        finally:
            sock.close()

    try:
        assert ping(keys.client_public, keys.client_secret, 60) == {"v": 1, "type": "ping", "id": "k", "ok": True,
                                                                   "ranks": 1}
        stranger_public, stranger_secret = zmq.curve_keypair()
        assert ping(stranger_public, stranger_secret, 1.5) is None  # a valid CURVE client, but not the server's key
        assert ping(None, None, 1.5) is None                         # no CURVE at all
        assert proc.poll() is None
    finally:
        ctx.term()
        terminate(proc, 5)
    assert b"refused a client whose CURVE key is not the server's" in (tmp_path / "pool.log").read_bytes()
