# test_vectors.py: proto/vectors against proto/schema (jsonschema), and the server's pydantic models against
# each vector: valid requests parse (and the header the server would send is schema-valid and carries the
# same values), error vectors are rejected naming the same field. Where the server does not pre-validate a
# field in the model, the test says which layer does.
from __future__ import annotations

import json
import re

import jsonschema
import pytest
from jsonschema import Draft202012Validator, validators
from pydantic import ValidationError

from app import json_depth
from app.errors import validation_error
from app.models import RenderRequest
from app.pool_client import header
from app.request_schema import SCHEMA
from tests.conftest import PROTO, FakePool, load_vectors

REQUEST = json.loads((PROTO / "schema" / "request.json").read_text())
REPLY = json.loads((PROTO / "schema" / "reply.json").read_text())


def _depth(value) -> int:
    if isinstance(value, dict):
        return 1 + max(map(_depth, value.values()), default=0)
    if isinstance(value, list):
        return 1 + max(map(_depth, value), default=0)
    return 0


def _max_depth(validator, limit, instance, schema):
    """x-max-depth, reported at the top-level field the deep value is under (as both parsers name it)."""
    if _depth(instance) > limit:
        deep = [k for k, v in instance.items() if 1 + _depth(v) > limit] if isinstance(instance, dict) else []
        yield jsonschema.ValidationError(f"nested deeper than {limit} levels", path=deep[:1])


def _pattern(validator, pattern, instance, schema):
    # JSON Schema patterns are ECMAScript's, whose `$` is the end of the string; Python's `$` also matches before
    # a final newline (jsonschema uses re.search), which would let "cthead\n" through.
    if isinstance(instance, str) and not re.search(pattern.removesuffix("$") + r"\Z" if pattern.endswith("$") else pattern,
                                                   instance):
        yield jsonschema.ValidationError(f"{instance!r} does not match {pattern!r}")


# The schema as the pool and the server read it: its own keyword x-max-depth, and ECMAScript's `$`.
RequestValidator = validators.extend(Draft202012Validator, {"x-max-depth": _max_depth, "pattern": _pattern})
VECTORS = load_vectors()
IDS = [v["name"] for v in VECTORS]

# Error vectors the schema accepts: their errors are semantic, found by the pool (and, for the first
# three, already by the server's route against its catalogue, preset list and the pool's rank count).
SEMANTIC = {
    "error_unknown_dataset": "data set existence: route (catalogue) -> 404, pool -> not_found",
    "error_unknown_preset": "preset names: route (preset list) -> 404, pool -> not_found",
    "error_grid_mismatch": "Pv * Ph against the rank count: route (pool.ranks) -> 422, pool -> invalid_request",
    "error_bad_inline_tf": "TF contents: the schema only says object; the model's TF check and the pool find it",
    # The schema requires only v and type (no per-type `required`), so a render without a data set
    # passes it; the model requires `dataset` (test_render_model_agrees) and the pool does too.
    "error_missing_dataset": "a render needs a data set: model (required) -> 422, pool -> invalid_request",
    "error_clip_zero_normal": "a zero normal: the model's validator and the pool find it (the schema states ranges only)",
}
# Error vectors about the header itself: clients of the HTTP API never send v, type or id; the server writes them.
HEADER_ONLY = {"error_bad_version": "v", "error_unknown_type": "type", "error_long_id": "id"}


def schema_field(error: jsonschema.ValidationError) -> str:
    """The dotted field a jsonschema error is about, in the protocol's `field` form."""
    path = list(error.absolute_path)
    if error.validator == "required":
        path.append(re.match(r"'([^']+)'", error.message).group(1))
    elif error.validator == "additionalProperties":
        path.append(re.search(r"'([^']+)' was unexpected", error.message).group(1))
    text = ""
    for part in path:  # list items as [i], the way both parsers name them: grid[0]
        text += f"[{part}]" if isinstance(part, int) else ("." if text else "") + part
    return text


def test_every_vector_is_well_formed():
    assert len(VECTORS) >= 20
    for v in VECTORS:
        assert set(v) == {"name", "request", "expect"}, v["name"]
        assert (PROTO / "vectors" / f"{v['name']}.json").exists()
    Draft202012Validator.check_schema(REQUEST)
    Draft202012Validator.check_schema(REPLY)
    assert SCHEMA == REQUEST  # the server reads the file the tests read


@pytest.mark.parametrize("vector", VECTORS, ids=IDS)
def test_request_against_schema(vector):
    errors = list(RequestValidator(REQUEST).iter_errors(vector["request"]))
    expect = vector["expect"]
    if expect["ok"]:
        assert errors == [], [e.message for e in errors]
    elif vector["name"] in SEMANTIC:
        assert errors == [], "a semantic error vector should be schema-valid"
    else:
        assert errors, "the schema should reject this vector"
        fields = {schema_field(e) for e in errors}
        assert expect["error"]["field"] in fields, fields


@pytest.mark.parametrize("vector", VECTORS, ids=IDS)
def test_expectation_against_reply_schema(vector):
    expect = json.loads(json.dumps(vector["expect"]))
    if "error" in expect:
        expect["error"]["message"] = expect["error"].pop("message_contains")
    jsonschema.validate({"v": 1, **expect}, REPLY)


def test_schema_valid_error_vectors_are_the_listed_semantic_ones():
    valid_errors = {v["name"] for v in VECTORS
                    if not v["expect"]["ok"] and RequestValidator(REQUEST).is_valid(v["request"])}
    assert valid_errors == set(SEMANTIC)


def render_fields(request: dict) -> dict:
    return {k: v for k, v in request.items() if k not in ("v", "type", "id")}


RENDER_VECTORS = [v for v in VECTORS if v["request"].get("type") == "render"]


@pytest.mark.parametrize("vector", RENDER_VECTORS, ids=[v["name"] for v in RENDER_VECTORS])
def test_render_model_agrees(vector):
    expect = vector["expect"]
    body = render_fields(vector["request"])
    header_field = HEADER_ONLY.get(vector["name"])  # an error in v, type or id alone: the server writes those
    try:  # as the server takes a body: the nesting limit on the text (app/json_depth.py), then the model
        json_depth.check_depth(json.dumps(body))
    except json_depth.JsonTooDeep as e:
        assert not expect["ok"], f"a valid vector was refused: {e}"
        assert e.field == expect["error"]["field"], e.message
        assert expect["error"]["message_contains"] in e.message, e.message
        return
    try:
        parsed = RenderRequest.model_validate(body)
    except ValidationError as e:
        assert not expect["ok"], f"a valid vector was rejected: {e}"
        err = validation_error(e.errors(), RenderRequest)
        assert err.field == expect["error"]["field"], err.message
        assert expect["error"]["message_contains"] in err.message, err.message
        return
    if not expect["ok"] and header_field is None:
        # Accepted by the model on purpose: the route checks these (next test), the pool too.
        assert vector["name"] in ("error_unknown_dataset", "error_unknown_preset", "error_grid_mismatch"), \
            f"{vector['name']} should be rejected by the model"
        return
    # The header the server sends is schema-valid and carries the vector's fields; for a header-only error
    # vector (test_header_fields_are_the_servers) the bad field is the server's own instead.
    wire = parsed.to_wire("t")
    jsonschema.validate(wire, REQUEST)
    for key, value in vector["request"].items():
        if key == header_field:
            assert wire[key] != value, key
        else:
            assert wire[key] == value, key


@pytest.mark.parametrize("name,status", [("error_unknown_dataset", 404), ("error_unknown_preset", 404),
                                         ("error_grid_mismatch", 422)])
def test_route_rejects_what_the_model_lets_through(make_client, name, status):
    """Data set and preset names and the grid are checked by POST /render before the pool sees them."""
    vector = next(v for v in VECTORS if v["name"] == name)
    pool = FakePool(ranks=2)
    client = make_client(pool)
    r = client.post("/render", json=render_fields(vector["request"]))
    assert r.status_code == status
    err = r.json()["error"]
    assert err["field"] == vector["expect"]["error"]["field"]
    assert err["code"] == vector["expect"]["error"]["code"]
    assert vector["expect"]["error"]["message_contains"] in err["message"]
    assert pool.requests == []


@pytest.mark.parametrize("name,field", sorted(HEADER_ONLY.items()))
def test_header_fields_are_the_servers(name, field):
    """v and type are not client input: the server writes v = 1 and a known type for every request."""
    vector = next(v for v in VECTORS if v["name"] == name)
    assert vector["expect"]["error"]["field"] == field
    for kind, extra in (("ping", {}), ("status", {}), ("load", {"dataset": "cthead"}), ("shutdown", {})):
        jsonschema.validate(header(kind, **extra), REQUEST)
    assert RenderRequest(dataset="cthead").to_wire("x")["v"] == 1


def test_ping_and_status_vectors_match_the_server_headers():
    checked = set()
    for v in VECTORS:
        if v["expect"]["ok"] and v["request"]["type"] in ("ping", "status"):
            assert {k: val for k, val in v["request"].items() if k != "id"} == header(v["request"]["type"])
            checked.add(v["request"]["type"])
    assert checked == {"ping", "status"}
