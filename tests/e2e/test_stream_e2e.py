# test_stream_e2e.py: the WebSocket stream and the supervisor against the real pool: independent clients,
# interactive then still frames, a pool killed mid-stream (503, then recovery without restarting the
# server), and a stuck pool (stopped ranks: noticed by the timeouts, restarted).
from __future__ import annotations

import io
import json
import os
import signal
import struct
import time

import httpx
import numpy as np
import pytest
from PIL import Image
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.e2e.conftest import start_service, stop_service

pytestmark = pytest.mark.e2e

RECOVERY_S = 30


def ws_url(service) -> str:
    return service.url.replace("http://", "ws://") + "ws"


def update(azimuth, moving=False, **extra) -> str:
    return json.dumps({"type": "view", "moving": moving, "dataset": "cthead", "width": 96, "height": 96,
                       "transfer_function": "ct-bone", "method": "1d",
                       "view": {"azimuth": azimuth, "elevation": 20}, **extra})


def receive(ws, timeout=30.0):
    """(header, image) for a frame, or (message, None) for a text message."""
    msg = ws.recv(timeout=timeout)
    if isinstance(msg, str):
        return json.loads(msg), None
    n = struct.unpack(">I", msg[:4])[0]
    return json.loads(msg[4:4 + n]), msg[4 + n:]


def frame_for(ws, azimuth, quality="still", timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        header, image = receive(ws, timeout=max(0.1, deadline - time.monotonic()))
        if image is not None and header["view"]["azimuth"] == azimuth and header["quality"] == quality:
            return header, image
    raise AssertionError(f"no {quality} frame for azimuth {azimuth}")


def pixels(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGBA"))


def test_frames_are_not_deflated_again(service):
    """websockets' client offers permessage-deflate; the service declines it (settings.ws_per_message_deflate is
    off): its frames are PNG or JPEG already. The frame still arrives whole."""
    with connect(ws_url(service), max_size=None) as ws:
        assert "permessage-deflate" in (ws.request.headers.get("Sec-WebSocket-Extensions") or "")
        assert ws.response.headers.get("Sec-WebSocket-Extensions") is None
        ws.send(update(30))
        header, image = frame_for(ws, 30)
        assert image[:8] == b"\x89PNG\r\n\x1a\n" and pixels(image).shape == (96, 96, 4)


def test_a_viewer_over_the_limit_gets_the_reason_in_its_close(tmp_path):
    """Through uvicorn, a close before the accept would be an HTTP 403 with no reason: the refused viewer's
    handshake completes, and its close says 1013 and why."""
    svc = start_service(tmp_path, SHEARWATER_WS_MAX_CLIENTS=1)
    try:
        with connect(ws_url(svc), max_size=None) as first:
            first.send(update(40))
            frame_for(first, 40)
            with connect(ws_url(svc)) as second:
                with pytest.raises(ConnectionClosed) as refused:
                    second.recv(timeout=10)
            assert refused.value.rcvd is not None and refused.value.rcvd.code == 1013
            assert refused.value.rcvd.reason == "too many viewers: ws_max_clients is 1; try again later"
    finally:
        stop_service(svc)


def test_two_clients_keep_independent_views(service):
    with connect(ws_url(service), max_size=None) as a, connect(ws_url(service), max_size=None) as b:
        a.send(update(10))
        b.send(update(100))
        _, ia = frame_for(a, 10)
        hb, ib = frame_for(b, 100)
        a.send(update(250))
        _, ia2 = frame_for(a, 250)
        assert hb["ranks"] == 2 and "render" in hb["timings_ms"]
        with httpx.Client(base_url=service.url, timeout=30) as c:
            for az, img in ((10, ia), (100, ib), (250, ia2)):
                r = c.post("/render", json={"dataset": "cthead", "width": 96, "height": 96, "transfer_function": "ct-bone",
                                            "method": "1d", "view": {"azimuth": az, "elevation": 20}})
                assert np.array_equal(pixels(img), pixels(r.content)), az
        assert not np.array_equal(pixels(ia), pixels(ib))
        b.send(json.dumps({"type": "view", "width": 80, "height": 80}))   # b's view is still its own
        deadline = time.monotonic() + 30
        while True:
            hb, ib = receive(b)
            if ib is not None and hb["width"] == 80 and hb["quality"] == "still":
                break
            assert time.monotonic() < deadline
        assert hb["view"]["azimuth"] == 100


def test_interactive_frames_while_moving_then_a_still_frame(service):
    with connect(ws_url(service), max_size=None) as ws:
        for az in range(0, 60, 3):
            ws.send(update(az, moving=True))
        header, image = frame_for(ws, 57, quality="still")   # the view rests: full quality, by the server's timer
        assert header["content_type"] == "image/png" and pixels(image).shape[:2] == (96, 96)
        ws.send(update(58, moving=True))
        h, img = frame_for(ws, 58, quality="interactive")
        # ws_interactive_scale is 1 by default: interactive frames at the requested size, as JPEG
        assert h["content_type"] == "image/jpeg" and Image.open(io.BytesIO(img)).size == (96, 96)


def test_killing_the_pool_mid_stream_gives_503_then_recovery(service):
    server_pid = service.proc.pid
    before = service.health()["pool"]
    with connect(ws_url(service), max_size=None) as ws:
        ws.send(update(5))
        frame_for(ws, 5)
        ranks = service.rank_pids()
        assert ranks
        os.kill(ranks[0], signal.SIGKILL)
        ws.send(update(6, moving=True))
        with httpx.Client(base_url=service.url, timeout=30) as c:
            t0 = time.monotonic()
            r = c.post("/render", json={"dataset": "cthead", "width": 32, "height": 32})
            assert r.status_code == 503, r.text
            assert int(r.headers["retry-after"]) >= 1
            assert time.monotonic() - t0 < 15           # answered, not left hanging
            deadline = time.monotonic() + RECOVERY_S
            while True:
                r = c.post("/render", json={"dataset": "cthead", "width": 32, "height": 32})
                if r.status_code == 200:
                    break
                assert r.status_code == 503 and "retry-after" in r.headers
                assert time.monotonic() < deadline, "the pool did not come back"
                time.sleep(0.2)
        seen_503 = False
        ws.send(update(7))
        deadline = time.monotonic() + RECOVERY_S
        while True:                                      # same socket: the stream carries on by itself
            header, image = receive(ws)
            if image is None and header.get("status") == 503:
                seen_503 = True
            if image is not None and header["view"]["azimuth"] == 7 and header["quality"] == "still":
                break
            assert time.monotonic() < deadline
        assert seen_503, "the stream did not report the outage"
    after = service.wait_up(newer_than=before["generation"] - 1)
    assert after["pool"]["generation"] > before["generation"] and after["pool"]["restarts"] > before["restarts"]
    assert service.proc.pid == server_pid and service.proc.poll() is None
    assert all(not _alive(p) for p in ranks)


def test_a_stuck_pool_is_noticed_and_restarted(service):
    before = service.health()["pool"]
    ranks = service.rank_pids()
    for pid in ranks:
        os.kill(pid, signal.SIGSTOP)
    try:
        with httpx.Client(base_url=service.url, timeout=60) as c:
            t0 = time.monotonic()
            r = c.post("/render", json={"dataset": "cthead", "width": 32, "height": 32})
            waited = time.monotonic() - t0
            assert r.status_code == 503, r.text
            assert waited < 15, waited                    # render budget 5 s + teardown
            after = service.wait_up(timeout=RECOVERY_S, newer_than=before["generation"])
            assert c.post("/render", json={"dataset": "cthead", "width": 32, "height": 32}).status_code == 200
        assert "stuck" in (after["pool"]["last_error"] or "") or "ping" in (after["pool"]["last_error"] or "")
    finally:
        for pid in ranks:
            try:
                os.kill(pid, signal.SIGCONT)
            except OSError:
                pass


def _alive(pid: int) -> bool:
    from app.supervisor import alive
    return alive(pid)
