# models.py: typed request and response bodies of the HTTP and WebSocket API.
#
# RenderRequest mirrors the render fields of the pool protocol (proto/schema/request.json)
# one to one, so a client may send the same object the pool would take minus v/type/id;
# the server fills every default before it forwards a request. Numbers are strict
# (no "30" strings) and finite; messages name the field and its limit (app/errors.py).
from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, StrictBool, field_validator

from app.names import COMPOSITORS, METHODS, BlendMode, Compositing, EncodedFormat, ImageFormat, Method, QualityMode
from app.request_schema import DATASET_NAME_MAX, DATASET_NAME_PATTERN, PRESET_NAME_MAX, bounds, max_size
from app.transfer_function import InlineTransferFunction, TransferFunctionError, check_inline_tf

MAX_SIDE = int(bounds("width")["le"])               # proto: width and height limit (the schema's)
ROTATION_TOLERANCE = 1e-3                          # |R R^T - I| and |det R - 1| allowed

# Every range and pattern below is the schema's (app/request_schema.py reads proto/schema/request.json).
Angle = Annotated[float, Field(strict=True, allow_inf_nan=False, **bounds("view.azimuth"), description="degrees")]
Unit = Annotated[float, Field(strict=True, allow_inf_nan=False, **bounds("background[]"))]
GridSide = Annotated[int, Field(strict=True, **bounds("grid[]"))]
DatasetName = Annotated[str, Field(pattern=DATASET_NAME_PATTERN, max_length=DATASET_NAME_MAX)]


class StrictModel(BaseModel):
    """Unknown keys are errors, as on the wire."""

    model_config = ConfigDict(extra="forbid")


def _transfer_function(value: Any) -> str | dict:
    """Preset name (checked against the catalogue by the route) or an inline TF (checked here)."""
    if isinstance(value, str):
        if not 1 <= len(value) <= PRESET_NAME_MAX:
            raise ValueError(f"transfer_function must be a preset name of 1..{PRESET_NAME_MAX} characters")
        return value
    if isinstance(value, dict):
        try:
            return check_inline_tf(value)
        except TransferFunctionError as e:
            raise ValueError(str(e)) from None
    raise ValueError("transfer_function must be a preset name or an inline transfer function object")


TransferFunctionField = Annotated[
    str | dict, PlainValidator(_transfer_function, json_schema_input_type=str | InlineTransferFunction)
]


# --- Render
class ViewModel(StrictModel):
    """Camera: angles (R = Rz(roll) Rx(elevation) Ry(azimuth)) or an explicit rotation, and zoom."""

    model_config = ConfigDict(extra="forbid", title="View")
    azimuth: Angle = 0.0    # degrees, right-hand about world +y (applied first)
    elevation: Angle = 0.0  # degrees, right-hand about world +x
    roll: Angle = 0.0       # degrees, right-hand about world +z (applied last)
    rotation: list[list[Annotated[float, Field(strict=True, allow_inf_nan=False)]]] | None = Field(
        None, description="world_from_volume rotation, 3x3 row-major, orthonormal with det +1; overrides the angles")
    zoom: float = Field(1.0, strict=True, allow_inf_nan=False, **bounds("view.zoom"), description="magnification")

    @field_validator("rotation")
    @classmethod
    def _rotation(cls, r: list[list[float]] | None) -> list[list[float]] | None:
        if r is None:
            return r
        if len(r) != 3 or any(len(row) != 3 for row in r):
            raise ValueError("rotation must be a 3x3 matrix (three rows of three numbers)")
        for i in range(3):
            for j in range(3):
                dot = sum(r[i][k] * r[j][k] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > ROTATION_TOLERANCE:
                    raise ValueError(f"rotation must be orthonormal (row {i} . row {j} = {dot:.6g})")
        det = (r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
               + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]))
        if abs(det - 1.0) > ROTATION_TOLERANCE:
            raise ValueError(f"rotation must have determinant +1 (got {det:.6g}); a reflection is not a rotation")
        return r


class QualityModel(StrictModel):
    """Speed/exactness trade-offs; ert 1 and min_opacity 0 are exact."""

    model_config = ConfigDict(extra="forbid", title="Quality")
    ert: float = Field(1.0, strict=True, allow_inf_nan=False, **bounds("quality.ert"),
                       description="early ray termination opacity")
    min_opacity: float = Field(0.0, strict=True, allow_inf_nan=False, **bounds("quality.min_opacity"),
                               description="skip voxels at or below")
    mode: QualityMode = "still"
    max_rmse: float | None = Field(None, strict=True, allow_inf_nan=False, **bounds("quality.max_rmse"),
                                   description="largest expected RMSE (0..255) against the reference ray caster: the pool "
                                   "renders with the fastest calibrated setting within it (docs/estimate.md)")
    slice_samples: int = Field(1, strict=True, **bounds("quality.slice_samples"),
                               description="samples per voxel slice along the coarsest axis (1 = voxel slices only)")


Fraction = Annotated[float, Field(strict=True, allow_inf_nan=False, **bounds("crop.min[]"))]
NormalComponent = Annotated[float, Field(strict=True, allow_inf_nan=False, **bounds("clip_planes[].normal[]"))]


class CropModel(StrictModel):
    """Crop box in normalized data coordinates (0..1 along the data's own x, y, z); a voxel stays when its centre is inside."""

    model_config = ConfigDict(extra="forbid", title="Crop")
    min: list[Fraction] = Field([0.0, 0.0, 0.0], min_length=3, max_length=3, description="[x, y, z] lowest kept")
    max: list[Fraction] = Field([1.0, 1.0, 1.0], min_length=3, max_length=3, description="[x, y, z] highest kept, >= min")

    @field_validator("max")
    @classmethod
    def _max_not_below_min(cls, hi: list[float], info) -> list[float]:
        lo = info.data.get("min") or [0.0, 0.0, 0.0]
        for axis, a, b in zip("xyz", lo, hi):
            if b < a:
                raise ValueError(f"must be >= crop.min along every axis ({axis}: {b:g} < {a:g})")
        return hi


class ClipPlaneModel(StrictModel):
    """Removes the half-space normal . (p - centre) > offset (p a voxel's physical position, centre the volume's)."""

    model_config = ConfigDict(extra="forbid", title="ClipPlane")
    normal: list[NormalComponent] = Field(..., min_length=3, max_length=3, description="[nx, ny, nz] data axes, not zero")
    offset: float = Field(..., strict=True, allow_inf_nan=False, **bounds("clip_planes[].offset"),
                          description="physical units (the data's spacing) from the centre along the unit normal")

    @field_validator("normal")
    @classmethod
    def _not_zero(cls, n: list[float]) -> list[float]:
        if not any(n):
            raise ValueError("must not be zero (it points into the removed half-space)")
        return n


ClipPlanes = Annotated[list[ClipPlaneModel] | None, Field(max_length=max_size("clip_planes"))]


class RenderRequest(StrictModel):
    """POST /render body (and the render part of a WebSocket view update)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{
            "dataset": "cthead", "view": {"azimuth": 30, "elevation": 20}, "width": 256, "height": 256,
            "transfer_function": "ct-bone", "method": "auto", "format": "png"}]},
    )
    dataset: DatasetName = Field(..., description="data set name (GET /datasets)")
    view: ViewModel = Field(default_factory=ViewModel)
    width: int = Field(512, strict=True, **bounds("width"), description="pixels")
    height: int = Field(512, strict=True, **bounds("height"), description="pixels")
    transfer_function: TransferFunctionField = Field("linear-grey", description="preset name (GET /presets) or inline")
    shading: StrictBool | None = Field(None, description="null = as the transfer function says")
    method: Method = "auto"
    grid: list[GridSide] | None = Field(
        None, min_length=2, max_length=2, description="[Pv, Ph] for 2d methods; Pv*Ph = the pool's ranks")
    compositing: Compositing = Field("automatic", description="compositing strategy; automatic = the exact one "
                                     "for the partition; column_warp_over is the paper's order (not exact)")
    blend: BlendMode = Field("composite", description="how samples along a ray combine: composite (over); mip / "
                             "minip (largest / smallest value along the ray, then the transfer function's colour and "
                             "opacity at it); average (mean value, then classified); projections are unshaded")
    quality: QualityModel = Field(default_factory=QualityModel)
    background: list[Unit] | None = Field(  # a factory: a list default is deep-copied on every validation
        default_factory=lambda: [0.0, 0.0, 0.0], json_schema_extra={"default": [0.0, 0.0, 0.0]},
        min_length=3, max_length=3, description="[r, g, b] in [0, 1]; null = transparent")
    format: ImageFormat = "png"
    jpeg_quality: int = Field(90, strict=True, **bounds("jpeg_quality"))
    crop: CropModel | None = Field(None, description="crop box; null = the whole volume")
    clip_planes: ClipPlanes = Field(None, description="at most 6 clip planes; null = none")

    def to_wire(self, request_id: str) -> dict[str, Any]:
        """The pool request header (proto/schema/request.json), every field explicit."""
        header: dict[str, Any] = {"v": 1, "type": "render", "id": request_id}
        header.update(self.model_dump(mode="json"))
        if header["view"].get("rotation") is None:
            header["view"].pop("rotation", None)
        if header["compositing"] == "automatic":  # the pool's default; left out for pools older than the field
            header.pop("compositing")
        if header["blend"] == "composite":  # the pool's default, likewise
            header.pop("blend")
        if header["quality"].get("slice_samples") == 1:  # the pool's default, likewise
            header["quality"].pop("slice_samples")
        if header["quality"].get("max_rmse") is None:  # absent: the request's own settings
            header["quality"].pop("max_rmse")
        return header


# --- WebSocket
class StreamUpdate(StrictModel):
    """A client -> server WebSocket message {"type": "view", ...}: any render fields, merged into the client's state."""

    model_config = ConfigDict(extra="forbid", title="StreamUpdate")
    type: Literal["view"] = "view"
    moving: StrictBool = Field(False, description="true while the user drags: interactive frames until it rests")
    client_seq: int | None = Field(None, strict=True, ge=0, description="echoed in the frame that shows this update")
    dataset: DatasetName | None = None
    view: ViewModel | None = None
    width: int | None = Field(None, strict=True, **bounds("width"))
    height: int | None = Field(None, strict=True, **bounds("height"))
    transfer_function: TransferFunctionField | None = None
    shading: StrictBool | None = None
    method: Method | None = None
    grid: list[GridSide] | None = Field(None, min_length=2, max_length=2)
    compositing: Compositing | None = None
    blend: BlendMode | None = None
    quality: QualityModel | None = None
    background: list[Unit] | None = Field(None, min_length=3, max_length=3)
    format: EncodedFormat | None = Field(None, description="still-frame encoding (interactive frames are JPEG)")
    jpeg_quality: int | None = Field(None, strict=True, **bounds("jpeg_quality"))
    crop: CropModel | None = None
    clip_planes: ClipPlanes = None


# --- Responses
class ErrorDetail(BaseModel):
    code: str = Field(..., description="invalid_request | not_found | bad_dataset | too_large | unavailable | timeout | internal")
    field: str | None = Field(None, description="dotted path of the offending field")
    message: str


class ErrorResponse(BaseModel):
    error: ErrorDetail
    errors: list[ErrorDetail] = Field(default_factory=list, description="every problem found, the first is `error`")


class Timings(BaseModel):
    model_config = ConfigDict(extra="allow")
    repartition: float | None = None
    render: float | None = None
    warp: float | None = None
    composite: float | None = None
    encode: float | None = None
    total: float | None = None


class RankFigures(BaseModel):
    """One rank's figures for a frame (proto/schema/reply.json ranks[]); the timings and counters pass through."""

    model_config = ConfigDict(extra="allow")
    rank: int
    host: str | None = Field(None, description="the host this rank runs on (its host name)")


class RenderMetadata(BaseModel):
    """The pool's reply header for a render, plus the server's own timings."""

    model_config = ConfigDict(extra="allow")
    width: int
    height: int
    format: str
    content_type: str
    partition: dict[str, Any] | None = None
    repartitioned: bool | None = None
    bytes_moved: int | None = None
    voxels_composited: int | None = None
    timings_ms: Timings = Field(default_factory=Timings)
    ranks: list[RankFigures] | int | None = None
    server_ms: dict[str, float] = Field(default_factory=dict, description="queue (wait for the pool) and total, server side")
    quality_used: dict[str, Any] | None = Field(None, description="the quality settings the frame was rendered with")
    estimated_rmse: float | None = Field(None, description="expected RMSE (0..255) against the reference ray caster, "
                                         "null until the pool's calibration is ready (docs/estimate.md)")
    estimate: str | None = Field(None, description="ready, nearest, pending, unsupported or failed")
    quality_choice: str | None = Field(None, description="with quality.max_rmse: met, unmet, pending or unsupported")


class RenderJsonResponse(BaseModel):
    """POST /render?metadata=true: the image base64-encoded with the full reply metadata."""

    metadata: RenderMetadata
    image_base64: str


class DatasetInfo(BaseModel):
    name: str
    format: Literal["raw", "nrrd"]
    origin: Literal["bundled", "uploaded"]
    dims: list[int] | None = None
    dtype: str | None = None
    spacing: list[float] | None = None
    value_range: list[float] | None = None
    bytes: int | None = Field(None, description="size of the voxel file on disk")
    description: str | None = None
    resident: bool = Field(False, description="loaded in the pool's memory")


class DatasetList(BaseModel):
    datasets: list[DatasetInfo]


class HistogramResponse(BaseModel):
    """GET /datasets/{name}/histogram: voxel counts in equal bins over the value range (bin i covers
    normalized transfer-function values [i/bins, (i+1)/bins]; the last bin includes the maximum)."""

    dataset: str
    dtype: str
    voxels: int = Field(..., description="voxels in the data set")
    nonfinite: int = Field(0, description="NaN or infinite voxels (float data), counted in no bin")
    value_range: list[float] = Field(..., min_length=2, max_length=2, description="[min, max] of the voxels")
    bins: int
    bin_width: float = Field(..., description="in voxel value units")
    counts: list[int] = Field(..., description="voxels per bin")
    log_counts: list[float] | None = Field(None, description="log10(1 + count) per bin, with ?log=true")


class UploadResponse(BaseModel):
    dataset: DatasetInfo
    progress_id: str = Field(..., description="the upload's progress (GET /progress/{id})")
    converted_from: Literal["raw", "nrrd", "nifti"]
    load_progress_id: str | None = Field(None, description="the pool's load of the new data set, if the pool is up")


class PresetInfo(BaseModel):
    name: str
    tuned_for: str
    description: str


class PresetList(BaseModel):
    presets: list[PresetInfo]
    methods: list[str] = Field(default_factory=lambda: list(METHODS))
    compositors: list[str] = Field(default_factory=lambda: list(COMPOSITORS))


class PoolInfo(BaseModel):
    state: Literal["stopped", "starting", "up", "restarting", "down"]
    managed: bool = Field(..., description="the server spawns and restarts the pool itself")
    endpoint: str
    ranks: int | None = Field(None, description="rank count of the running pool")
    ranks_wanted: int
    pid: int | None = Field(None, description="mpirun's process id")
    generation: int = Field(0, description="starts so far")
    restarts: int = 0
    uptime_s: float | None = None
    last_heartbeat_s: float | None = Field(None, description="seconds since the last reply from the pool")
    queue_depth: int = 0
    last_error: str | None = None
    retry_after_s: int | None = None


class HealthResponse(BaseModel):
    status: Literal["ok", "starting", "unresponsive", "unavailable"]  # unresponsive: no reply within heartbeat_timeout_s
    pool: PoolInfo
    datasets: list[Any] = Field(default_factory=list, description="resident data sets as the pool reports them")
    requests_served: int | None = None
    memory_limit_bytes: int | None = None


class ProgressInfo(BaseModel):
    id: str
    kind: Literal["upload", "load", "pool_start"]
    label: str
    state: Literal["running", "done", "failed"]
    stage: str
    fraction: float | None = Field(None, description="0..1, null while a stage cannot tell")
    message: str | None = None
    started_at: float
    updated_at: float


class ProgressList(BaseModel):
    tasks: list[ProgressInfo]


class PoolRestartRequest(StrictModel):
    ranks: int | None = Field(None, strict=True, ge=1, le=256, description="new rank count; null = keep")


class PoolRestartResponse(BaseModel):
    progress_id: str
    ranks: int


class LoadResponse(BaseModel):
    dataset: str
    load_ms: float | None = None
    progress_id: str

