// transfer_function.h: piecewise-linear opacity and colour over the scalar range, plus shading.
//
// Opacity is "per reference length": the opacity a sample of thickness one
// smallest-voxel-spacing gets; the renderer corrects it for the real sample
// spacing (see classification.h).
#pragma once

#include <array>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "geom/vec.h"

namespace sw {

struct TransferFunctionError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct OpacityPoint {
  double value;  // scalar (normalized to [0,1] of the value range, or absolute; see TransferFunction::domain)
  double alpha;  // opacity per reference length, [0, 1]
};

// Gradient opacity (Slicer's and VTK's): a factor on the scalar opacity by gradient magnitude.
struct GradientOpacityPoint {
  double value;     // gradient magnitude normalized to the data set's largest, [0, 1]
  double factor;    // multiplies the scalar opacity, [0, 1]
};

struct ColorPoint {
  double value;  // scalar, same domain as the opacity points
  Vec3 rgb;      // colour, each channel in [0, 1]
};

// Directional light fixed in eye space (it turns with the camera, as in VolPack).
struct Light {
  Vec3 direction{0, 0, 1};  // towards the light, eye space (+z = towards the viewer)
  double intensity = 1;     // scale of the diffuse and specular terms
};

struct Shading {
  bool enabled = false;        // gradient shading on or off
  double ambient = 0.25;       // k_a
  double diffuse = 0.75;       // k_d
  double specular = 0.2;       // k_s
  double shininess = 20;       // Blinn-Phong exponent
  std::vector<Light> lights = std::vector<Light>(1);  // one default light ({Light{}}: GCC 12 false warning)
};

enum class TfDomain { normalized, absolute };
// The domain registry: the wire names in enum order (the schema's enum "transfer_function.domain").
const std::vector<std::string>& tf_domain_names();
inline const char* tf_domain_name(TfDomain d) { return tf_domain_names().at(static_cast<size_t>(d)).c_str(); }

// TransferFunction Definition
struct TransferFunction {
  std::string name;                          // preset name or "custom"
  TfDomain domain = TfDomain::normalized;    // how point values are read
  std::vector<OpacityPoint> opacity;         // sorted by value; constant beyond the ends
  std::vector<ColorPoint> color;             // sorted by value; empty means white
  std::vector<GradientOpacityPoint> gradient_opacity;  // sorted by gradient; empty means factor 1
  Shading shading;                           // lighting model

  // True when every colour point is grey (r = g = b): the renderer then
  // composites one colour channel instead of three.
  bool is_grey() const;
  // Piecewise-linear lookups at a value in the TF's domain.
  double opacity_at(double value) const;
  Vec3 color_at(double value) const;
  // Factor at a normalized gradient magnitude (1 without gradient opacity).
  double gradient_factor_at(double gradient) const;
};

// JSON form (also the wire form, see proto/schema):
// {"name": "...", "domain": "normalized"|"absolute",
//  "opacity": [[value, alpha], ...], "color": [[value, r, g, b], ...] (or [value, grey]),
//  "gradient_opacity": [[g, factor], ...] (g normalized to the largest gradient magnitude, both in [0, 1]),
//  "shading": {"enabled": true, "ambient": .., "diffuse": .., "specular": .., "shininess": ..,
//              "lights": [{"direction": [x,y,z], "intensity": 1}]}}
// Throws TransferFunctionError naming the field and its limit.
TransferFunction transfer_function_from_json(const nlohmann::json& j);
nlohmann::json transfer_function_to_json(const TransferFunction& tf);
// The range checks of transfer_function_from_json, for a TransferFunction built
// in code: finite values, sorted points, limits. Throws TransferFunctionError.
void validate_transfer_function(const TransferFunction& tf);
constexpr size_t kMaxTfPoints = 1024;  // most opacity (and, separately, colour) points accepted
constexpr size_t kMaxTfLights = 8;     // most lights accepted (VolPack allows 6)
constexpr size_t kMaxGradientPoints = 8;  // most gradient_opacity points (each, and a step below it, gets a
                                          // gradient bin of its own: classification.h kMaxGradientBins)

// Named presets: ct-bone, ct-soft-tissue, mr-brain, engine, linear-grey, ...
std::vector<std::string> preset_names();
TransferFunction preset(const std::string& name);  // throws TransferFunctionError for unknown names
// A preset name or a path to a JSON file.
TransferFunction load_transfer_function(const std::string& preset_or_path);

}  // namespace sw
