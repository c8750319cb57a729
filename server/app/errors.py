# errors.py: one error shape for every failure ({"error": {code, field, message}}), and the
# translation of pydantic validation errors into messages that name the field and its limit.
from __future__ import annotations

import json
import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ValidationError
from starlette.exceptions import HTTPException

from app.models import ErrorDetail
from app.request_schema import DATASET_NAME_PATTERN, dataset_name_error

log = logging.getLogger("shearwater.errors")
# pool code -> HTTP; too_large: a frame whose buffers do not fit the pool's memory limit
POOL_CODE_STATUS = {"invalid_request": 422, "not_found": 404, "bad_dataset": 422, "too_large": 413, "internal": 500}


class ApiError(HTTPException):
    """An HTTP error with the Shearwater body. A subclass of HTTPException so FastAPI re-raises it
    unchanged when it comes out of body parsing (the upload size limit does that)."""

    def __init__(self, status: int, code: str, message: str, field: str | None = None,
                 headers: dict[str, str] | None = None, errors: list[ErrorDetail] | None = None):
        super().__init__(status_code=status, detail=message, headers=headers)
        self.code = code
        self.field = field
        self.message = message
        self.errors = errors or []

    @property
    def detail_model(self) -> ErrorDetail:
        return ErrorDetail(code=self.code, field=self.field, message=self.message)

    def body(self) -> dict[str, Any]:
        first = self.detail_model
        rest = self.errors or [first]
        return {"error": first.model_dump(), "errors": [e.model_dump() for e in rest]}

    def response(self) -> JSONResponse:
        return JSONResponse(self.body(), status_code=self.status_code, headers=self.headers)


def unavailable(message: str, retry_after: int) -> ApiError:
    """503 with Retry-After: the pool is starting, restarting or busy."""
    return ApiError(503, "unavailable", message, field=None, headers={"Retry-After": str(retry_after)})


# An absolute path in a message: "/a/b/c.raw" (the last part is kept, the folders are not).
_ABSOLUTE_PATH = re.compile(r"(?<![\w.:/])(?:/[^\s\"'`:;,()\[\]{}<>/]+)+/?")


def scrub(message: str) -> str:
    """A message for an HTTP body: absolute file-system paths cut to their last part (the log keeps them whole)."""
    return _ABSOLUTE_PATH.sub(lambda m: m.group(0).rstrip("/").rsplit("/", 1)[-1] or "/", message)


def from_pool_error(error: dict[str, Any], dataset: str | None = None) -> ApiError:
    """An `ok: false` pool reply as an HTTP error (proto/README.md error codes). The pool's message goes to
    the log as it is; the body gets it without paths, and a not_found never lists the other data sets."""
    code = str(error.get("code", "internal"))
    status = POOL_CODE_STATUS.get(code, 500)
    field = error.get("field")
    message = str(error.get("message", "the pool reported an error"))
    log.info("pool error %s (field %s): %s", code, field, message)
    if code not in POOL_CODE_STATUS or code == "internal":  # an exception's text from inside the pool: log only
        message = "the pool failed on this request (an internal error; the server log has the details)"
    elif code == "not_found":
        if field in (None, "dataset") and dataset:
            message = f'unknown data set "{dataset}" (GET /datasets lists them)'
        else:
            message = f"{field or 'the requested item'} not found (GET /datasets and GET /presets list what exists)"
    else:
        message = scrub(message)
    return ApiError(status, code if code in POOL_CODE_STATUS else "internal", message, field=field)


# --- Pydantic errors -> messages
def field_path(loc: tuple[Any, ...]) -> str | None:
    """('body', 'view', 'azimuth') -> 'view.azimuth'; list indexes as [i]."""
    parts = list(loc)
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    text = ""
    for part in parts:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += ("." if text else "") + str(part)
    return text or None


def _field_info(model: type[BaseModel] | None, loc: tuple[Any, ...]):
    """The FieldInfo at a dotted model path, or None (list items and unions are not followed)."""
    parts = [p for p in loc if p not in ("body",)]
    info = None
    current = model
    for part in parts:
        if current is None or not isinstance(part, str) or part not in getattr(current, "model_fields", {}):
            return None
        info = current.model_fields[part]
        annotation = info.annotation
        current = annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None
        if current is None:
            for arg in getattr(annotation, "__args__", ()):  # Optional[Model]
                if isinstance(arg, type) and issubclass(arg, BaseModel):
                    current = arg
    return info


def _interval(info) -> str | None:
    """'[1, 8192]', '(0, 1]', '>= 1' from a field's ge/gt/le/lt constraints."""
    lo = hi = None
    lo_open = hi_open = False
    for m in getattr(info, "metadata", []):
        if getattr(m, "ge", None) is not None:
            lo = m.ge
        if getattr(m, "gt", None) is not None:
            lo, lo_open = m.gt, True
        if getattr(m, "le", None) is not None:
            hi = m.le
        if getattr(m, "lt", None) is not None:
            hi, hi_open = m.lt, True
    if lo is not None and hi is not None:
        return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return None


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def describe(error: dict[str, Any], model: type[BaseModel] | None = None) -> ErrorDetail:
    """One pydantic error as an ErrorDetail whose message names the field and states the limit."""
    kind = error.get("type", "")
    loc = tuple(error.get("loc", ()))
    field = field_path(loc)
    name = field or "body"
    ctx = error.get("ctx") or {}
    value = error.get("input")
    if kind == "json_invalid":
        return ErrorDetail(code="invalid_request", field="body",
                           message=f"body is not valid JSON ({ctx.get('error', 'decode error')} at byte {loc[-1] if loc else 0})")
    if kind == "missing":
        message = f"{name} is required"
    elif kind == "extra_forbidden":
        message = f'unknown field "{name}"'
    elif kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        interval = _interval(_field_info(model, loc))
        if interval is None:
            bound = {"greater_than": "> {gt}", "greater_than_equal": ">= {ge}",
                     "less_than": "< {lt}", "less_than_equal": "<= {le}"}[kind].format(**ctx)
            message = f"{name} must be {bound} (got {_show(value)})"
        else:
            message = f"{name} must be in {interval} (got {_show(value)})"
            if "[" not in interval and "(" not in interval:
                message = f"{name} must be {interval} (got {_show(value)})"
    elif kind == "finite_number":
        message = f"{name} must be a finite number (got {_show(value)})"
    elif kind in ("float_type", "float_parsing"):
        message = f"{name} must be a finite number (got {_show(value)})"
    elif kind in ("int_type", "int_parsing", "int_from_float"):
        message = f"{name} must be an integer (got {_show(value)})"
    elif kind in ("bool_type", "bool_parsing"):
        message = f"{name} must be true or false (got {_show(value)})"
    elif kind in ("string_too_long", "string_too_short"):
        bound = f"at most {ctx.get('max_length')}" if kind == "string_too_long" else f"at least {ctx.get('min_length')}"
        message = f"{name} must have {bound} characters (got {len(value) if isinstance(value, str) else _show(value)})"
    elif kind in ("string_type",):
        message = f"{name} must be a string (got {_show(value)})"
    elif kind == "string_pattern_mismatch":
        if ctx.get("pattern") == DATASET_NAME_PATTERN:
            message = f"{name} {dataset_name_error(str(value))}"
        else:
            message = f"{name} must match {ctx.get('pattern')} (got {_show(value)})"
    elif kind == "literal_error":
        message = f"{name} must be one of {ctx.get('expected')} (got {_show(value)})"
    elif kind in ("too_short", "too_long"):
        info = _field_info(model, loc)
        lengths = [(getattr(m, "min_length", None), getattr(m, "max_length", None)) for m in getattr(info, "metadata", [])]
        lo = next((a for a, _ in lengths if a is not None), ctx.get("min_length"))
        hi = next((b for _, b in lengths if b is not None), ctx.get("max_length"))
        if lo is not None and lo == hi:
            need = f"exactly {lo}"
        else:
            need = f"at least {lo}" if kind == "too_short" else f"at most {hi}"
        message = f"{name} must have {need} items (got {ctx.get('actual_length')})"
    elif kind in ("model_type", "model_attributes_type", "dict_type"):
        message = f"{name} must be an object (got {_show(value)})"
    elif kind == "list_type":
        message = f"{name} must be a list (got {_show(value)})"
    elif kind == "value_error":
        message = str(error.get("msg", "")).removeprefix("Value error, ")
        if not message.startswith(name.rsplit(".", 1)[-1]) and not message.startswith(name):
            message = f"{name}: {message}"
    else:
        message = f"{name}: {error.get('msg', 'invalid value')}"
    return ErrorDetail(code="invalid_request", field=field, message=message)


def validation_error(errors: list[dict[str, Any]], model: type[BaseModel] | None = None) -> ApiError:
    """A 422 (400 for a body that is not JSON) naming the first bad field; every error is listed."""
    details = [describe(e, model) for e in errors] or [ErrorDetail(code="invalid_request", message="invalid request")]
    status = 400 if any(e.get("type") == "json_invalid" for e in errors) else 422
    first = details[0]
    return ApiError(status, "invalid_request", first.message, field=first.field, errors=details)


def validate_model(model: type[BaseModel], data: Any):
    """model.model_validate(data), raising the ApiError form on failure."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise validation_error(e.errors(), model) from None


# --- Handlers
def _body_model(request: Request) -> type[BaseModel] | None:
    route = request.scope.get("route")
    body_field = getattr(route, "body_field", None)
    annotation = getattr(getattr(body_field, "field_info", None), "annotation", None)
    return annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None


def _counted(request: Request, error: ApiError) -> JSONResponse:
    """Counts the error (shearwater_errors_total{code}) and answers it."""
    services = getattr(request.app.state, "services", None)
    if services is not None:
        services.metrics.errors.labels(error.code).inc()
    return error.response()


def install_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return _counted(request, exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return _counted(request, validation_error(list(exc.errors()), _body_model(request)))

    @app.exception_handler(HTTPException)
    async def _http(request: Request, exc: HTTPException) -> JSONResponse:
        codes = {404: "not_found", 405: "invalid_request", 413: "too_large"}
        detail = exc.detail if isinstance(exc.detail, str) else json.dumps(exc.detail)
        code = codes.get(exc.status_code, "invalid_request" if exc.status_code < 500 else "internal")
        return _counted(request, ApiError(exc.status_code, code, detail, headers=exc.headers))
