# test_blend_names.py: the blend mode names, written once per language, agree: the Python list
# (app.models.BlendMode) is the schema's enum (proto/schema/request.json), which the C++ registry
# (render/blend.h) is checked against in blend_test.cpp.
from typing import get_args

from app.models import BlendMode, RenderRequest, StreamUpdate
from app.request_schema import SCHEMA


def test_python_blend_modes_are_the_schemas_enum_in_order():
    assert list(get_args(BlendMode)) == SCHEMA["properties"]["blend"]["enum"]


def test_blend_reaches_the_pool_and_composite_stays_the_pools_default():
    for mode in get_args(BlendMode):
        wire = RenderRequest.model_validate({"dataset": "cthead", "blend": mode}).to_wire("t")
        assert wire.get("blend", "composite") == mode
    assert "blend" not in RenderRequest.model_validate({"dataset": "cthead"}).to_wire("t")
    assert StreamUpdate.model_validate({"blend": "mip"}).blend == "mip"
