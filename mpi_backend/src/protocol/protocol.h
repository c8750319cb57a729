// protocol.h: the server <-> pool wire protocol v1 (proto/README.md): request parsing with
// field-naming validation, and reply headers. Pure: no MPI, no ZeroMQ.
#pragma once

#include <functional>
#include <optional>
#include <stdexcept>
#include <string>

#include <nlohmann/json.hpp>

#include "partition/partition.h"
#include "protocol/names.h"
#include "render/crop_clip.h"
#include "render/blend.h"
#include "io/image_io.h"
#include "transfer/transfer_function.h"
#include "view/view.h"

namespace sw {

// A request the pool refuses. `field` is the dotted path of the offending
// field (empty when none), `code` one of the protocol's error codes.
struct ProtocolError : std::runtime_error {
  std::string code;   // invalid_request | not_found | bad_dataset | internal
  std::string field;  // e.g. "view.azimuth"
  ProtocolError(std::string c, std::string f, const std::string& message)
      : std::runtime_error(message), code(std::move(c)), field(std::move(f)) {}
};

// Request Definition: a validated request header.
struct Request {
  nlohmann::json id;                       // client's id, echoed (null if absent)
  RequestType type = RequestType::render;  // what to do
  std::string dataset;                     // data set name (render, load, unload)
  View view;                               // camera and output size
  TransferFunction tf;                     // classification
  std::string tf_label;                    // preset name or "inline"
  std::optional<bool> shading;             // override of the TF's shading switch
  std::string method = kAutoMethod;        // partition method or "auto" (partition_method_choices())
  std::optional<Grid> grid;                // Pv x Ph for 2d methods
  std::string compositing = "automatic";   // compositing strategy (composite/compositor.h)
  BlendMode blend = BlendMode::composite;  // how samples along a ray combine (render/blend.h)
  float ert = 1.0f;                        // early ray termination threshold, (0, 1]
  float min_opacity = 0.0f;                // transparency threshold, [0, 1)
  CropBox crop;                            // voxels kept, normalized data coordinates (render/crop_clip.h)
  std::vector<ClipPlane> clip_planes;      // half-spaces removed (at most the schema's clip_planes maxItems)
  bool interactive = false;                // quality mode: interactive (vs still)
  int slice_samples = 1;                   // quality.slice_samples: samples per voxel slice along the coarsest
                                           // axis (render/interpolated_slices.h), 1..kMaxSliceSamples
  std::optional<double> max_rmse;          // quality.max_rmse: the pool picks the fastest calibrated setting
                                           // whose expected RMSE (0..255) stays within it (engine/error_estimate.h)
  std::optional<Vec3> background;          // opaque background, or transparent
  ImageFormat format = ImageFormat::png;   // reply image encoding
  int jpeg_quality = 90;                   // 1..100
};

// Parses and validates a request header. `ranks` is the pool's size (a grid
// must multiply to it). Dataset existence is the pool's check, not this one's.
// Throws ProtocolError naming the field and the limit.
Request parse_request(const std::string& header, int ranks);
Request parse_request(const nlohmann::json& header, int ranks);

// The request's "crop" and "clip_planes" (absent: everything kept), checked against the
// schema's limits; also swrender's --crop and --clip. Throws ProtocolError naming the field.
void parse_crop_clip(const nlohmann::json& header, CropBox* crop, std::vector<ClipPlane>* planes);

// Why a message as the pool's ROUTER receives it is not a request: the framing is [envelope...] [empty
// delimiter] [header], nothing after (proto/README.md). `frames` counts every frame, `delimiter` is the index of
// the first empty one (`frames` when none). Empty when the framing is right.
std::string framing_error(std::size_t frames, std::size_t delimiter);

// Request type and id of a header that may be malformed (for the error reply).
nlohmann::json request_id_of(const std::string& header);

nlohmann::json error_reply(const nlohmann::json& id, const ProtocolError& e);
nlohmann::json ok_reply(const nlohmann::json& id, RequestType type);

}  // namespace sw
