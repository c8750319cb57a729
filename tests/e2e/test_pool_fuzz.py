# test_pool_fuzz.py: the pool's ZeroMQ protocol (proto/README.md) fuzzed against the real swpool under mpirun:
# truncated and extra frames, a missing delimiter, empty frames, headers of the wrong JSON type, wrong field
# types, huge numbers, NaN/Infinity literals, invalid UTF-8, deep nesting, seeded random bytes. Every message
# gets an error reply within a bounded receive timeout, the pool never exits, and afterwards it still renders
# the image the command-line renderer makes.
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import tempfile
import time

import pytest
import zmq

from app.models import RenderRequest
from app.request_schema import MAX_DEPTH, bounds
from tests.conftest import DATA
from tests.e2e.conftest import RANKS, SWPOOL
from tests.e2e.test_render_e2e import cli_render, pixels

pytestmark = pytest.mark.e2e

REPLY_TIMEOUT_MS = 5000  # a reply comes at once for all of these; a hang fails the test instead of blocking it
VIEW = {"azimuth": 30, "elevation": 20, "size": (64, 48), "tf": "ct-bone"}
RENDER = RenderRequest(dataset="cthead", view={"azimuth": VIEW["azimuth"], "elevation": VIEW["elevation"]},
                       width=VIEW["size"][0], height=VIEW["size"][1], transfer_function=VIEW["tf"], method="1d",
                       format="png").to_wire("render")


def header(**fields) -> bytes:
    return json.dumps({"v": 1, "type": "render", "id": "fuzz", **fields}).encode()


# (name, frames as the DEALER sends them); b"" is the delimiter the protocol puts before the header.
CASES = [
    ("delimiter only", [b""]),
    ("no delimiter", [header(dataset="cthead")]),
    ("extra frame", [b"", b'{"v": 1, "type": "ping", "id": "x"}', b"extra"]),
    ("two headers", [b"", header(dataset="cthead"), header(dataset="cthead")]),
    ("empty header", [b"", b""]),
    ("whitespace header", [b"", b"   \n\t "]),
    ("truncated JSON", [b"", header(dataset="cthead")[:-7]]),
    ("array header", [b"", b"[1, 2, 3]"]),
    ("string header", [b"", b'"render"']),
    ("number header", [b"", b"1e999"]),
    ("null header", [b"", b"null"]),
    ("no version", [b"", b'{"type": "ping"}']),
    ("version as text", [b"", b'{"v": "1", "type": "ping"}']),
    ("type as number", [b"", b'{"v": 1, "type": 3}']),
    ("dataset as number", [b"", header(dataset=5)]),
    ("dataset as object", [b"", header(dataset={"name": "cthead"})]),
    ("view as list", [b"", header(dataset="cthead", view=[1, 2, 3])]),
    ("width as text", [b"", header(dataset="cthead", width="64")]),
    ("width as bool", [b"", header(dataset="cthead", width=True)]),
    ("width as float", [b"", header(dataset="cthead", width=64.5)]),
    ("width past uint64", [b"", b'{"v": 1, "type": "render", "dataset": "cthead", "width": 184467440737095516160}']),
    ("width 1e400", [b"", b'{"v": 1, "type": "render", "dataset": "cthead", "width": 1e400}']),
    ("zoom 1e-170", [b"", header(dataset="cthead", view={"zoom": 1e-170})]),
    ("zoom 1e308", [b"", header(dataset="cthead", view={"zoom": 1e308})]),
    ("azimuth -1e308", [b"", header(dataset="cthead", view={"azimuth": -1e308})]),
    ("grid past int64", [b"", header(dataset="cthead", method="2d", grid=[2**62, 2**62])]),
    ("negative jpeg quality", [b"", header(dataset="cthead", format="jpeg", jpeg_quality=-2**63)]),
    ("NaN literal", [b"", b'{"v": 1, "type": "render", "dataset": "cthead", "view": {"zoom": NaN}}']),
    ("Infinity literal", [b"", b'{"v": 1, "type": "render", "dataset": "cthead", "width": Infinity}']),
    ("invalid UTF-8 in a string", [b"", b'{"v": 1, "type": "render", "dataset": "\xff\xfe\xc3"}']),
    ("invalid UTF-8 in a key", [b"", b'{"v": 1, "type": "render", "\xc0\xaf": 1}']),
    ("overlong UTF-8 slash", [b"", b'{"v": 1, "type": "render", "dataset": "..\xc0\xafetc"}']),
    ("NUL in the name", [b"", header(dataset="cthead\u0000.json")]),
    ("path as the name", [b"", header(dataset="../../etc/passwd")]),
    ("long name", [b"", header(dataset="a" * 100_000)]),
    ("nesting at the limit + 1", [b"", header(dataset="cthead", transfer_function=json.loads(
        "[" * MAX_DEPTH + "]" * MAX_DEPTH))]),
    ("nesting 100000 deep", [b"", b'{"v": 1, "type": "render", "tf": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"]),
    ("unclosed nesting", [b"", b"[" * 100_000]),
    ("huge TF", [b"", header(dataset="cthead", transfer_function={"opacity": [[0.5, 0.5]] * 100_000})]),
    ("unknown type", [b"", b'{"v": 1, "type": "explode"}']),
    ("unknown field", [b"", header(dataset="cthead", evil=1)]),
    ("duplicate keys", [b"", b'{"v": 1, "type": "render", "dataset": "cthead", "width": 64, "width": 99999}']),
    ("8 MB of spaces", [b"", b" " * (8 << 20) + header(dataset="cthead", width=0)]),
] + [(f"random bytes {n}", [b"", random.Random(n).randbytes(random.Random(n).randint(1, 4096))]) for n in range(12)]

# The field the pool names for some of them (the same as the server's, see proto/vectors).
FIELDS = {"zoom 1e-170": "view.zoom", "zoom 1e308": "view.zoom", "width past uint64": "width", "width as text": "width",
          "grid past int64": "grid[0]", "nesting at the limit + 1": "transfer_function", "nesting 100000 deep": "tf",
          "path as the name": "dataset", "long name": "dataset", "NUL in the name": "dataset",
          "dataset as number": "dataset", "huge TF": "transfer_function", "unknown field": "evil"}


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    if not SWPOOL.exists():
        pytest.fail(f"{SWPOOL} is missing: scripts/test.sh builds it (bash scripts/setup.sh)")
    tmp = tmp_path_factory.mktemp("pool-fuzz")
    endpoint = f"ipc://{tmp}/pool.sock"
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    log = open(tmp / "pool.log", "wb")
    proc = subprocess.Popen(["mpirun", "--oversubscribe", "-np", str(RANKS), "--mca", "pml", "ob1", "--mca", "btl",
                             "self,vader", str(SWPOOL), "--endpoint", endpoint, "--data-dir", str(DATA),
                             "--cache-dir", str(tmp / "cache")],
                            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    context = zmq.Context()
    try:
        deadline = time.monotonic() + 60
        while True:  # up when it answers a ping
            assert proc.poll() is None, (tmp / "pool.log").read_text(errors="replace")
            reply = exchange(context, endpoint, [b"", b'{"v": 1, "type": "ping", "id": "up"}'], timeout_ms=500)
            if reply is not None:
                break
            assert time.monotonic() < deadline, "the pool did not answer a ping within 60 s"
        yield context, endpoint, proc, tmp / "pool.log"
    finally:
        exchange(context, endpoint, [b"", b'{"v": 1, "type": "shutdown", "id": "bye"}'], timeout_ms=2000)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        context.destroy(linger=0)


def exchange(context, endpoint: str, frames: list[bytes], timeout_ms: int = REPLY_TIMEOUT_MS) -> list[bytes] | None:
    """Sends `frames` from a fresh DEALER; the reply's frames, or None when none came within the timeout."""
    sock = context.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    try:
        sock.send_multipart(frames)
        if sock.poll(timeout_ms, zmq.POLLIN):
            return sock.recv_multipart()
        return None
    finally:
        sock.close(linger=0)


def render(context, endpoint, request: dict = RENDER) -> bytes:
    reply = exchange(context, endpoint, [b"", json.dumps(request).encode()], timeout_ms=30_000)
    assert reply is not None, "no reply to a render"
    head = json.loads(reply[1])
    assert head["ok"], head
    return reply[2]


def test_every_malformed_message_gets_an_error_reply(pool):
    context, endpoint, proc, log = pool
    before = render(context, endpoint)
    failures = []
    for name, frames in CASES:
        started = time.monotonic()
        reply = exchange(context, endpoint, frames)
        took = time.monotonic() - started
        if reply is None:
            failures.append(f"{name}: no reply within {REPLY_TIMEOUT_MS} ms")
        else:
            try:  # [delimiter, header]: the delimiter only if the request had one (the envelope comes back as sent)
                head = json.loads(reply[1] if frames[0] == b"" else reply[0])
                assert len(reply) == (2 if frames[0] == b"" else 1), f"{len(reply)} frames"
                assert head["ok"] is False and head["error"]["code"] == "invalid_request", head
                assert isinstance(head["error"]["message"], str) and head["error"]["message"], head
                assert len(reply[-1]) < 4096, f"a {len(reply[-1])}-byte reply"  # no echo of a huge input
                if name in FIELDS:
                    assert head["error"]["field"] == FIELDS[name], head
            except (AssertionError, ValueError, KeyError, IndexError) as e:
                failures.append(f"{name}: {e!r} in {reply!r:.300}")
        if proc.poll() is not None:
            pytest.fail(f"the pool exited after {name!r}:\n{log.read_text(errors='replace')[-3000:]}")
        assert took < 10, f"{name} took {took:.1f} s"
    assert not failures, "\n".join(failures)
    # Still serving, and still right: the same frame as before, and the command-line renderer's.
    after = render(context, endpoint)
    assert pixels(after).tobytes() == pixels(before).tobytes()
    with tempfile.TemporaryDirectory() as tmp:
        want = cli_render(tmp, VIEW["azimuth"], VIEW["elevation"], VIEW["size"], VIEW["tf"])
    assert (pixels(after) == want).all() and want[..., :3].max() > 0


def test_the_schemas_zoom_bounds_render(pool):
    """The limits are renderable ones: zoom 1e-170 reached the renderer and failed there; the schema's bounds do not."""
    context, endpoint, _, _ = pool
    for zoom in bounds("view.zoom").values():
        image = render(context, endpoint, {**RENDER, "view": {**RENDER["view"], "zoom": zoom}})
        assert pixels(image).shape == (VIEW["size"][1], VIEW["size"][0], 4)
