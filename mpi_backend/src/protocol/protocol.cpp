// protocol.cpp: request validation (every error names its field and limit) and reply headers.
#include "protocol/protocol.h"

#include "composite/compositor.h"
#include "protocol/request_schema.h"

#include <cmath>
#include <set>

namespace sw {

namespace {

using nlohmann::json;

[[noreturn]] void invalid(const std::string& field, const std::string& message) {
  throw ProtocolError("invalid_request", field, field.empty() ? message : field + ": " + message);
}

// Rejects keys of `obj` outside `allowed`, naming the first one.
void only_keys(const json& obj, const std::set<std::string>& allowed, const std::string& prefix) {
  for (auto it = obj.begin(); it != obj.end(); ++it)
    if (!allowed.count(it.key())) {
      std::string field = prefix.empty() ? it.key() : prefix + "." + it.key();
      std::string list;
      for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
      invalid(field, "unknown field (allowed: " + list + ")");
    }
}

// An integer JSON number as a double: a uint64 beyond the long long range stays large (never wraps into a range).
double integer_value(const json& x) {
  return x.is_number_unsigned() ? static_cast<double>(x.get<unsigned long long>()) : static_cast<double>(x.get<long long>());
}

// A finite number in the schema's range for `field` (its dotted path, which is also its schema path).
double number(const json& obj, const char* key, const std::string& field, double fallback) {
  if (!obj.contains(key) || obj[key].is_null()) return fallback;
  const json& x = obj[key];
  if (!x.is_number()) invalid(field, "must be a finite number (got " + x.dump() + ")");
  double v = x.get<double>();
  if (!std::isfinite(v)) invalid(field, "must be a finite number");
  const SchemaRange range = schema_range(field);
  if (!range.contains(v)) {
    std::ostringstream s;
    s << "must be in " << range.text() << " (got " << v << ")";
    invalid(field, s.str());
  }
  return v;
}

// An integer in the schema's range for `field`.
int integer(const json& obj, const char* key, const std::string& field, int fallback) {
  if (!obj.contains(key) || obj[key].is_null()) return fallback;
  const json& x = obj[key];
  const SchemaRange range = schema_range(field);
  if (!x.is_number_integer()) invalid(field, "must be an integer in " + range.text());
  double v = integer_value(x);
  if (!range.contains(v)) invalid(field, "must be in " + range.text() + " (got " + x.dump() + ")");
  return static_cast<int>(v);
}

std::string string_field(const json& obj, const char* key, const std::string& field) {
  if (!obj.contains(key)) invalid(field, "is required");
  if (!obj[key].is_string()) invalid(field, "must be a string");
  return obj[key].get<std::string>();
}

// A string field that must be one of a registry's `names` (what: "method", "format", ...); absent or null: `fallback`.
std::string name_field(const json& obj, const char* key, const std::string& field, const std::vector<std::string>& names,
                       const char* what, const std::string& fallback) {
  if (!obj.contains(key) || obj[key].is_null()) return fallback;
  if (!obj[key].is_string()) invalid(field, "must be a string: one of " + joined_names(names));
  try {
    return checked_name(obj[key].get<std::string>(), names, what);
  } catch (const std::invalid_argument& e) {
    invalid(field, e.what());
  }
}

const json& object_field(const json& obj, const char* key, const std::string& field) {
  static const json empty = json::object();
  if (!obj.contains(key) || obj[key].is_null()) return empty;
  if (!obj[key].is_object()) invalid(field, "must be an object");
  return obj[key];
}

void parse_view(const json& j, Request& r) {
  const json& v = object_field(j, "view", "view");
  only_keys(v, {"azimuth", "elevation", "roll", "rotation", "zoom"}, "view");
  r.view.azimuth = number(v, "azimuth", "view.azimuth", 0);
  r.view.elevation = number(v, "elevation", "view.elevation", 0);
  r.view.roll = number(v, "roll", "view.roll", 0);
  r.view.zoom = number(v, "zoom", "view.zoom", 1);
  if (v.contains("rotation") && !v["rotation"].is_null()) {
    const json& m = v["rotation"];
    if (!m.is_array() || m.size() != 3) invalid("view.rotation", "must be a 3x3 array of numbers (row-major)");
    Mat3 rot;
    for (int i = 0; i < 3; ++i) {
      if (!m[i].is_array() || m[i].size() != 3) invalid("view.rotation", "must be a 3x3 array of numbers (row-major)");
      for (int c = 0; c < 3; ++c) {
        if (!m[i][c].is_number() || !std::isfinite(m[i][c].get<double>()))
          invalid("view.rotation", "entries must be finite numbers");
        rot.m[i][c] = m[i][c].get<double>();
      }
    }
    r.view.rotation = rot;
  }
  r.view.width = integer(j, "width", "width", 256);
  r.view.height = integer(j, "height", "height", 256);
  try {
    validate_view(r.view);
  } catch (const std::invalid_argument& e) {
    std::string msg = e.what();
    invalid(msg.rfind("rotation", 0) == 0 ? "view.rotation" : "view", msg);
  }
}

// Three finite numbers at `field` in the range of the schema's items of `schema_field`
// ("crop.min" -> "crop.min[]"; "clip_planes[2].normal" -> "clip_planes[].normal[]").
Vec3 triple(const json& x, const std::string& field, const std::string& schema_field) {
  const SchemaRange range = schema_range(schema_field + "[]");
  if (!x.is_array() || x.size() != 3) invalid(field, "must be [x, y, z] with each in " + range.text());
  Vec3 out;
  for (int n = 0; n < 3; ++n) {
    if (!x[n].is_number() || !std::isfinite(x[n].get<double>()) || !range.contains(x[n].get<double>()))
      invalid(field + "[" + std::to_string(n) + "]", "must be a finite number in " + range.text() + " (got " +
                                                         x[n].dump() + ")");
    out[n] = x[n].get<double>();
  }
  return out;
}

}  // namespace

void parse_crop_clip(const json& j, CropBox* crop, std::vector<ClipPlane>* planes) {
  *crop = CropBox{};
  planes->clear();
  const json& c = object_field(j, "crop", "crop");
  only_keys(c, {"min", "max"}, "crop");
  if (c.contains("min") && !c["min"].is_null()) {
    const Vec3 v = triple(c["min"], "crop.min", "crop.min");
    crop->min = {v.x, v.y, v.z};
  }
  if (c.contains("max") && !c["max"].is_null()) {
    const Vec3 v = triple(c["max"], "crop.max", "crop.max");
    crop->max = {v.x, v.y, v.z};
  }
  static const char* kAxis[3] = {"x", "y", "z"};
  for (int a = 0; a < 3; ++a)
    if (crop->max[a] < crop->min[a])
      invalid("crop.max", std::string("must be >= crop.min along every axis (") + kAxis[a] + ": " +
                              json(crop->max[a]).dump() + " < " + json(crop->min[a]).dump() + ")");
  if (!j.contains("clip_planes") || j["clip_planes"].is_null()) return;
  const json& list = j["clip_planes"];
  const std::size_t max = schema_max_size("clip_planes");
  if (!list.is_array()) invalid("clip_planes", "must be an array of at most " + std::to_string(max) + " planes");
  if (list.size() > max)
    invalid("clip_planes", "has " + std::to_string(list.size()) + " planes; at most " + std::to_string(max) +
                               " are allowed");
  for (std::size_t n = 0; n < list.size(); ++n) {
    const std::string field = "clip_planes[" + std::to_string(n) + "]";
    const json& p = list[n];
    if (!p.is_object()) invalid(field, "must be an object {\"normal\": [nx, ny, nz], \"offset\": d}");
    only_keys(p, {"normal", "offset"}, field);
    if (!p.contains("normal") || !p.contains("offset")) invalid(field, "needs both \"normal\" and \"offset\"");
    ClipPlane plane;
    plane.normal = triple(p["normal"], field + ".normal", "clip_planes[].normal");
    if (plane.normal.x == 0 && plane.normal.y == 0 && plane.normal.z == 0)
      invalid(field + ".normal", "must not be zero (it points into the removed half-space)");
    const SchemaRange range = schema_range("clip_planes[].offset");
    const json& d = p["offset"];
    if (!d.is_number() || !std::isfinite(d.get<double>()) || !range.contains(d.get<double>()))
      invalid(field + ".offset", "must be a finite number in " + range.text() + " (got " + d.dump() + ")");
    plane.offset = d.get<double>();
    planes->push_back(plane);
  }
}

namespace {

void parse_render(const json& j, Request& r, int ranks) {
  only_keys(j, {"v", "id", "type", "dataset", "view", "width", "height", "transfer_function", "shading", "method",
                "grid", "compositing", "blend", "quality", "background", "format", "jpeg_quality", "crop", "clip_planes"},
            "");
  r.dataset = string_field(j, "dataset", "dataset");
  if (std::string refusal = dataset_name_error(r.dataset); !refusal.empty()) invalid("dataset", refusal);
  if (r.type == RequestType::load || r.type == RequestType::unload) return;
  parse_view(j, r);

  // Transfer function: a preset name or an inline object.
  if (!j.contains("transfer_function") || j["transfer_function"].is_null()) {
    r.tf = preset("linear-grey");
    r.tf_label = "linear-grey";
  } else if (j["transfer_function"].is_string()) {
    r.tf_label = j["transfer_function"].get<std::string>();
    const std::size_t max = request_limits().preset_name_max;
    if (r.tf_label.empty() || r.tf_label.size() > max)
      invalid("transfer_function", "must be a preset name of 1.." + std::to_string(max) + " characters");
    try {
      r.tf = preset(r.tf_label);
    } catch (const TransferFunctionError& e) {
      throw ProtocolError("not_found", "transfer_function", std::string("transfer_function: ") + e.what());
    }
  } else if (j["transfer_function"].is_object()) {
    r.tf_label = "inline";
    const json& tf = j["transfer_function"];
    const std::size_t name_max = schema_max_size("transfer_function.name");
    if (tf.contains("name") && tf["name"].is_string() && tf["name"].get_ref<const std::string&>().size() > name_max)
      invalid("transfer_function", "name must have at most " + std::to_string(name_max) + " characters (got " +
                                       std::to_string(tf["name"].get_ref<const std::string&>().size()) + ")");
    try {
      r.tf = transfer_function_from_json(j["transfer_function"]);
    } catch (const std::exception& e) {
      invalid("transfer_function", e.what());
    }
  } else {
    invalid("transfer_function", "must be a preset name or a transfer function object");
  }
  if (j.contains("shading") && !j["shading"].is_null()) {
    if (!j["shading"].is_boolean()) invalid("shading", "must be true, false or null");
    r.shading = j["shading"].get<bool>();
  }

  // Method and grid.
  r.method = name_field(j, "method", "method", partition_method_choices(), "method", r.method);
  if (j.contains("grid") && !j["grid"].is_null()) {
    const json& g = j["grid"];
    const SchemaRange side = schema_range("grid[]");
    if (!g.is_array() || g.size() != 2) invalid("grid", "must be [Pv, Ph] with integers in " + side.text());
    for (int i = 0; i < 2; ++i)  // an element is named as the server names it: grid[0]
      if (!g[i].is_number_integer() || !side.contains(integer_value(g[i])))
        invalid("grid[" + std::to_string(i) + "]", "must be an integer in " + side.text() + " (got " + g[i].dump() + ")");
    long long pv = g[0].get<long long>(), ph = g[1].get<long long>();
    if (pv * ph != ranks)
      invalid("grid", "Pv x Ph = " + std::to_string(pv * ph) + " must equal the pool's " + std::to_string(ranks) +
                          " ranks");
    r.grid = Grid{static_cast<int>(pv), static_cast<int>(ph)};
  }

  r.compositing = name_field(j, "compositing", "compositing", composite_strategy_names(), "strategy", r.compositing);
  r.blend = blend_mode_from_name(
      name_field(j, "blend", "blend", blend_mode_names(), "blend mode", blend_mode_name(r.blend)));

  // Quality.
  const json& q = object_field(j, "quality", "quality");
  only_keys(q, {"ert", "min_opacity", "mode", "max_rmse", "slice_samples"}, "quality");
  r.slice_samples = integer(q, "slice_samples", "quality.slice_samples", 1);
  r.ert = static_cast<float>(number(q, "ert", "quality.ert", 1.0));
  r.min_opacity = static_cast<float>(number(q, "min_opacity", "quality.min_opacity", 0.0));
  if (q.contains("max_rmse") && !q["max_rmse"].is_null()) r.max_rmse = number(q, "max_rmse", "quality.max_rmse", 0.0);
  r.interactive = quality_mode_from_name(name_field(q, "mode", "quality.mode", quality_mode_names(), "quality mode",
                                                    quality_mode_name(QualityMode::still))) == QualityMode::interactive;

  if (j.contains("background") && !j["background"].is_null()) {
    const json& b = j["background"];
    const SchemaRange channel = schema_range("background[]");
    if (!b.is_array() || b.size() != 3) invalid("background", "must be [r, g, b] with each in " + channel.text() + ", or null");
    double c[3];
    for (int n = 0; n < 3; ++n) {
      if (!b[n].is_number() || !std::isfinite(b[n].get<double>()) || !channel.contains(b[n].get<double>()))
        invalid("background", "must be [r, g, b] with each in " + channel.text() + ", or null");
      c[n] = b[n].get<double>();
    }
    r.background = Vec3{c[0], c[1], c[2]};
  }

  r.format = image_format_from_name(name_field(j, "format", "format", image_format_names(), "format",
                                               format_wire_name(r.format)));
  r.jpeg_quality = integer(j, "jpeg_quality", "jpeg_quality", 90);
  parse_crop_clip(j, &r.crop, &r.clip_planes);
}

json parse_header_json(const std::string& header) {
  // The nesting limit is checked while parsing, before a deep value is built (or torn down recursively). The
  // error names the top-level field the deep value is under, as the server's check does.
  const int max_depth = request_limits().max_depth;
  std::string top_key;  // the top-level key being parsed
  json::parser_callback_t limit = [&](int depth, json::parse_event_t event, json& parsed) {
    if (event == json::parse_event_t::key && depth == 1) top_key = parsed.get<std::string>();
    if ((event == json::parse_event_t::object_start || event == json::parse_event_t::array_start) &&
        depth + 1 > max_depth)  // `depth` counts the containers around the one that starts
      invalid(top_key, "nested deeper than " + std::to_string(max_depth) +
                           " levels (the protocol's limit on JSON nesting)");
    return true;
  };
  json j = json::parse(header, limit, /*allow_exceptions=*/false);
  if (j.is_discarded()) invalid("", "the request header is not valid JSON");
  return j;
}

}  // namespace

Request parse_request(const json& j, int ranks) {
  if (!j.is_object()) invalid("", "the request header must be a JSON object");
  Request r;
  if (j.contains("id")) {
    if (j["id"].is_string() && j["id"].get_ref<const std::string&>().size() > request_limits().id_max)
      invalid("id", "must be at most " + std::to_string(request_limits().id_max) + " characters");
    r.id = j["id"];
  }
  if (!j.contains("v") || !j["v"].is_number_integer() || j["v"].get<long long>() != 1)
    invalid("v", "protocol version must be 1");
  if (!j.contains("type") || !j["type"].is_string())
    invalid("type", "is required: one of " + joined_names(request_type_names()));
  r.type = request_type_from_name(name_field(j, "type", "type", request_type_names(), "type", ""));
  if (r.type == RequestType::render || r.type == RequestType::load || r.type == RequestType::unload)
    parse_render(j, r, ranks);
  return r;
}

Request parse_request(const std::string& header, int ranks) {
  return parse_request(parse_header_json(header), ranks);
}

std::string framing_error(std::size_t frames, std::size_t delimiter) {
  if (delimiter >= frames) return "a request is an empty delimiter frame, then the header frame: no delimiter came";
  if (delimiter + 1 == frames) return "a request is an empty delimiter frame, then the header frame: no header came";
  if (delimiter + 2 < frames)
    return "a request is one header frame after the delimiter, got " + std::to_string(frames - delimiter - 1) +
           " frames (a reply, not a request, carries an image frame)";
  return "";
}

json request_id_of(const std::string& header) {
  json j;
  try {
    j = parse_header_json(header);
  } catch (const ProtocolError&) {  // too deep: no id is echoed
    return nullptr;
  }
  if (j.is_object() && j.contains("id") &&
      !(j["id"].is_string() && j["id"].get_ref<const std::string&>().size() > request_limits().id_max))
    return j["id"];
  return nullptr;
}

json error_reply(const json& id, const ProtocolError& e) {
  return {{"v", 1}, {"id", id}, {"ok", false},
          {"error", {{"code", e.code}, {"field", e.field.empty() ? json(nullptr) : json(e.field)}, {"message", e.what()}}}};
}

json ok_reply(const json& id, RequestType type) {
  return {{"v", 1}, {"id", id}, {"ok", true}, {"type", request_type_name(type)}};
}

}  // namespace sw
