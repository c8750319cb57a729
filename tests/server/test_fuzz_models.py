# test_fuzz_models.py: hypothesis on the render request model, with every range taken from the schema
# (app/request_schema.py): requests inside the limits round-trip (model -> pool header -> model, and the header
# is schema-valid), and a request with one field pushed outside its limit is a 422 from POST /render naming
# that field, the pool never asked.
from __future__ import annotations

import json
import math
import re
import atexit
import shutil
import tempfile
from pathlib import Path

from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.api.deps import get_pool
from app.main import create_app
from app.models import RenderRequest
from app.names import QUALITY_MODES
from app.presets import PRESET_NAMES
from app.request_schema import DATASET_NAME_MAX, DATASET_NAME_PATTERN, bounds, dataset_name_error, enum
from tests.conftest import FakePool, test_settings
from tests.proto.test_vectors import REQUEST, RequestValidator

FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def number(field: str, integer: bool = False):
    """Any value inside the schema's range of `field`."""
    b = bounds(field)
    lo, hi = b.get("ge", b.get("gt")), b.get("le", b.get("lt"))
    if integer:
        return st.integers(int(lo), int(hi))
    return st.floats(lo, hi, exclude_min="gt" in b, exclude_max="lt" in b, allow_nan=False, allow_infinity=False)


def beyond(field: str, integer: bool = False):
    """A value of the wrong kind or outside the range of `field`: just past a bound, far past it, not finite."""
    b = bounds(field)
    lo, hi = b.get("ge", b.get("gt")), b.get("le", b.get("lt"))
    past = [hi + (1 if integer else max(abs(hi) * 1e-6, 1e-9)) if "le" in b else hi,
            lo - (1 if integer else max(abs(lo) * 1e-6, 1e-9)) if "ge" in b else lo, hi * 1e9 + 1e9, -abs(lo) * 1e9 - 1e9,
            1e300, -1e300]
    kinds = [st.sampled_from(past), st.sampled_from([math.nan, math.inf, -math.inf, "1", True, None, [1], {}])]
    if not integer:
        kinds = kinds[:1] + [st.sampled_from([math.nan, math.inf, -math.inf, "1", True, [1], {}])]
    else:
        kinds.append(st.floats(-1e6, 1e6).filter(lambda x: x != int(x)))
    return st.one_of(*kinds).filter(lambda v: v is not None or integer)


dataset_names = st.from_regex(re.compile(DATASET_NAME_PATTERN), fullmatch=True).filter(lambda s: len(s) <= DATASET_NAME_MAX)
valid_bodies = st.fixed_dictionaries(
    {"dataset": dataset_names},
    optional={
        "view": st.fixed_dictionaries({}, optional={k: number(f"view.{k}") for k in ("azimuth", "elevation", "roll", "zoom")}),
        "width": number("width", True), "height": number("height", True),
        "transfer_function": st.sampled_from(PRESET_NAMES), "shading": st.none() | st.booleans(),
        "method": st.sampled_from(enum("method")), "compositing": st.sampled_from(enum("compositing")),
        "quality": st.fixed_dictionaries({}, optional={"ert": number("quality.ert"),
                                                       "min_opacity": number("quality.min_opacity"),
                                                       "mode": st.sampled_from(QUALITY_MODES)}),
        "background": st.none() | st.lists(number("background[]"), min_size=3, max_size=3),
        "grid": st.none() | st.lists(number("grid[]", True), min_size=2, max_size=2),
        "format": st.sampled_from(enum("format")), "jpeg_quality": number("jpeg_quality", True)})


@FUZZ
@given(valid_bodies)
def test_valid_requests_round_trip(body):
    parsed = RenderRequest.model_validate(body)
    wire = parsed.to_wire("fuzz")
    assert list(RequestValidator(REQUEST).iter_errors(wire)) == []  # what the pool is sent is schema-valid
    again = RenderRequest.model_validate({k: v for k, v in wire.items() if k not in ("v", "type", "id")})
    assert again == parsed
    for key, value in body.items():  # every value given reaches the pool as given
        if isinstance(value, dict):
            assert {k: wire[key][k] for k in value} == value, key
        elif key == "compositing" and value == "automatic":
            assert "compositing" not in wire  # the pool's default is left out (RenderRequest.to_wire)
        else:
            assert wire[key] == value, key


# One field pushed outside its limit: (field as the error names it, where it sits in the body, bad values).
MUTATIONS = [(f"view.{k}", ("view", k), beyond(f"view.{k}")) for k in ("azimuth", "elevation", "roll", "zoom")] + [
    ("width", ("width",), beyond("width", True)), ("height", ("height",), beyond("height", True)),
    ("quality.ert", ("quality", "ert"), beyond("quality.ert")),
    ("quality.min_opacity", ("quality", "min_opacity"), beyond("quality.min_opacity")),
    ("jpeg_quality", ("jpeg_quality",), beyond("jpeg_quality", True)),
    ("background[1]", ("background", 1), beyond("background[]")),
    ("grid[0]", ("grid", 0), beyond("grid[]", True)),
    ("dataset", ("dataset",), st.text(max_size=140).filter(lambda s: dataset_name_error(s) is not None)),
]


def _client() -> tuple[TestClient, FakePool]:
    folder = Path(tempfile.mkdtemp(prefix="shearwater-fuzz-"))
    atexit.register(shutil.rmtree, folder, True)
    app = create_app(test_settings(folder))
    pool = FakePool(ranks=2)
    app.dependency_overrides[get_pool] = lambda: pool
    return TestClient(app), pool


CLIENT, POOL = _client()


@FUZZ
@given(valid_bodies.map(lambda b: {**b, "dataset": "cthead", "background": [0, 0, 0], "grid": [1, 2]}),
       st.sampled_from(MUTATIONS).flatmap(lambda m: st.tuples(st.just(m[0]), st.just(m[1]), m[2])))
def test_a_field_outside_its_limit_is_a_422_naming_it(body, mutation):
    field, where, bad = mutation
    node = body
    for part in where[:-1]:
        node = node.setdefault(part, {})
    node[where[-1]] = bad
    asked = len(POOL.requests)
    # json.dumps writes NaN and Infinity literals, which Python's json.loads (the server's) takes: the model refuses.
    r = CLIENT.post("/render", content=json.dumps(body), headers={"content-type": "application/json"})
    assert r.status_code == 422, (field, bad, r.text)
    assert r.json()["error"]["field"] == field, (bad, r.json())
    assert len(POOL.requests) == asked
