# test_ws.py: WebSocket /ws with an injected pool: frames, coalescing, interactive then still, independent clients.
from __future__ import annotations

import io
import json
import struct
import time

import pytest

from PIL import Image
from starlette.websockets import WebSocketDisconnect

from tests.conftest import FakePool


def frame(msg: bytes) -> tuple[dict, bytes]:
    n = struct.unpack(">I", msg[:4])[0]
    return json.loads(msg[4:4 + n]), msg[4 + n:]


def next_frame(ws, errors: list | None = None) -> tuple[dict, bytes]:
    """The next frame, skipping (and collecting) text messages."""
    while True:
        msg = ws.receive()
        if msg.get("bytes") is not None:
            return frame(msg["bytes"])
        if errors is not None:
            errors.append(json.loads(msg["text"]))


def view(azimuth, moving=False, **extra):
    return json.dumps({"type": "view", "moving": moving, "dataset": "cthead", "width": 64, "height": 64,
                       "view": {"azimuth": azimuth, "elevation": 10}, **extra})


def test_first_frame_is_still_with_timings(client):
    with client.websocket_connect("/ws") as ws:
        ws.send_text(view(40, client_seq=7))
        header, image = next_frame(ws)
        while header["view"]["azimuth"] != 40:
            header, image = next_frame(ws)
        assert header["quality"] == "still" and header["content_type"] == "image/png"
        assert header["client_seq"] == 7
        assert header["timings_ms"]["render"] == 2.0 and "queue" in header["server_ms"]
        assert header["ranks"] == 2 and header["partition"]["method"]
        assert Image.open(io.BytesIO(image)).size == (64, 64)


@pytest.mark.parametrize("scale, interactive_size", [(None, (64, 64)), (0.5, (32, 32))])
def test_moving_gives_interactive_jpeg_then_a_still_frame_at_rest(make_client, fake_pool, scale, interactive_size):
    client = make_client(fake_pool, **({} if scale is None else {"ws_interactive_scale": scale}))
    with client.websocket_connect("/ws") as ws:
        ws.send_text(view(0))
        h, _ = next_frame(ws)
        ws.send_text(view(50, moving=True))
        h, img = next_frame(ws)
        while h["view"]["azimuth"] != 50:
            h, img = next_frame(ws)
        assert h["quality"] == "interactive" and h["content_type"] == "image/jpeg"
        assert Image.open(io.BytesIO(img)).size == interactive_size  # ws_interactive_scale: default 1 (full size)
        t0 = time.monotonic()
        h, img = next_frame(ws)                                    # no message from us: the view rests
        assert h["quality"] == "still" and h["view"]["azimuth"] == 50
        assert Image.open(io.BytesIO(img)).size == (64, 64)
        assert time.monotonic() - t0 >= 0.05                       # after ws_rest_ms (100 ms), not at once


def test_updates_coalesce_latest_wins(make_client):
    pool = FakePool(delay=0.1)
    client = make_client(pool)
    with client.websocket_connect("/ws") as ws:
        ws.send_text(view(0))
        next_frame(ws)
        n_before = len(pool.render_times)
        for a in range(1, 41):                                     # 40 drag events in a burst
            ws.send_text(view(a, moving=True))
        ws.send_text(view(41, moving=False))
        frames = []
        while True:
            h, _ = next_frame(ws)
            frames.append(h)
            if h["quality"] == "still" and h["view"]["azimuth"] == 41:
                break
        renders = len(pool.render_times) - n_before
        assert renders <= 4, renders                             # not 41: no backlog
        assert frames[-1]["version"] == max(f["version"] for f in frames)


def test_two_clients_keep_independent_views(client):
    with client.websocket_connect("/ws") as a, client.websocket_connect("/ws") as b:
        a.send_text(view(10))
        b.send_text(view(200))
        ha, ia = next_frame(a)
        while ha["view"]["azimuth"] != 10:
            ha, ia = next_frame(a)
        hb, ib = next_frame(b)
        while hb["view"]["azimuth"] != 200:
            hb, ib = next_frame(b)
        pa = Image.open(io.BytesIO(ia)).convert("RGBA").getpixel((0, 0))
        pb = Image.open(io.BytesIO(ib)).convert("RGBA").getpixel((0, 0))
        assert pa[0] == 10 and pb[0] == 200
        a.send_text(view(11))
        ha, _ = next_frame(a)
        while ha["view"]["azimuth"] != 11:
            ha, _ = next_frame(a)
        b.send_text(json.dumps({"type": "view", "width": 80}))     # b changes size only: keeps its view
        hb, _ = next_frame(b)
        while hb["width"] != 80:
            hb, _ = next_frame(b)
        assert hb["view"]["azimuth"] == 200


def test_bad_update_is_an_error_naming_the_field_and_the_session_lives(client):
    with client.websocket_connect("/ws") as ws:
        ws.send_text(view(5))
        next_frame(ws)
        ws.send_text(json.dumps({"type": "view", "view": {"azimuth": "NaN"}}))
        msg = json.loads(ws.receive_text())  # no frame in between: nothing changed
        assert msg["type"] == "error" and msg["status"] == 422 and msg["error"]["field"] == "view.azimuth"
        ws.send_text(json.dumps({"type": "view", "view": None}))  # was an AttributeError that ended the session
        msg = json.loads(ws.receive_text())
        assert msg["type"] == "error" and msg["status"] == 422 and msg["error"]["field"] == "view"
        ws.send_text("{not json")
        msg = json.loads(ws.receive_text())
        assert msg["status"] == 400
        ws.send_text(json.dumps({"type": "view", "dataset": "nope"}))
        errors: list = []
        ws.send_text(view(6))
        h, _ = next_frame(ws, errors)
        while h["view"]["azimuth"] != 6:
            h, _ = next_frame(ws, errors)
        assert any(e.get("status") == 404 and e["error"]["field"] == "dataset" for e in errors)


def test_pool_outage_is_reported_once_then_the_stream_recovers(client, fake_pool):
    with client.websocket_connect("/ws") as ws:
        ws.send_text(view(1))
        next_frame(ws)
        fake_pool.state_ = "restarting"
        ws.send_text(view(2))
        msg = json.loads(ws.receive_text())
        assert msg["status"] == 503 and msg["retry_after"] == 3
        time.sleep(0.6)                                            # the session retries quietly meanwhile
        fake_pool.state_ = "up"
        h, _ = next_frame(ws)                                      # no new update needed
        assert h["view"]["azimuth"] == 2


def test_ping_pong(client):
    with client.websocket_connect("/ws") as ws:
        ws.send_text(json.dumps({"type": "ping", "t": 5}))
        while True:
            msg = ws.receive()
            if msg.get("text"):
                body = json.loads(msg["text"])
                if body["type"] == "pong":
                    assert body["t"] == 5
                    break


def test_binary_messages_are_refused_and_the_session_lives(client):
    with client.websocket_connect("/ws") as ws:
        ws.send_bytes(b"\x00\x01")
        msg = json.loads(ws.receive_text())
        assert msg["status"] == 400 and "binary" in msg["error"]["message"]
        ws.send_text(view(9))
        h, _ = next_frame(ws)
        assert h["view"]["azimuth"] == 9


def test_a_viewer_over_the_limit_is_told_why_and_its_place_comes_back(make_client, fake_pool):
    client = make_client(fake_pool, ws_max_clients=1)
    with client.websocket_connect("/ws") as first:
        first.send_text(view(10))
        assert next_frame(first)[0]["view"]["azimuth"] == 10
        with client.websocket_connect("/ws") as second:            # accepted, so that the close can say why
            with pytest.raises(WebSocketDisconnect) as refused:
                second.receive_text()
        assert refused.value.code == 1013
        assert refused.value.reason == "too many viewers: ws_max_clients is 1; try again later"
        first.send_text(view(11))                                  # the viewer inside is not disturbed
        assert next_frame(first)[0]["view"]["azimuth"] == 11
    with client.websocket_connect("/ws") as again:                 # its place is free once it has gone
        again.send_text(view(12))
        assert next_frame(again)[0]["view"]["azimuth"] == 12
