# transfer_function.py: checks an inline transfer function (docs/transfer_functions.md) before it reaches the pool.
#
# The pool parses it again and is the authority; this mirror exists so a bad TF is a
# 422 naming the exact point ("opacity[0].alpha must be in [0, 1] (got 2)") without a
# round trip, and so the OpenAPI page documents the form.
from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from app.names import TF_DOMAINS, TfDomain
from app.request_schema import TF_MAX_LIGHTS as MAX_LIGHTS  # shading.lights (proto/schema/request.json)
from app.request_schema import TF_MAX_POINTS as MAX_POINTS  # opacity and colour points, each
from app.request_schema import TF_NAME_MAX
from app.request_schema import max_size

MAX_GRADIENT_POINTS = max_size("transfer_function.gradient_opacity")  # gradient_opacity points
TOP_KEYS = ("name", "domain", "opacity", "color", "gradient_opacity", "shading")
SHADING_KEYS = ("enabled", "ambient", "diffuse", "specular", "shininess", "lights")
LIGHT_KEYS = ("direction", "intensity")


class TransferFunctionError(ValueError):
    """An inline TF that breaks a rule; the message names the key path and the limit."""


# --- Documentation models (OpenAPI only; check_inline_tf does the validating)
class LightDoc(BaseModel):
    model_config = ConfigDict(extra="forbid", title="Light")
    direction: list[float] = Field(..., min_length=3, max_length=3, description="towards the light, eye space, +z to the viewer")
    intensity: float = Field(1.0, ge=0)


class ShadingDoc(BaseModel):
    model_config = ConfigDict(extra="forbid", title="Shading")
    enabled: bool = False
    ambient: float = Field(0.25, ge=0)
    diffuse: float = Field(0.75, ge=0)
    specular: float = Field(0.2, ge=0)
    shininess: float = Field(20, ge=0)
    lights: list[LightDoc] = Field(default_factory=list, max_length=MAX_LIGHTS)


class InlineTransferFunction(BaseModel):
    """Inline transfer function, as in docs/transfer_functions.md."""

    model_config = ConfigDict(extra="forbid", title="InlineTransferFunction")
    name: str = Field("custom", max_length=TF_NAME_MAX)
    domain: TfDomain = "normalized"
    opacity: list[list[float] | dict[str, float]] = Field(
        default_factory=list, max_length=MAX_POINTS, description="[value, alpha] or {value, alpha}")
    color: list[list[float] | dict[str, Any]] = Field(
        default_factory=list, max_length=MAX_POINTS, description="[value, grey], [value, r, g, b], {value, grey} or {value, rgb}")
    gradient_opacity: list[list[float]] = Field(
        default_factory=list, max_length=MAX_GRADIENT_POINTS,
        description="[g, factor] points sorted by g, both in [0, 1]: the opacity is multiplied by the factor at the "
                    "voxel's gradient magnitude g, normalized to the data set's largest")
    shading: ShadingDoc | None = None


# --- Checks
def _number(value: Any, path: str) -> float:
    """A finite JSON number (not a bool) at `path`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TransferFunctionError(f"{path} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise TransferFunctionError(f"{path} must be finite, got {value!r}")
    return float(value)


def _unit(value: Any, path: str) -> float:
    """A number in [0, 1]."""
    x = _number(value, path)
    if not 0.0 <= x <= 1.0:
        raise TransferFunctionError(f"{path} must be in [0, 1] (got {x:g})")
    return x


def _nonnegative(value: Any, path: str) -> float:
    x = _number(value, path)
    if x < 0:
        raise TransferFunctionError(f"{path} must be >= 0 (got {x:g})")
    return x


def _only_keys(obj: dict, allowed: tuple[str, ...], where: str) -> None:
    for key in obj:
        if key not in allowed:
            raise TransferFunctionError(f'unknown key "{key}" in {where} (allowed: {", ".join(allowed)})')


def _points(points: Any, key: str, normalized: bool) -> None:
    """Checks the opacity or color list: forms, ranges, sorted values."""
    if not isinstance(points, list):
        raise TransferFunctionError(f"{key} must be a list of points")
    if len(points) > MAX_POINTS:
        raise TransferFunctionError(f"{key} has {len(points)} points, at most {MAX_POINTS} are allowed")
    previous = -math.inf  # value of the point before
    for i, point in enumerate(points):
        where = f"{key}[{i}]"
        if isinstance(point, list):
            sizes = (2,) if key == "opacity" else (2, 4)
            if len(point) not in sizes:
                form = "[value, alpha]" if key == "opacity" else "[value, grey] or [value, r, g, b]"
                raise TransferFunctionError(f"{where} must be {form}, got {len(point)} numbers")
            value = _number(point[0], f"{where}.value")
            names = ["alpha"] if key == "opacity" else (["grey"] if len(point) == 2 else ["r", "g", "b"])
            for name, x in zip(names, point[1:]):
                _unit(x, f"{where}.{name}")
        elif isinstance(point, dict):
            allowed = ("value", "alpha") if key == "opacity" else ("value", "grey", "rgb")
            _only_keys(point, allowed, where)
            if "value" not in point:
                raise TransferFunctionError(f"{where}.value is required")
            value = _number(point["value"], f"{where}.value")
            if key == "opacity":
                if "alpha" not in point:
                    raise TransferFunctionError(f"{where}.alpha is required")
                _unit(point["alpha"], f"{where}.alpha")
            else:
                if ("grey" in point) == ("rgb" in point):
                    raise TransferFunctionError(f"{where} needs exactly one of grey or rgb")
                if "grey" in point:
                    _unit(point["grey"], f"{where}.grey")
                else:
                    rgb = point["rgb"]
                    if not isinstance(rgb, list) or len(rgb) != 3:
                        raise TransferFunctionError(f"{where}.rgb must be [r, g, b]")
                    for c, x in zip("rgb", rgb):
                        _unit(x, f"{where}.rgb.{c}")
        else:
            raise TransferFunctionError(f"{where} must be a list or an object, got {point!r}")
        if normalized and not 0.0 <= value <= 1.0:
            raise TransferFunctionError(f"{where}.value must be in [0, 1] in the normalized domain (got {value:g})")
        if value < previous:
            raise TransferFunctionError(f"{where}.value must be >= {key}[{i - 1}].value ({value:g} < {previous:g})")
        previous = value


def _gradient_points(points: Any) -> None:
    """Checks gradient_opacity: [g, factor] pairs, both in [0, 1], sorted by g."""
    if not isinstance(points, list):
        raise TransferFunctionError("gradient_opacity must be a list of [g, factor] points")
    if len(points) > MAX_GRADIENT_POINTS:
        raise TransferFunctionError(
            f"gradient_opacity has {len(points)} points, at most {MAX_GRADIENT_POINTS} are allowed")
    previous = -math.inf
    for i, point in enumerate(points):
        where = f"gradient_opacity[{i}]"
        if not isinstance(point, list) or len(point) != 2:
            raise TransferFunctionError(f"{where} must be [g, factor], got {point!r}")
        g = _unit(point[0], f"{where}.value")
        _unit(point[1], f"{where}.factor")
        if g < previous:
            raise TransferFunctionError(f"{where}.value must be >= gradient_opacity[{i - 1}].value ({g:g} < {previous:g})")
        previous = g


def _shading(shading: Any) -> None:
    if not isinstance(shading, dict):
        raise TransferFunctionError("shading must be an object")
    _only_keys(shading, SHADING_KEYS, "shading")
    if "enabled" in shading and not isinstance(shading["enabled"], bool):
        raise TransferFunctionError("shading.enabled must be true or false")
    for key in ("ambient", "diffuse", "specular", "shininess"):
        if key in shading:
            _nonnegative(shading[key], f"shading.{key}")
    lights = shading.get("lights", [])
    if not isinstance(lights, list):
        raise TransferFunctionError("shading.lights must be a list")
    if len(lights) > MAX_LIGHTS:
        raise TransferFunctionError(f"shading.lights has {len(lights)} lights, at most {MAX_LIGHTS} are allowed")
    for i, light in enumerate(lights):
        where = f"shading.lights[{i}]"
        if not isinstance(light, dict):
            raise TransferFunctionError(f"{where} must be an object")
        _only_keys(light, LIGHT_KEYS, where)
        if "intensity" in light:
            _nonnegative(light["intensity"], f"{where}.intensity")
        direction = light.get("direction", [0, 0, 1])
        if not isinstance(direction, list) or len(direction) != 3:
            raise TransferFunctionError(f"{where}.direction must be [x, y, z]")
        xyz = [_number(x, f"{where}.direction[{j}]") for j, x in enumerate(direction)]
        if not any(xyz):
            raise TransferFunctionError(f"{where}.direction must not be zero")


def check_inline_tf(tf: Any) -> dict:
    """Returns `tf` unchanged if it is a valid inline transfer function, else raises TransferFunctionError."""
    if not isinstance(tf, dict):
        raise TransferFunctionError("an inline transfer function must be an object")
    _only_keys(tf, TOP_KEYS, "transfer function")
    if "name" in tf and not isinstance(tf["name"], str):
        raise TransferFunctionError("name must be a string")
    if len(tf.get("name", "")) > TF_NAME_MAX:
        raise TransferFunctionError(f"name must have at most {TF_NAME_MAX} characters (got {len(tf['name'])})")
    domain = tf.get("domain", "normalized")
    if domain not in TF_DOMAINS:
        choices = " or ".join(f'"{d}"' for d in TF_DOMAINS)
        raise TransferFunctionError(f"domain must be {choices}, got {domain!r}")
    for key in ("opacity", "color"):
        if key in tf:
            _points(tf[key], key, domain == "normalized")
    if "gradient_opacity" in tf:
        _gradient_points(tf["gradient_opacity"])
    if "shading" in tf and tf["shading"] is not None:
        _shading(tf["shading"])
    return tf
