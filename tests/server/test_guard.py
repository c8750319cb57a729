# test_guard.py: the API token (settings.api_token), the start-up refusal of an open bind, the Host and Origin checks.
from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
import yaml
from starlette.testclient import WebSocketDenialResponse

from app.core.guard import exposure_error
from app.core.settings import Settings
from app.main import create_app
from tests.conftest import REPO, test_settings
from tests.server.test_ws import next_frame, view

TOKEN = "s3cret-token"


# --- Token
@pytest.fixture
def token_client(make_client, fake_pool):
    return make_client(fake_pool, api_token=TOKEN)


def test_routes_need_the_token(token_client):
    for method, path in [("GET", "/presets"), ("GET", "/datasets"), ("GET", "/metrics"), ("GET", "/progress"),
                         ("GET", "/docs"), ("GET", "/openapi.json"), ("POST", "/render"), ("POST", "/pool"),
                         ("POST", "/datasets")]:
        r = token_client.request(method, path, json={} if method == "POST" else None)
        assert r.status_code == 401, (method, path, r.status_code)
        assert r.headers["www-authenticate"] == "Bearer"
        error = r.json()["error"]
        assert error["code"] == "unauthorized" and error["field"] == "Authorization"
        assert TOKEN not in r.text


def test_bearer_header_and_cookie_are_accepted(token_client):
    assert token_client.get("/presets", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert token_client.get("/presets", headers={"Cookie": f"other=1; shearwater_token={TOKEN}"}).status_code == 200
    r = token_client.post("/render", json={"dataset": "cthead", "width": 16, "height": 16},
                          headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 200
    assert token_client.get("/presets", headers={"Authorization": "Bearer wrong"}).status_code == 401
    assert token_client.get("/presets", headers={"Cookie": "shearwater_token=wrong"}).status_code == 401


def test_health_and_the_viewer_files_are_open(token_client):
    assert token_client.get("/health").status_code == 200
    for path in ("/", "/index.html", "/viewer.js", "/viewer.css"):
        assert token_client.get(path).status_code == 200, path


def test_websocket_needs_the_token_cookie(token_client):
    with pytest.raises(WebSocketDenialResponse) as denied:
        with token_client.websocket_connect("/ws"):
            pass
    assert denied.value.status_code == 401 and TOKEN not in denied.value.text
    with token_client.websocket_connect("/ws", headers={"Cookie": f"shearwater_token={TOKEN}"}) as ws:
        ws.send_text(view(40))
        header, _ = next_frame(ws)
        assert header["type"] == "frame"


def test_no_token_means_open(client):
    assert client.get("/presets").status_code == 200
    assert Settings(_env_file=None, api_token="").api_token is None  # SHEARWATER_API_TOKEN= from compose


def test_the_viewer_sends_the_cookie_the_server_reads():
    js = (REPO / "web/viewer.js").read_text()
    assert "shearwater_token=" in js and "status === 401" in js


# --- Binding a public address
def test_open_bind_is_refused_without_token_or_opt_in(tmp_path):
    with pytest.raises(SystemExit, match="SHEARWATER_API_TOKEN.*SHEARWATER_ALLOW_OPEN"):
        create_app(test_settings(tmp_path, host="0.0.0.0"))
    for host in ("0.0.0.0", "192.168.1.5", "myhost.example", "::"):
        assert exposure_error(test_settings(tmp_path, host=host)) is not None, host
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.2"):
        assert exposure_error(test_settings(tmp_path, host=host)) is None, host
    assert exposure_error(test_settings(tmp_path, host="0.0.0.0", api_token=TOKEN)) is None
    assert exposure_error(test_settings(tmp_path, host="0.0.0.0", allow_open=True)) is None


def test_python_m_app_refuses_an_open_bind():
    env = {**os.environ, "PYTHONPATH": str(REPO / "server"), "SHEARWATER_HOST": "0.0.0.0", "SHEARWATER_PORT": "1"}
    env.pop("SHEARWATER_API_TOKEN", None)
    env.pop("SHEARWATER_ALLOW_OPEN", None)
    r = subprocess.run([sys.executable, "-m", "app"], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "refusing to listen on '0.0.0.0'" in r.stderr


def test_docker_compose_frontend_starts(monkeypatch):
    """The frontend binds 0.0.0.0 in its container: its environment must pass the start-up check."""
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    env = compose["services"]["frontend"]["environment"]
    for key, value in env.items():
        value = re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: os.environ.get(m.group(1), m.group(2)), str(value))
        if key.startswith("SHEARWATER_") and key not in ("SHEARWATER_DATA_DIRS", "SHEARWATER_UPLOAD_DIR"):
            monkeypatch.setenv(key, value)
    s = Settings(_env_file=None)
    assert s.host == "0.0.0.0" and exposure_error(s) is None


# --- Host and Origin
def test_foreign_host_is_refused(make_client, fake_pool):
    client = make_client(fake_pool, allowed_hosts=[])  # the defaults: loopback names and settings.host
    for host in ("evil.example", "evil.example:8000", "127.0.0.1.evil.example"):
        r = client.get("/presets", headers={"Host": host})
        assert r.status_code == 400, host
        assert r.json()["error"]["field"] == "Host" and "Host" in r.json()["error"]["message"]
    for host in ("127.0.0.1:8000", "localhost", "LOCALHOST:1", "[::1]:8000"):
        assert client.get("/presets", headers={"Host": host}).status_code == 200, host
    assert client.get("/health", headers={"Host": "evil.example"}).status_code == 400  # rebinding reads nothing


def test_allowed_hosts_setting(make_client, fake_pool, tmp_path):
    client = make_client(fake_pool, allowed_hosts=["render.lab.example"])
    assert client.get("/presets", headers={"Host": "render.lab.example:8000"}).status_code == 200
    assert client.get("/presets", headers={"Host": "other.example"}).status_code == 400
    assert make_client(fake_pool, allowed_hosts=["*"]).get("/presets", headers={"Host": "x.example"}).status_code == 200
    bound = make_client(fake_pool, host="10.1.2.3", allow_open=True, allowed_hosts=[])
    assert bound.get("/presets", headers={"Host": "10.1.2.3:8000"}).status_code == 200


def test_foreign_origin_cannot_change_state(client, fake_pool):
    evil = {"Origin": "https://evil.example"}
    for method, path, kwargs in [("POST", "/render", {"json": {"dataset": "cthead", "width": 8, "height": 8}}),
                                 ("POST", "/pool", {"json": {"ranks": 3}}),
                                 ("POST", "/datasets", {"files": {"file": ("x.nrrd", b"NRRD0004\n", "text/plain")}}),
                                 ("POST", "/datasets/cthead/load", {}), ("DELETE", "/datasets/cthead", {})]:
        r = client.request(method, path, headers=evil, **kwargs)
        assert r.status_code == 403, (method, path)
        assert r.json()["error"] == {"code": "forbidden", "field": "Origin", "message": r.json()["error"]["message"]}
        assert "Origin" in r.json()["error"]["message"]
    assert fake_pool.restarted_with == [] and not any(q["type"] == "render" for q in fake_pool.requests)
    assert client.get("/presets", headers=evil).status_code == 200  # reads are not state-changing
    for origin in ("http://testserver", None):  # same origin, or not from a browser page
        headers = {"Origin": origin} if origin else {}
        r = client.post("/render", json={"dataset": "cthead", "width": 8, "height": 8}, headers=headers)
        assert r.status_code == 200, origin
    r = client.post("/render", json={"dataset": "cthead", "width": 8, "height": 8}, headers={"Origin": "null"})
    assert r.status_code == 403


def test_websocket_refuses_a_foreign_origin(client):
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect("/ws", headers={"Origin": "https://evil.example"}):
            pass
    assert denied.value.status_code == 403 and denied.value.json()["error"]["field"] == "Origin"
    with client.websocket_connect("/ws", headers={"Origin": "http://testserver"}) as ws:
        ws.send_text(view(10))
        assert next_frame(ws)[0]["type"] == "frame"


def test_allowed_origins_setting(make_client, fake_pool):
    client = make_client(fake_pool, allowed_origins=["https://viewer.lab.example"])
    body = {"dataset": "cthead", "width": 8, "height": 8}
    assert client.post("/render", json=body, headers={"Origin": "https://viewer.lab.example"}).status_code == 200
    assert client.post("/render", json=body, headers={"Origin": "https://evil.example"}).status_code == 403


# --- POST /pool: administrative
def test_pool_restart_is_rate_limited(make_client, fake_pool):
    client = make_client(fake_pool, pool_restart_interval_s=30)
    assert client.post("/pool", json={"ranks": 3}).status_code == 202
    r = client.post("/pool", json={"ranks": 2})
    assert r.status_code == 429 and 1 <= int(r.headers["retry-after"]) <= 30
    assert r.json()["error"]["code"] == "rate_limited" and "pool_restart_interval_s" in r.json()["error"]["message"]
    assert fake_pool.restarted_with == [3]
    again = make_client(fake_pool, pool_restart_interval_s=0)
    assert again.post("/pool", json={"ranks": 2}).status_code == 202
    assert again.post("/pool", json={"ranks": 3}).status_code == 202


def test_pool_restart_needs_the_token(token_client, fake_pool):
    assert token_client.post("/pool", json={"ranks": 3}).status_code == 401
    r = token_client.post("/pool", json={"ranks": 3}, headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 202 and fake_pool.restarted_with == [3]


# --- The header pass the guard and the render fast path share
def test_picked_takes_the_last_value_or_the_first_for_the_names_asked():
    from app.core.guard import GUARD_HEADERS, picked

    slots = {name: slot for slot, name in enumerate(GUARD_HEADERS + (b"accept",))}
    headers = [(b"host", b"127.0.0.1"), (b"accept", b"application/json"), (b"x-other", b"1"),
               (b"host", b"evil.example"), (b"accept", b"image/png")]
    # A repeated Host is judged by its last value, as every layer reads it, so a loopback first value hides nothing.
    assert picked(headers, slots) == [b"evil.example", None, None, None, b"image/png"]
    assert picked(headers, slots, frozenset({b"accept"})) == [b"evil.example", None, None, None, b"application/json"]
    assert picked([], slots) == [None] * 5
