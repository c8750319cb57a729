# request_schema.py: proto/schema/request.json, read once, and the limits the server takes from it.
#
# The schema is the one statement of the request limits: the pool's parser embeds the same file at build
# time (mpi_backend/src/protocol/request_schema.cpp), so both sides refuse the same requests naming the same
# field (tests/proto/test_vectors.py and swcore_tests check that on every proto/vectors file). A field's
# limits are found by its dotted protocol path, the `field` of an error: "view.zoom", "grid[]" (the items).
from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

# The repository's proto/ (server/app -> the root); SHEARWATER_PROTO_DIR for an install that keeps it elsewhere.
PROTO_DIR = Path(os.environ.get("SHEARWATER_PROTO_DIR") or Path(__file__).resolve().parents[2] / "proto")
SCHEMA: dict[str, Any] = json.loads((PROTO_DIR / "schema" / "request.json").read_text())


def _resolved(node: dict[str, Any]) -> dict[str, Any]:
    """Follows a local "$ref" ("#/$defs/x", the only kind the schema uses)."""
    while "$ref" in node:
        target: Any = SCHEMA
        for part in node["$ref"].removeprefix("#/").split("/"):
            target = target[part]
        node = target
    return node


def _object_branch(node: dict[str, Any]) -> dict[str, Any]:
    """The object branch of a oneOf (transfer_function: a preset name or an inline object)."""
    for branch in node.get("oneOf", ()):
        if "properties" in _resolved(branch):
            return _resolved(branch)
    return node


def node(field: str) -> dict[str, Any]:
    """The schema of a request field by its dotted path; KeyError for a field the schema does not describe."""
    current: dict[str, Any] = SCHEMA
    for part in field.split("."):
        items = part.endswith("[]")
        current = _resolved(_object_branch(current))["properties"][part.removesuffix("[]")]
        if items:
            current = _resolved(current)["items"]
    return _resolved(current)


def bounds(field: str) -> dict[str, float]:
    """The field's range as pydantic Field keywords (ge / gt / le / lt)."""
    n = node(field)
    names = {"minimum": "ge", "exclusiveMinimum": "gt", "maximum": "le", "exclusiveMaximum": "lt"}
    return {names[k]: n[k] for k in names if k in n}


def max_size(field: str) -> int:
    """maxLength of a string field, maxItems of an array."""
    n = node(field)
    return n["maxLength"] if "maxLength" in n else n["maxItems"]


def enum(field: str) -> tuple[str, ...]:
    return tuple(node(field)["enum"])


MAX_DEPTH: int = SCHEMA["x-max-depth"]                        # deepest JSON nesting; the top object is level 1
DATASET_NAME_PATTERN: str = node("dataset")["pattern"]         # ECMAScript / Rust regex: `$` is the very end
DATASET_NAME_MAX: int = max_size("dataset")                    # characters
PRESET_NAME_MAX: int = _resolved(node("transfer_function")["oneOf"][0])["maxLength"]
TF_MAX_POINTS: int = max_size("transfer_function.opacity")     # opacity and colour points, each
TF_MAX_LIGHTS: int = max_size("transfer_function.shading.lights")
TF_NAME_MAX: int = max_size("transfer_function.name")
_NAME_RE = re.compile(DATASET_NAME_PATTERN)


def dataset_name_error(name: str) -> str | None:
    """Why `name` is not a data set name by the schema's rule (None if it is). fullmatch, not match: Python's `$`
    also matches before a final newline, the schema's (ECMAScript's) does not."""
    if len(name) <= DATASET_NAME_MAX and _NAME_RE.fullmatch(name):
        return None
    shown = repr(name) if len(name) <= 60 else repr(name[:57] + "...")
    return (f"must be a data set name (a letter or digit, then letters, digits, '_', '-' and single dots between "
            f"them; at most {DATASET_NAME_MAX} characters; never a path): got {shown}")
