# test_bind_exposure.py (issue 10, "binding a non-loopback address without a token is refused"): started as
# `uvicorn app.main:app --host 0.0.0.0` settings.host stays 127.0.0.1, so the start-up refusal never ran and a
# client on another host sending `Host: localhost` got every route. The guard now refuses any request that reached
# the server on a non-loopback local address unless a token or allow_open is set.
from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time

import httpx
import pytest

from app.core.guard import GuardMiddleware, exposed_local_address
from tests.conftest import DATA, REPO, test_settings
from tests.e2e.conftest import free_port


def call(guard: GuardMiddleware, server, headers=(("host", "localhost"),)) -> int:
    """Status of one GET /presets through the guard, the connection's local address being `server`."""
    sent = []

    async def app(scope, receive, send):
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

    async def receive():
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message):
        sent.append(message)

    g = GuardMiddleware(app, guard)
    scope = {"type": "http", "method": "GET", "path": "/presets", "server": server,
             "headers": [(k.encode(), v.encode()) for k, v in headers]}
    asyncio.run(g(scope, receive, send))
    return sent[0]["status"]


def test_exposed_local_addresses():
    for server in (("0.0.0.0", 1), ("192.0.2.2", 8000), ("10.1.2.3", 80), ("2001:db8::1", 80), ("fe80::1%eth0", 80)):
        assert exposed_local_address(server), server
    for server in (None, ("127.0.0.1", 8000), ("127.3.4.5", 1), ("::1", 80), ("[::1]", 80), ("testserver", 80)):
        assert not exposed_local_address(server), server


def test_a_request_on_a_public_address_is_refused_without_token_or_opt_in(tmp_path):
    plain = test_settings(tmp_path)  # host 127.0.0.1 as `uvicorn --host 0.0.0.0` leaves it
    assert call(plain, ("192.0.2.2", 8000)) == 403
    assert call(plain, ("127.0.0.1", 8000)) == 200
    assert call(plain, None) == 200  # a Unix socket
    assert call(test_settings(tmp_path, allow_open=True), ("192.0.2.2", 8000)) == 200
    token = test_settings(tmp_path, api_token="t0ken")
    assert call(token, ("192.0.2.2", 8000)) == 401
    assert call(token, ("192.0.2.2", 8000), (("host", "localhost"), ("authorization", "Bearer t0ken"))) == 200


def public_address() -> str | None:
    """An IPv4 address of this host other than loopback, or None."""
    out = subprocess.run(["ip", "-4", "-o", "addr"], capture_output=True, text=True).stdout
    for line in out.splitlines():
        address = line.split()[3].split("/")[0]
        if not address.startswith("127."):
            return address
    return None


@pytest.fixture
def local_non_loopback_address():
    """A non-loopback IPv4 address the server can be reached on: the host's own, or (a host with loopback only,
    as root, which CI is) TEST-NET-1's 192.0.2.77 added to lo for the test and removed after it."""
    address = public_address()
    if address is not None:
        yield address
        return
    added = "192.0.2.77"
    result = subprocess.run(["ip", "addr", "add", f"{added}/32", "dev", "lo"], capture_output=True, text=True)
    assert result.returncode == 0, f"no non-loopback address here and none could be added (root needed): {result.stderr}"
    try:
        yield added
    finally:
        subprocess.run(["ip", "addr", "del", f"{added}/32", "dev", "lo"], capture_output=True)


def test_uvicorn_on_every_address_refuses_a_remote_client_with_a_loopback_host(tmp_path, local_non_loopback_address):
    address = local_non_loopback_address
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(REPO / "server"), "SHEARWATER_POOL_AUTOSTART": "false",
           "SHEARWATER_UPLOAD_DIR": str(tmp_path / "up"), "SHEARWATER_DATA_DIRS": f'["{DATA}"]'}
    for key in ("SHEARWATER_API_TOKEN", "SHEARWATER_ALLOW_OPEN", "SHEARWATER_HOST"):
        env.pop(key, None)
    proc = subprocess.Popen([sys.executable, "-m", "uvicorn", "--app-dir", str(REPO / "server"), "app.main:app",
                             "--host", "0.0.0.0", "--port", str(port)], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                local = httpx.get(f"http://127.0.0.1:{port}/presets", timeout=2)
                break
            except httpx.TransportError:
                assert proc.poll() is None and time.monotonic() < deadline, "uvicorn did not start"
                time.sleep(0.2)
        assert local.status_code == 200  # on loopback it serves as before
        for path in ("/presets", "/datasets", "/health"):
            remote = httpx.get(f"http://{address}:{port}{path}", headers={"Host": "localhost"}, timeout=5)
            assert remote.status_code == 403, (path, remote.status_code, remote.text[:200])
            assert "API token" in remote.json()["error"]["message"]
    finally:
        proc.terminate()
        proc.wait(10)
