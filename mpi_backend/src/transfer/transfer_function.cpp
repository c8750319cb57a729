// transfer_function.cpp: piecewise-linear lookups, the JSON form with its checks, and the named presets.
#include "transfer/transfer_function.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <initializer_list>
#include <sstream>

namespace sw {

// TransferFunction Public Methods

bool TransferFunction::is_grey() const {
  for (const ColorPoint& p : color)
    if (p.rgb.x != p.rgb.y || p.rgb.y != p.rgb.z) return false;
  return true;  // no colour points means white, which is grey
}

// Piecewise-linear interpolation of field(point) over points sorted by value,
// constant beyond the ends. Two points with the same value make a step; the
// value at the step is the right-hand one.
template <typename Point, typename Field>
static auto interpolate(const std::vector<Point>& points, double value, Field field) {
  auto hi = std::upper_bound(points.begin(), points.end(), value,
                             [](double v, const Point& p) { return v < p.value; });  // first point right of value
  if (hi == points.begin()) return field(points.front());
  if (hi == points.end()) return field(points.back());
  auto lo = hi - 1;                                     // last point at or left of value
  double t = (value - lo->value) / (hi->value - lo->value);  // position in the segment, [0, 1)
  return field(*lo) + t * (field(*hi) - field(*lo));
}

double TransferFunction::opacity_at(double value) const {
  if (opacity.empty() || std::isnan(value)) return 0;
  return interpolate(opacity, value, [](const OpacityPoint& p) { return p.alpha; });
}

Vec3 TransferFunction::color_at(double value) const {
  if (color.empty()) return Vec3{1, 1, 1};
  return interpolate(color, value, [](const ColorPoint& p) { return p.rgb; });
}

double TransferFunction::gradient_factor_at(double gradient) const {
  if (gradient_opacity.empty()) return 1;
  return interpolate(gradient_opacity, gradient, [](const GradientOpacityPoint& p) { return p.factor; });
}

// Validation

static std::string number_text(double x) {
  std::ostringstream s;
  s << x;
  return s.str();
}

[[noreturn]] static void fail(const std::string& message) { throw TransferFunctionError("transfer function: " + message); }

const std::vector<std::string>& tf_domain_names() {
  static const std::vector<std::string> names = {"normalized", "absolute"};  // enum order
  return names;
}

// A shading coefficient: finite and >= 0.
static void check_non_negative(double x, const std::string& field) {
  if (!std::isfinite(x) || x < 0) fail(field + " must be a finite number >= 0 (got " + number_text(x) + ")");
}

// A colour or opacity: finite and in [0, 1].
static void check_unit(double x, const std::string& field) {
  if (!std::isfinite(x) || x < 0 || x > 1) fail(field + " must be in [0, 1] (got " + number_text(x) + ")");
}

// The value of point i of a list: finite, in [0, 1] for the normalized domain,
// and not below the previous point's value.
template <typename Point>
static void check_values(const std::vector<Point>& points, const char* list, TfDomain domain,
                         size_t max_points = kMaxTfPoints) {
  if (points.size() > max_points)
    fail(std::string(list) + " has " + std::to_string(points.size()) + " points; at most " +
         std::to_string(max_points) + " are allowed");
  for (size_t i = 0; i < points.size(); ++i) {
    std::string field = std::string(list) + "[" + std::to_string(i) + "].value";  // e.g. opacity[3].value
    double v = points[i].value;
    if (!std::isfinite(v)) fail(field + " must be finite (got " + number_text(v) + ")");
    if (domain == TfDomain::normalized && (v < 0 || v > 1))
      fail(field + " must be in [0, 1] in the normalized domain (got " + number_text(v) + ")");
    if (i > 0 && v < points[i - 1].value)
      fail(field + " must be >= " + list + "[" + std::to_string(i - 1) + "].value (" + number_text(v) + " < " +
           number_text(points[i - 1].value) + "); points must be sorted by value");
  }
}

void validate_transfer_function(const TransferFunction& tf) {
  check_values(tf.opacity, "opacity", tf.domain);
  for (size_t i = 0; i < tf.opacity.size(); ++i)
    check_unit(tf.opacity[i].alpha, "opacity[" + std::to_string(i) + "].alpha");
  check_values(tf.color, "color", tf.domain);
  check_values(tf.gradient_opacity, "gradient_opacity", TfDomain::normalized, kMaxGradientPoints);  // g: normalized
  for (size_t i = 0; i < tf.gradient_opacity.size(); ++i)
    check_unit(tf.gradient_opacity[i].factor, "gradient_opacity[" + std::to_string(i) + "].factor");
  static const char* kChannel[3] = {"r", "g", "b"};
  for (size_t i = 0; i < tf.color.size(); ++i)
    for (int c = 0; c < 3; ++c)
      check_unit(tf.color[i].rgb[c], "color[" + std::to_string(i) + "]." + kChannel[c]);
  const Shading& s = tf.shading;
  check_non_negative(s.ambient, "shading.ambient");
  check_non_negative(s.diffuse, "shading.diffuse");
  check_non_negative(s.specular, "shading.specular");
  check_non_negative(s.shininess, "shading.shininess");
  if (s.lights.size() > kMaxTfLights)
    fail("shading.lights has " + std::to_string(s.lights.size()) + " lights; at most " +
         std::to_string(kMaxTfLights) + " are allowed");
  for (size_t i = 0; i < s.lights.size(); ++i) {
    std::string field = "shading.lights[" + std::to_string(i) + "]";
    Vec3 d = s.lights[i].direction;  // towards the light, eye space
    for (int a = 0; a < 3; ++a)
      if (!std::isfinite(d[a])) fail(field + ".direction must have finite components");
    if (d.x == 0 && d.y == 0 && d.z == 0) fail(field + ".direction must not be zero (it points towards the light)");
    check_non_negative(s.lights[i].intensity, field + ".intensity");
  }
}

// JSON Parsing

// Rejects keys of object j outside allowed, naming the first unknown one.
static void check_keys(const nlohmann::json& j, const std::string& where, std::initializer_list<const char*> allowed) {
  for (auto it = j.begin(); it != j.end(); ++it) {
    bool known = false;  // key is in allowed
    for (const char* a : allowed) known = known || it.key() == a;
    if (known) continue;
    std::string list;  // "name, domain, ..."
    for (const char* a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
    fail("unknown key \"" + it.key() + "\" in " + where + " (allowed: " + list + ")");
  }
}

static double number(const nlohmann::json& j, const std::string& field) {
  if (!j.is_number()) fail(field + " must be a number (got " + j.dump() + ")");
  return j.get<double>();
}

// An array of at most max_points entries, checked before anything is allocated.
static const nlohmann::json& point_list(const nlohmann::json& j, const char* list, size_t max_points = kMaxTfPoints) {
  if (!j.is_array()) fail(std::string(list) + " must be an array of points");
  if (j.size() > max_points)
    fail(std::string(list) + " has " + std::to_string(j.size()) + " points; at most " + std::to_string(max_points) +
         " are allowed");
  return j;
}

// [value, alpha] or {"value": .., "alpha": ..}
static OpacityPoint opacity_point(const nlohmann::json& j, const std::string& where) {
  if (j.is_array() && j.size() == 2) return {number(j[0], where + ".value"), number(j[1], where + ".alpha")};
  if (j.is_object()) {
    check_keys(j, where, {"value", "alpha"});
    if (!j.contains("value") || !j.contains("alpha")) fail(where + " needs both \"value\" and \"alpha\"");
    return {number(j["value"], where + ".value"), number(j["alpha"], where + ".alpha")};
  }
  fail(where + " must be [value, alpha] or {\"value\": .., \"alpha\": ..} (got " + j.dump() + ")");
}

// [g, factor]
static GradientOpacityPoint gradient_point(const nlohmann::json& j, const std::string& where) {
  if (j.is_array() && j.size() == 2) return {number(j[0], where + ".value"), number(j[1], where + ".factor")};
  fail(where + " must be [g, factor] (got " + j.dump() + ")");
}

// [value, grey], [value, r, g, b], {"value": .., "grey": ..} or {"value": .., "rgb": [r, g, b]}
static ColorPoint color_point(const nlohmann::json& j, const std::string& where) {
  if (j.is_array() && j.size() == 2) {
    double grey = number(j[1], where + ".grey");  // r = g = b
    return {number(j[0], where + ".value"), Vec3{grey, grey, grey}};
  }
  if (j.is_array() && j.size() == 4)
    return {number(j[0], where + ".value"), Vec3{number(j[1], where + ".r"), number(j[2], where + ".g"),
                                                 number(j[3], where + ".b")}};
  if (j.is_object()) {
    check_keys(j, where, {"value", "grey", "rgb"});
    if (!j.contains("value") || j.contains("grey") == j.contains("rgb"))
      fail(where + " needs \"value\" and exactly one of \"grey\" or \"rgb\"");
    double value = number(j["value"], where + ".value");
    if (j.contains("grey")) {
      double grey = number(j["grey"], where + ".grey");
      return {value, Vec3{grey, grey, grey}};
    }
    const nlohmann::json& rgb = j["rgb"];
    if (!rgb.is_array() || rgb.size() != 3) fail(where + ".rgb must be [r, g, b]");
    return {value, Vec3{number(rgb[0], where + ".r"), number(rgb[1], where + ".g"), number(rgb[2], where + ".b")}};
  }
  fail(where + " must be [value, grey], [value, r, g, b], {\"value\": .., \"grey\": ..} or "
               "{\"value\": .., \"rgb\": [r, g, b]} (got " + j.dump() + ")");
}

static Light light_from_json(const nlohmann::json& j, const std::string& where) {
  if (!j.is_object()) fail(where + " must be an object {\"direction\": [x, y, z], \"intensity\": ..}");
  check_keys(j, where, {"direction", "intensity"});
  Light light;
  if (j.contains("direction")) {
    const nlohmann::json& d = j["direction"];
    if (!d.is_array() || d.size() != 3) fail(where + ".direction must be [x, y, z]");
    for (int a = 0; a < 3; ++a) light.direction[a] = number(d[a], where + ".direction");
  }
  if (j.contains("intensity")) light.intensity = number(j["intensity"], where + ".intensity");
  return light;
}

// Overwrites the fields of s that j names; the others keep their defaults.
static void read_shading(const nlohmann::json& j, Shading& s) {
  if (!j.is_object()) fail("shading must be an object");
  check_keys(j, "shading", {"enabled", "ambient", "diffuse", "specular", "shininess", "lights"});
  if (j.contains("enabled")) {
    if (!j["enabled"].is_boolean()) fail("shading.enabled must be true or false (got " + j["enabled"].dump() + ")");
    s.enabled = j["enabled"].get<bool>();
  }
  if (j.contains("ambient")) s.ambient = number(j["ambient"], "shading.ambient");
  if (j.contains("diffuse")) s.diffuse = number(j["diffuse"], "shading.diffuse");
  if (j.contains("specular")) s.specular = number(j["specular"], "shading.specular");
  if (j.contains("shininess")) s.shininess = number(j["shininess"], "shading.shininess");
  if (j.contains("lights")) {
    const nlohmann::json& lights = j["lights"];
    if (!lights.is_array()) fail("shading.lights must be an array of lights");
    if (lights.size() > kMaxTfLights)
      fail("shading.lights has " + std::to_string(lights.size()) + " lights; at most " +
           std::to_string(kMaxTfLights) + " are allowed");
    s.lights.clear();
    for (size_t i = 0; i < lights.size(); ++i)
      s.lights.push_back(light_from_json(lights[i], "shading.lights[" + std::to_string(i) + "]"));
  }
}

TransferFunction transfer_function_from_json(const nlohmann::json& j) {
  if (!j.is_object()) fail("must be a JSON object (got " + std::string(j.type_name()) + ")");
  check_keys(j, "transfer function", {"name", "domain", "opacity", "color", "gradient_opacity", "shading"});
  TransferFunction tf;
  tf.name = "custom";
  if (j.contains("name")) {
    if (!j["name"].is_string()) fail("name must be a string");
    tf.name = j["name"].get<std::string>();
  }
  if (j.contains("domain")) {
    const nlohmann::json& d = j["domain"];
    const auto& names = tf_domain_names();
    const auto it = d.is_string() ? std::find(names.begin(), names.end(), d.get<std::string>()) : names.end();
    if (it == names.end()) fail("domain must be \"" + names[0] + "\" or \"" + names[1] + "\" (got " + d.dump() + ")");
    tf.domain = static_cast<TfDomain>(it - names.begin());
  }
  if (j.contains("opacity")) {
    const nlohmann::json& list = point_list(j["opacity"], "opacity");
    for (size_t i = 0; i < list.size(); ++i)
      tf.opacity.push_back(opacity_point(list[i], "opacity[" + std::to_string(i) + "]"));
  }
  if (j.contains("color")) {
    const nlohmann::json& list = point_list(j["color"], "color");
    for (size_t i = 0; i < list.size(); ++i)
      tf.color.push_back(color_point(list[i], "color[" + std::to_string(i) + "]"));
  }
  if (j.contains("gradient_opacity")) {
    const nlohmann::json& list = point_list(j["gradient_opacity"], "gradient_opacity", kMaxGradientPoints);
    for (size_t i = 0; i < list.size(); ++i)
      tf.gradient_opacity.push_back(gradient_point(list[i], "gradient_opacity[" + std::to_string(i) + "]"));
  }
  if (j.contains("shading")) read_shading(j["shading"], tf.shading);
  validate_transfer_function(tf);
  // Light directions are stored unit length (left alone when already unit, so a round trip is exact).
  for (Light& light : tf.shading.lights)
    if (std::fabs(length(light.direction) - 1) > 1e-12) light.direction = normalize(light.direction);
  return tf;
}

// JSON Writing

nlohmann::json transfer_function_to_json(const TransferFunction& tf) {
  nlohmann::json opacity = nlohmann::json::array();
  for (const OpacityPoint& p : tf.opacity) opacity.push_back({p.value, p.alpha});
  nlohmann::json color = nlohmann::json::array();
  for (const ColorPoint& p : tf.color) {
    bool grey = p.rgb.x == p.rgb.y && p.rgb.y == p.rgb.z;  // write the short [value, grey] form
    color.push_back(grey ? nlohmann::json{p.value, p.rgb.x} : nlohmann::json{p.value, p.rgb.x, p.rgb.y, p.rgb.z});
  }
  nlohmann::json lights = nlohmann::json::array();
  for (const Light& l : tf.shading.lights)
    lights.push_back({{"direction", {l.direction.x, l.direction.y, l.direction.z}}, {"intensity", l.intensity}});
  const Shading& s = tf.shading;
  nlohmann::json out = {{"name", tf.name},
          {"domain", tf_domain_name(tf.domain)},
          {"opacity", opacity},
          {"color", color},
          {"shading",
           {{"enabled", s.enabled},
            {"ambient", s.ambient},
            {"diffuse", s.diffuse},
            {"specular", s.specular},
            {"shininess", s.shininess},
            {"lights", lights}}}};
  if (!tf.gradient_opacity.empty()) {  // absent without gradient opacity, so older forms round-trip unchanged
    nlohmann::json g = nlohmann::json::array();
    for (const GradientOpacityPoint& p : tf.gradient_opacity) g.push_back({p.value, p.factor});
    out["gradient_opacity"] = g;
  }
  return out;
}

// Presets
//
// All presets use the normalized domain: 0 and 1 are the data set's
// value_range [min, max]. Thresholds were read off histograms of the data in
// ../shared/data (in fractions of that range); see docs/transfer_functions.md.

static const Vec3 kKeyLight{-0.36, 0.48, 0.8};  // unit vector: upper left, in front of the viewer

// Shading for the presets meant to look like surfaces.
static Shading surface_shading(double specular, double shininess) {
  Shading s;
  s.enabled = true;
  s.ambient = 0.2;
  s.diffuse = 0.7;
  s.specular = specular;
  s.shininess = shininess;
  s.lights = {Light{kKeyLight, 1.0}};
  return s;
}

static Shading no_shading() {
  Shading s;
  s.enabled = false;
  return s;
}

static TransferFunction make(const char* name, std::vector<OpacityPoint> opacity, std::vector<ColorPoint> color,
                             Shading shading) {
  TransferFunction tf;
  tf.name = name;
  tf.domain = TfDomain::normalized;
  tf.opacity = std::move(opacity);
  tf.color = std::move(color);
  tf.shading = std::move(shading);
  return tf;
}

static Vec3 grey(double g) { return Vec3{g, g, g}; }

// cthead: soft tissue peaks at 0.32-0.34 (13.5% of voxels, tail to ~0.38), cortical bone peaks at ~0.63 (0.58-0.70).
static TransferFunction ct_bone() {
  return make("ct-bone", {{0.40, 0.0}, {0.50, 0.6}, {0.62, 1.0}},
              {{0.40, {0.80, 0.70, 0.55}}, {0.62, {1.00, 0.97, 0.88}}},  // dark to light ivory
              surface_shading(0.3, 20));
}

// cthead: air is below 0.06, soft tissue peaks at 0.33; semi-transparent tissue with a faint skull.
static TransferFunction ct_soft_tissue() {
  return make("ct-soft-tissue", {{0.22, 0.0}, {0.31, 0.008}, {0.36, 0.008}, {0.42, 0.0}, {0.55, 0.04}},
              {{0.22, {0.70, 0.25, 0.20}}, {0.33, {0.90, 0.55, 0.45}}, {0.55, {1.00, 0.90, 0.80}}},  // red, skin, bone
              no_shading());
}

// cthead: the air-to-tissue edge spans 0.06..0.32; 87% of voxels at 0.20-0.28 lie within 3 voxels of tissue.
static TransferFunction ct_skin() {
  return make("ct-skin", {{0.15, 0.0}, {0.28, 1.0}},
              {{0.15, {0.80, 0.55, 0.45}}, {0.28, {0.93, 0.74, 0.62}}},  // skin tone
              surface_shading(0.1, 10));
}

// mrbrain: background (~1028) is below 0.04 (78% of voxels); tissue peaks at ~0.21 and ~0.31, fat above 0.42.
static TransferFunction mr_brain() {
  return make("mr-brain", {{0.06, 0.0}, {0.20, 0.01}, {0.32, 0.03}, {0.42, 0.03}, {0.55, 0.005}},
              {{0.06, grey(0.15)}, {0.40, grey(1.0)}}, no_shading());
}

// engine: air is below 0.06 (83% of voxels), the block peaks at 0.52-0.60, denser inserts at 0.76-1.0.
static TransferFunction engine() {
  return make("engine", {{0.30, 0.0}, {0.45, 0.5}, {0.65, 0.5}, {0.80, 1.0}},
              {{0.30, {0.45, 0.52, 0.65}}, {0.56, {0.62, 0.70, 0.82}}, {0.80, {0.90, 0.88, 0.85}}},  // blue-grey, steel
              surface_shading(0.5, 40));
}

// aneurism: 99% of voxels are 0; vessel cores saturate at 1.0; voxels above 0.2 border a core (neighbour max >= 0.87).
static TransferFunction aneurism_vessels() {
  return make("aneurism-vessels", {{0.15, 0.0}, {0.40, 1.0}},
              {{0.15, {0.70, 0.15, 0.12}}, {0.60, {0.95, 0.35, 0.28}}, {1.00, {1.00, 0.75, 0.65}}},  // vessel red
              surface_shading(0.4, 30));
}

// Any data set: opacity grows with the value up to 0.02 per voxel, an X-ray-like grey image.
static TransferFunction linear_grey() {
  return make("linear-grey", {{0.0, 0.0}, {1.0, 0.02}}, {{0.0, grey(0.0)}, {1.0, grey(1.0)}}, no_shading());
}

struct PresetEntry {
  const char* name;                // name on the command line and the wire
  TransferFunction (*build)();     // makes the preset
};

static const PresetEntry kPresets[] = {
    {"ct-bone", ct_bone},          {"ct-soft-tissue", ct_soft_tissue}, {"ct-skin", ct_skin},
    {"mr-brain", mr_brain},        {"engine", engine},                 {"aneurism-vessels", aneurism_vessels},
    {"linear-grey", linear_grey},
};

std::vector<std::string> preset_names() {
  std::vector<std::string> names;
  for (const PresetEntry& p : kPresets) names.push_back(p.name);
  return names;
}

static std::string preset_list() {
  std::string list;  // "ct-bone, ct-soft-tissue, ..."
  for (const PresetEntry& p : kPresets) list += (list.empty() ? "" : ", ") + std::string(p.name);
  return list;
}

TransferFunction preset(const std::string& name) {
  for (const PresetEntry& p : kPresets)
    if (name == p.name) return p.build();
  throw TransferFunctionError("unknown transfer function preset \"" + name + "\" (valid presets: " + preset_list() +
                              ")");
}

TransferFunction load_transfer_function(const std::string& preset_or_path) {
  for (const PresetEntry& p : kPresets)
    if (preset_or_path == p.name) return p.build();
  std::ifstream file(preset_or_path);
  if (!file)
    throw TransferFunctionError("transfer function \"" + preset_or_path + "\" is neither a preset (" + preset_list() +
                                ") nor a readable JSON file");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(file);
  } catch (const nlohmann::json::exception& e) {  // syntax errors and numbers out of range
    throw TransferFunctionError(preset_or_path + ": malformed JSON: " + e.what());
  }
  try {
    return transfer_function_from_json(j);
  } catch (const TransferFunctionError& e) {
    throw TransferFunctionError(preset_or_path + ": " + e.what());
  }
}

}  // namespace sw
