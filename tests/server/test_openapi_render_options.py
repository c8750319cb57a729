# test_openapi_render_options.py: issue 12's fields in the OpenAPI document (/openapi.json, what /docs shows):
# blend and its four modes, the crop box, the clip planes (at most 6), the transfer function's gradient_opacity,
# and GET /datasets/{name}/histogram with its bins and log parameters; each with the bounds the schema gives.
from __future__ import annotations

import json

from app.names import BLEND_MODES
from tests.conftest import PROTO


def resolve(spec: dict, node: dict) -> dict:
    """Follows $ref and single-branch allOf / anyOf-with-null to the schema object itself."""
    while True:
        if "$ref" in node:
            node = spec["components"]["schemas"][node["$ref"].rsplit("/", 1)[1]]
        elif "allOf" in node and len(node["allOf"]) == 1:
            node = node["allOf"][0]
        elif "anyOf" in node:
            branches = [b for b in node["anyOf"] if b.get("type") != "null"]
            if len(branches) != 1:
                return node
            node = branches[0]
        else:
            return node


def test_render_request_documents_blend_crop_and_clip_planes(client):
    spec = client.get("/openapi.json").json()
    schema = json.loads((PROTO / "schema" / "request.json").read_text())
    render = spec["components"]["schemas"]["RenderRequest"]["properties"]

    blend = resolve(spec, render["blend"])
    assert sorted(blend["enum"]) == sorted(BLEND_MODES) == sorted(["composite", "mip", "minip", "average"])
    assert render["blend"].get("default") == "composite"
    assert "mip" in render["blend"]["description"]

    crop = resolve(spec, render["crop"])
    for end in ("min", "max"):
        corner = crop["properties"][end]
        assert corner["minItems"] == corner["maxItems"] == 3, corner
        item = resolve(spec, corner["items"])
        assert (item["minimum"], item["maximum"]) == (0, 1), item

    planes = resolve(spec, render["clip_planes"])
    assert planes["type"] == "array" and planes["maxItems"] == 6, planes
    assert planes["maxItems"] == schema["properties"]["clip_planes"]["maxItems"]
    plane = resolve(spec, planes["items"])
    assert set(plane["required"]) == {"normal", "offset"}
    assert plane["properties"]["normal"]["minItems"] == plane["properties"]["normal"]["maxItems"] == 3


def test_inline_transfer_function_documents_gradient_opacity(client):
    spec = client.get("/openapi.json").json()
    tf = spec["components"]["schemas"]["InlineTransferFunction"]["properties"]
    gradient = tf["gradient_opacity"]
    assert gradient["type"] == "array" and gradient["maxItems"] == 8, gradient
    assert "gradient magnitude" in gradient["description"]


def test_histogram_route_is_documented_with_bins_and_log(client):
    spec = client.get("/openapi.json").json()
    route = spec["paths"]["/datasets/{name}/histogram"]["get"]
    params = {p["name"]: p for p in route["parameters"]}
    assert params["name"]["in"] == "path"
    bins = params["bins"]["schema"]
    assert (bins["minimum"], bins["maximum"], bins["default"]) == (1, 4096, 256), bins
    assert params["log"]["schema"]["type"] == "boolean"
    reply = resolve(spec, route["responses"]["200"]["content"]["application/json"]["schema"])
    assert {"counts", "bins"} <= set(reply["properties"]), reply["properties"].keys()
