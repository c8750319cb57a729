# names.py: the names several places spell, one tuple per concept, in the order of their enum in
# proto/schema/request.json. The pydantic models take their Literal types from here (app/models.py,
# app/transfer_function.py, app/core/settings.py), and scripts/ and tests/ import the tuples rather than spell
# them. tests/server/test_names.py checks each tuple against its schema enum and the models against the tuples;
# the C++ registries are checked against the same enums (mpi_backend/src/protocol/names_test.cpp).
# Light on purpose: it imports nothing of the server, so the scripts can take it alone.
from __future__ import annotations

from typing import Literal

METHODS = ("slice", "volume", "sheared", "1d", "2d", "1d-balanced", "2d-balanced", "auto")  # request "method"
AUTO_METHOD = METHODS[-1]                # the pool picks 1d-balanced or 2d-balanced for its rank count
PARTITION_METHODS = METHODS[:-1]         # the concrete methods (C++ partition_method_names())
COMPOSITORS = ("automatic", "merge_gatherv", "over_gather", "binary_swap", "column_over_merge", "column_warp_over")
BLEND_MODES = ("composite", "mip", "minip", "average")  # request "blend"; composite is the pool's default
FORMATS = ("png", "jpeg", "webp", "raw", "float")       # request "format": the reply image's encoding
ENCODED_FORMATS = FORMATS[:3]            # the compressed images (raw and float are pixel arrays)
QUALITY_MODES = ("still", "interactive")  # request "quality.mode"
REQUEST_TYPES = ("render", "ping", "status", "load", "unload", "shutdown")  # request "type"
TF_DOMAINS = ("normalized", "absolute")  # inline transfer function "domain"
RESIDENCIES = ("auto", "replicated", "distributed")  # swpool --residency (C++ engine.h residency_names())

Method = Literal[METHODS]
Compositing = Literal[COMPOSITORS]
BlendMode = Literal[BLEND_MODES]
ImageFormat = Literal[FORMATS]
EncodedFormat = Literal[ENCODED_FORMATS]
QualityMode = Literal[QUALITY_MODES]
RequestType = Literal[REQUEST_TYPES]
TfDomain = Literal[TF_DOMAINS]
Residency = Literal[RESIDENCIES]
