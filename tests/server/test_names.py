# test_names.py: the names written once per language agree. Each tuple of app/names.py is its enum in
# proto/schema/request.json (swcore_tests checks the C++ registries against the same enums:
# mpi_backend/src/protocol/names_test.cpp), every enum of the schema has its tuple, and each pydantic model that
# takes a name accepts exactly its tuple's names and hands them to the pool unchanged.
import re
from typing import Any, Callable

import pytest
from pydantic import BaseModel, ValidationError

from app import names
from app.core.settings import Settings
from app.models import QualityModel, RenderRequest, StreamUpdate
from app.request_schema import SCHEMA, node
from tests.conftest import REPO

# The schema's field (its dotted path, as app.request_schema.node takes it) -> the Python tuple of its names.
TUPLES = {
    "type": names.REQUEST_TYPES,
    "method": names.METHODS,
    "compositing": names.COMPOSITORS,
    "blend": names.BLEND_MODES,
    "format": names.FORMATS,
    "quality.mode": names.QUALITY_MODES,
    "transfer_function.domain": names.TF_DOMAINS,
}
ALL_NAMES = {n for t in (*TUPLES.values(), names.RESIDENCIES) for n in t}


def _inline_tf(domain: str) -> dict[str, Any]:
    return {"domain": domain, "opacity": [[0, 0], [1, 1]]}


# (label, model, the body that puts `name` in the field, where the validated model keeps it, the names it takes)
Take = tuple[str, type[BaseModel], Callable[[str], dict], Callable[[Any], Any], tuple[str, ...]]
TAKERS: list[Take] = [
    *[(f"RenderRequest.{f}", RenderRequest, lambda n, f=f: {"dataset": "cthead", f: n}, lambda m, f=f: getattr(m, f),
       t) for f, t in (("method", names.METHODS), ("compositing", names.COMPOSITORS), ("blend", names.BLEND_MODES),
                       ("format", names.FORMATS))],
    *[(f"StreamUpdate.{f}", StreamUpdate, lambda n, f=f: {f: n}, lambda m, f=f: getattr(m, f), t)
      for f, t in (("method", names.METHODS), ("compositing", names.COMPOSITORS), ("blend", names.BLEND_MODES),
                   ("format", names.ENCODED_FORMATS))],
    ("QualityModel.mode", QualityModel, lambda n: {"mode": n}, lambda m: m.mode, names.QUALITY_MODES),
    ("RenderRequest.transfer_function.domain", RenderRequest,
     lambda n: {"dataset": "cthead", "transfer_function": _inline_tf(n)}, lambda m: m.transfer_function["domain"],
     names.TF_DOMAINS),
    ("Settings.residency", Settings, lambda n: {"residency": n}, lambda m: m.residency, names.RESIDENCIES),
]


def _enum_count(n: Any) -> int:
    if isinstance(n, dict):
        return ("enum" in n) + sum(_enum_count(v) for v in n.values())
    return sum(_enum_count(v) for v in n) if isinstance(n, list) else 0


@pytest.mark.parametrize("field", TUPLES)
def test_python_names_are_the_schemas_enum_in_order(field):
    assert TUPLES[field] == tuple(node(field)["enum"])


def test_every_schema_enum_has_its_python_names():
    assert _enum_count(SCHEMA) == len(TUPLES), "an enum of proto/schema/request.json has no tuple in app/names.py"


def test_the_derived_names_are_their_lists_parts():
    assert names.PARTITION_METHODS + (names.AUTO_METHOD,) == names.METHODS and names.AUTO_METHOD == "auto"
    assert set(names.ENCODED_FORMATS) == set(names.FORMATS) - {"raw", "float"}


@pytest.mark.parametrize("label,model,body,kept,accepted", TAKERS, ids=[t[0] for t in TAKERS])
def test_model_accepts_exactly_its_names(label, model, body, kept, accepted):
    for name in accepted:
        assert kept(model.model_validate(body(name))) == name
    refused = sorted(ALL_NAMES - set(accepted)) + ["", "AUTO"]
    for name in refused:
        with pytest.raises(ValidationError):
            model.model_validate(body(name))


@pytest.mark.parametrize("field,tuple_,default", [("method", names.METHODS, None),
                                                   ("compositing", names.COMPOSITORS, "automatic"),
                                                   ("blend", names.BLEND_MODES, "composite"),
                                                   ("format", names.FORMATS, None)])
def test_names_reach_the_pool_unchanged_and_its_defaults_stay_out(field, tuple_, default):
    for name in tuple_:
        wire = RenderRequest.model_validate({"dataset": "cthead", field: name}).to_wire("t")
        assert wire.get(field, default) == name
    if default is not None:  # the pool's default is left out (pools older than the field)
        assert field not in RenderRequest.model_validate({"dataset": "cthead"}).to_wire("t")


def test_residencies_are_the_pools():
    # Not a request field, so not in the schema: the C++ registry (swpool --residency) is read from its source.
    source = (REPO / "mpi_backend" / "src" / "engine" / "engine.cpp").read_text()
    body = re.search(r"residency_names\(\) \{\s*static const std::vector<std::string> names = \{([^}]*)\}", source)
    assert body, "engine.cpp: residency_names() not found"
    assert tuple(re.findall(r'"([a-z]+)"', body.group(1))) == names.RESIDENCIES
