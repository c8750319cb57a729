// transfer_function_test.cpp: lookups, grey detection, the JSON form and its errors, presets.
#include "transfer/transfer_function.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>

using nlohmann::json;

namespace sw {
namespace {

TransferFunction two_point_tf() {
  TransferFunction tf;
  tf.opacity = {{0.2, 0.0}, {0.6, 0.8}};
  tf.color = {{0.2, {1, 0, 0}}, {0.6, {0, 0, 1}}};
  return tf;
}

// Expects f to throw TransferFunctionError whose message contains every one of parts.
template <typename F>
void expect_error(F f, std::initializer_list<const char*> parts) {
  try {
    f();
    ADD_FAILURE() << "no TransferFunctionError thrown; expected one naming " << *parts.begin();
  } catch (const TransferFunctionError& e) {
    std::string what = e.what();
    for (const char* part : parts) EXPECT_NE(what.find(part), std::string::npos) << "\"" << part << "\" not in: " << what;
  }
}

void expect_json_error(const json& j, std::initializer_list<const char*> parts) {
  expect_error([&] { transfer_function_from_json(j); }, parts);
}

// Lookups

TEST(TransferFunction, OpacityAtAndBetweenPoints) {
  TransferFunction tf = two_point_tf();
  EXPECT_DOUBLE_EQ(tf.opacity_at(0.2), 0.0);
  EXPECT_DOUBLE_EQ(tf.opacity_at(0.6), 0.8);
  EXPECT_DOUBLE_EQ(tf.opacity_at(0.4), 0.4);
  EXPECT_DOUBLE_EQ(tf.opacity_at(0.3), 0.2);
}

TEST(TransferFunction, ConstantBeyondTheEnds) {
  TransferFunction tf = two_point_tf();
  EXPECT_DOUBLE_EQ(tf.opacity_at(-5), 0.0);
  EXPECT_DOUBLE_EQ(tf.opacity_at(0.0), 0.0);
  EXPECT_DOUBLE_EQ(tf.opacity_at(1.0), 0.8);
  EXPECT_DOUBLE_EQ(tf.opacity_at(1e9), 0.8);
  Vec3 below = tf.color_at(-1), above = tf.color_at(2);
  EXPECT_EQ(below.x, 1);
  EXPECT_EQ(below.z, 0);
  EXPECT_EQ(above.x, 0);
  EXPECT_EQ(above.z, 1);
}

TEST(TransferFunction, ColorBetweenPoints) {
  TransferFunction tf = two_point_tf();
  Vec3 mid = tf.color_at(0.4);
  EXPECT_DOUBLE_EQ(mid.x, 0.5);
  EXPECT_DOUBLE_EQ(mid.y, 0.0);
  EXPECT_DOUBLE_EQ(mid.z, 0.5);
  Vec3 quarter = tf.color_at(0.3);
  EXPECT_DOUBLE_EQ(quarter.x, 0.75);
  EXPECT_DOUBLE_EQ(quarter.z, 0.25);
}

TEST(TransferFunction, ThreeSegmentsAndStep) {
  TransferFunction tf;
  tf.opacity = {{0.0, 0.0}, {0.5, 0.2}, {0.5, 0.6}, {1.0, 1.0}};  // step at 0.5
  EXPECT_DOUBLE_EQ(tf.opacity_at(0.25), 0.1);
  EXPECT_DOUBLE_EQ(tf.opacity_at(0.5), 0.6);  // right-hand value at the step
  EXPECT_DOUBLE_EQ(tf.opacity_at(0.75), 0.8);
  EXPECT_NEAR(tf.opacity_at(0.5 - 1e-12), 0.2, 1e-9);
}

TEST(TransferFunction, EmptyListsMeanTransparentAndWhite) {
  TransferFunction tf;
  EXPECT_EQ(tf.opacity_at(0.5), 0.0);
  Vec3 c = tf.color_at(0.5);
  EXPECT_EQ(c.x, 1);
  EXPECT_EQ(c.y, 1);
  EXPECT_EQ(c.z, 1);
  EXPECT_TRUE(tf.is_grey());
}

TEST(TransferFunction, SinglePointIsConstant) {
  TransferFunction tf;
  tf.opacity = {{0.3, 0.4}};
  EXPECT_EQ(tf.opacity_at(0.0), 0.4);
  EXPECT_EQ(tf.opacity_at(0.3), 0.4);
  EXPECT_EQ(tf.opacity_at(1.0), 0.4);
  EXPECT_EQ(tf.opacity_at(std::nan("")), 0.0);
}

TEST(TransferFunction, GreyDetection) {
  TransferFunction tf;
  tf.color = {{0, {0.2, 0.2, 0.2}}, {1, {0.9, 0.9, 0.9}}};
  EXPECT_TRUE(tf.is_grey());
  tf.color.push_back({1, {0.9, 0.9, 0.91}});
  EXPECT_FALSE(tf.is_grey());
  EXPECT_TRUE(preset("linear-grey").is_grey());
  EXPECT_TRUE(preset("mr-brain").is_grey());
  EXPECT_FALSE(preset("ct-bone").is_grey());
}

// JSON form

TEST(TransferFunctionJson, ParsesTheDocumentedForms) {
  json j = json::parse(R"({
    "name": "mine", "domain": "absolute",
    "opacity": [[100, 0], {"value": 200, "alpha": 0.5}],
    "color": [[100, 0.5], [150, 1, 0, 0], {"value": 200, "grey": 0.25}, {"value": 250, "rgb": [0, 1, 0]}],
    "shading": {"enabled": true, "ambient": 0.1, "diffuse": 0.6, "specular": 0.3, "shininess": 8,
                "lights": [{"direction": [0, 0, 2], "intensity": 0.5}]}})");
  TransferFunction tf = transfer_function_from_json(j);
  EXPECT_EQ(tf.name, "mine");
  EXPECT_EQ(tf.domain, TfDomain::absolute);
  ASSERT_EQ(tf.opacity.size(), 2u);
  EXPECT_EQ(tf.opacity[1].value, 200);
  EXPECT_EQ(tf.opacity[1].alpha, 0.5);
  ASSERT_EQ(tf.color.size(), 4u);
  EXPECT_EQ(tf.color[0].rgb.y, 0.5);
  EXPECT_EQ(tf.color[1].rgb.x, 1);
  EXPECT_EQ(tf.color[2].rgb.z, 0.25);
  EXPECT_EQ(tf.color[3].rgb.y, 1);
  EXPECT_TRUE(tf.shading.enabled);
  EXPECT_EQ(tf.shading.shininess, 8);
  ASSERT_EQ(tf.shading.lights.size(), 1u);
  EXPECT_EQ(tf.shading.lights[0].direction.z, 1);  // stored unit length
  EXPECT_EQ(tf.shading.lights[0].intensity, 0.5);
  EXPECT_DOUBLE_EQ(tf.opacity_at(150), 0.25);
}

TEST(TransferFunctionJson, DefaultsWhenKeysAreMissing) {
  TransferFunction tf = transfer_function_from_json(json::object());
  EXPECT_EQ(tf.name, "custom");
  EXPECT_EQ(tf.domain, TfDomain::normalized);
  EXPECT_TRUE(tf.opacity.empty());
  EXPECT_TRUE(tf.color.empty());
  EXPECT_FALSE(tf.shading.enabled);
  EXPECT_EQ(tf.shading.lights.size(), 1u);
}

TEST(TransferFunctionJson, RoundTripOfEveryPreset) {
  for (const std::string& name : preset_names()) {
    SCOPED_TRACE(name);
    TransferFunction p = preset(name);
    EXPECT_EQ(p.name, name);
    EXPECT_NO_THROW(validate_transfer_function(p));
    json j = transfer_function_to_json(p);
    TransferFunction back = transfer_function_from_json(json::parse(j.dump()));  // through text, as on the wire
    EXPECT_EQ(transfer_function_to_json(back), j);
    ASSERT_EQ(back.opacity.size(), p.opacity.size());
    ASSERT_EQ(back.color.size(), p.color.size());
    for (size_t i = 0; i < p.opacity.size(); ++i) {
      EXPECT_EQ(back.opacity[i].value, p.opacity[i].value);
      EXPECT_EQ(back.opacity[i].alpha, p.opacity[i].alpha);
    }
    for (size_t i = 0; i < p.color.size(); ++i)
      for (int c = 0; c < 3; ++c) EXPECT_EQ(back.color[i].rgb[c], p.color[i].rgb[c]);
    EXPECT_EQ(back.shading.enabled, p.shading.enabled);
    EXPECT_EQ(back.shading.specular, p.shading.specular);
    ASSERT_EQ(back.shading.lights.size(), p.shading.lights.size());
    for (size_t i = 0; i < p.shading.lights.size(); ++i)
      for (int a = 0; a < 3; ++a) EXPECT_EQ(back.shading.lights[i].direction[a], p.shading.lights[i].direction[a]);
    EXPECT_EQ(back.is_grey(), p.is_grey());
  }
}

TEST(TransferFunctionJson, PresetsHaveTheIntendedShading) {
  for (const char* name : {"ct-bone", "engine", "ct-skin", "aneurism-vessels"}) {
    TransferFunction p = preset(name);
    EXPECT_TRUE(p.shading.enabled) << name;
    ASSERT_FALSE(p.shading.lights.empty()) << name;
    EXPECT_NEAR(length(p.shading.lights[0].direction), 1.0, 1e-12) << name;
  }
  for (const char* name : {"linear-grey", "ct-soft-tissue", "mr-brain"}) EXPECT_FALSE(preset(name).shading.enabled) << name;
  for (const std::string& name : preset_names()) EXPECT_EQ(preset(name).domain, TfDomain::normalized) << name;
}

// Errors: each names the field and the limit.

TEST(TransferFunctionErrors, AlphaOutOfRange) {
  expect_json_error({{"opacity", {{0.1, 0.0}, {0.5, 1.5}}}}, {"opacity[1].alpha", "[0, 1]"});
  expect_json_error({{"opacity", {{0.1, -0.1}}}}, {"opacity[0].alpha", "[0, 1]"});
  TransferFunction tf;
  tf.opacity = {{0.5, std::numeric_limits<double>::infinity()}};
  expect_error([&] { validate_transfer_function(tf); }, {"opacity[0].alpha"});
  tf.opacity = {{0.5, std::nan("")}};
  expect_error([&] { validate_transfer_function(tf); }, {"opacity[0].alpha"});
}

TEST(TransferFunctionErrors, ColorOutOfRange) {
  expect_json_error({{"color", {{0.1, 1, 2, 0}}}}, {"color[0].g", "[0, 1]"});
  expect_json_error({{"color", {{0.1, 0}, {0.2, -1}}}}, {"color[1]", "[0, 1]"});
  expect_json_error({{"color", {{{"value", 0.1}, {"rgb", {0, 0, 3}}}}}}, {"color[0].b", "[0, 1]"});
}

TEST(TransferFunctionErrors, ValuesNotSortedOrNotFinite) {
  expect_json_error({{"opacity", {{0.1, 0}, {0.2, 0}, {0.4, 0}, {0.3, 1}}}},
                    {"opacity[3].value must be >= opacity[2].value"});
  expect_json_error({{"color", {{0.5, 1}, {0.4, 1}}}}, {"color[1].value must be >= color[0].value"});
  TransferFunction tf;
  tf.domain = TfDomain::absolute;
  tf.opacity = {{std::nan(""), 0.5}};
  expect_error([&] { validate_transfer_function(tf); }, {"opacity[0].value", "finite"});
  expect_json_error({{"opacity", {{std::numeric_limits<double>::infinity(), 0}}}}, {"opacity[0].value", "finite"});
}

TEST(TransferFunctionErrors, NormalizedDomainLimits) {
  expect_json_error({{"opacity", {{0.5, 0}, {1.2, 1}}}}, {"opacity[1].value", "[0, 1]", "normalized"});
  expect_json_error({{"color", {{-0.1, 1}}}}, {"color[0].value", "[0, 1]", "normalized"});
  // The same values are fine in the absolute domain.
  EXPECT_NO_THROW(transfer_function_from_json({{"domain", "absolute"}, {"opacity", {{-100, 0}, {3000, 1}}}}));
}

TEST(TransferFunctionErrors, ShadingNumbers) {
  expect_json_error({{"shading", {{"ambient", -0.1}}}}, {"shading.ambient", ">= 0"});
  expect_json_error({{"shading", {{"diffuse", -1}}}}, {"shading.diffuse", ">= 0"});
  expect_json_error({{"shading", {{"specular", -1}}}}, {"shading.specular", ">= 0"});
  expect_json_error({{"shading", {{"shininess", -2}}}}, {"shading.shininess", ">= 0"});
  expect_json_error({{"shading", {{"enabled", 1}}}}, {"shading.enabled", "true or false"});
  expect_json_error({{"shading", {{"ambient", "high"}}}}, {"shading.ambient", "number"});
  expect_json_error({{"shading", {{"lights", {{{"direction", {0, 0, 1}}, {"intensity", -1}}}}}}},
                    {"shading.lights[0].intensity", ">= 0"});
  TransferFunction tf;
  tf.shading.specular = std::numeric_limits<double>::infinity();
  expect_error([&] { validate_transfer_function(tf); }, {"shading.specular", "finite"});
}

TEST(TransferFunctionErrors, ZeroLightDirection) {
  expect_json_error({{"shading", {{"lights", {{{"direction", {1, 0, 0}}}, {{"direction", {0, 0, 0}}}}}}}},
                    {"shading.lights[1].direction", "zero"});
}

TEST(TransferFunctionErrors, TooManyPoints) {
  json many = json::array();
  for (int i = 0; i <= 1024; ++i) many.push_back({i / 1024.0, 0.5});  // 1025 points
  expect_json_error({{"opacity", many}}, {"opacity", "1025", "1024"});
  expect_json_error({{"color", many}}, {"color", "1025", "1024"});
  many.erase(many.size() - 1);
  EXPECT_NO_THROW(transfer_function_from_json({{"opacity", many}}));
  json lights = json::array();
  for (size_t i = 0; i <= kMaxTfLights; ++i) lights.push_back({{"direction", {0, 0, 1}}});
  expect_json_error({{"shading", {{"lights", lights}}}}, {"shading.lights", "at most 8"});
}

TEST(TransferFunctionErrors, UnknownKeysAreNamed) {
  expect_json_error({{"opacity", json::array()}, {"opactiy", json::array()}}, {"\"opactiy\"", "opacity"});
  expect_json_error({{"shading", {{"shinyness", 3}}}}, {"\"shinyness\"", "shading", "shininess"});
  expect_json_error({{"opacity", {{{"value", 0.1}, {"opacity", 0.2}}}}}, {"\"opacity\"", "opacity[0]", "alpha"});
  expect_json_error({{"color", {{{"value", 0.1}, {"gray", 0.2}}}}}, {"\"gray\"", "color[0]"});
  expect_json_error({{"shading", {{"lights", {{{"dir", {0, 0, 1}}}}}}}}, {"\"dir\"", "shading.lights[0]"});
}

TEST(TransferFunctionErrors, UnknownDomain) {
  expect_json_error({{"domain", "logarithmic"}}, {"domain", "logarithmic", "normalized", "absolute"});
}

TEST(TransferFunctionErrors, MalformedPoints) {
  expect_json_error({{"opacity", {{0.1, 0.2, 0.3}}}}, {"opacity[0]", "[value, alpha]"});
  expect_json_error({{"opacity", {{0.1, "a"}}}}, {"opacity[0].alpha", "number"});
  expect_json_error({{"opacity", {{{"value", 0.1}}}}}, {"opacity[0]", "alpha"});
  expect_json_error({{"color", {{0.1, 0.2, 0.3}}}}, {"color[0]", "[value, r, g, b]"});
  expect_json_error({{"opacity", 3}}, {"opacity", "array"});
  expect_json_error(json::array(), {"object"});
}

// Presets and loading

TEST(TransferFunctionJson, GradientOpacityParsesInterpolatesAndRoundTrips) {
  TransferFunction tf = transfer_function_from_json(
      nlohmann::json::parse(R"({"opacity": [[0, 1]], "gradient_opacity": [[0, 0], [0.25, 0], [0.75, 1]]})"));
  ASSERT_EQ(tf.gradient_opacity.size(), 3u);
  EXPECT_DOUBLE_EQ(tf.gradient_factor_at(0.1), 0.0);
  EXPECT_DOUBLE_EQ(tf.gradient_factor_at(0.5), 0.5);
  EXPECT_DOUBLE_EQ(tf.gradient_factor_at(1.0), 1.0);
  const TransferFunction back = transfer_function_from_json(transfer_function_to_json(tf));
  EXPECT_EQ(transfer_function_to_json(back), transfer_function_to_json(tf));
  // Without it the JSON form has no such key (older forms round-trip unchanged) and the factor is 1.
  EXPECT_FALSE(transfer_function_to_json(preset("ct-bone")).contains("gradient_opacity"));
  EXPECT_DOUBLE_EQ(preset("ct-bone").gradient_factor_at(0.3), 1.0);
}

TEST(TransferFunctionErrors, GradientOpacityLimits) {
  auto parse = [](const char* text) { return transfer_function_from_json(nlohmann::json::parse(text)); };
  expect_error([&] { parse(R"({"gradient_opacity": [[0, 0], [1.5, 1]]})"); }, {"gradient_opacity[1].value", "[0, 1]"});
  expect_error([&] { parse(R"({"gradient_opacity": [[0, 2]]})"); }, {"gradient_opacity[0].factor", "[0, 1]"});
  expect_error([&] { parse(R"({"gradient_opacity": [[0.5, 0], [0.2, 1]]})"); }, {"gradient_opacity[1].value", "sorted"});
  expect_error([&] { parse(R"({"gradient_opacity": [[0, 0, 1]]})"); }, {"gradient_opacity[0]", "[g, factor]"});
  expect_error([&] { parse(R"({"gradient_opacity": [[0,0],[0.1,0],[0.2,0],[0.3,0],[0.4,0],[0.5,0],[0.6,0],[0.7,0],[0.8,0]]})"); },
               {"gradient_opacity has 9 points", "at most 8"});
}

TEST(TransferFunctionPresets, ListsTheRequiredNames) {
  std::vector<std::string> names = preset_names();
  for (const char* name : {"ct-bone", "ct-soft-tissue", "mr-brain", "engine", "linear-grey", "ct-skin", "aneurism-vessels"})
    EXPECT_NE(std::find(names.begin(), names.end(), name), names.end()) << name;
}

TEST(TransferFunctionPresets, UnknownPresetListsValidNames) {
  std::vector<std::string> names = preset_names();
  try {
    preset("ct-bones");
    ADD_FAILURE() << "no error for an unknown preset";
  } catch (const TransferFunctionError& e) {
    std::string what = e.what();
    EXPECT_NE(what.find("ct-bones"), std::string::npos) << what;
    for (const std::string& name : names) EXPECT_NE(what.find(name), std::string::npos) << name << " not in: " << what;
  }
}

TEST(TransferFunctionPresets, ThresholdsSitOnTheDataFeatures) {
  // Opacity is zero over the background and soft tissue, rises to the feature.
  TransferFunction bone = preset("ct-bone");
  EXPECT_EQ(bone.opacity_at(0.33), 0.0);   // cthead soft-tissue peak
  EXPECT_GT(bone.opacity_at(0.63), 0.9);   // cthead cortical-bone peak
  TransferFunction skin = preset("ct-skin");
  EXPECT_EQ(skin.opacity_at(0.05), 0.0);   // air noise
  EXPECT_GT(skin.opacity_at(0.33), 0.9);   // soft tissue
  TransferFunction brain = preset("mr-brain");
  EXPECT_EQ(brain.opacity_at(0.0005), 0.0);  // mrbrain background ~1028
  EXPECT_GT(brain.opacity_at(0.31), 0.0);
  TransferFunction eng = preset("engine");
  EXPECT_EQ(eng.opacity_at(0.05), 0.0);
  EXPECT_GT(eng.opacity_at(0.56), 0.3);    // the block
  TransferFunction vessels = preset("aneurism-vessels");
  EXPECT_EQ(vessels.opacity_at(0.0), 0.0);
  EXPECT_EQ(vessels.opacity_at(1.0), 1.0);
  TransferFunction xray = preset("linear-grey");
  EXPECT_EQ(xray.opacity_at(0), 0.0);
  EXPECT_LE(xray.opacity_at(1), 0.05);
  EXPECT_DOUBLE_EQ(xray.opacity_at(0.5), xray.opacity_at(1) / 2);  // linear
}

TEST(TransferFunctionLoad, PresetNameOrFile) {
  EXPECT_EQ(load_transfer_function("engine").name, "engine");
  std::string path = ::testing::TempDir() + "sw_tf_test.json";
  {
    std::ofstream out(path);
    out << R"({"name": "from-file", "opacity": [[0, 0], [1, 0.5]]})";
  }
  TransferFunction tf = load_transfer_function(path);
  EXPECT_EQ(tf.name, "from-file");
  EXPECT_DOUBLE_EQ(tf.opacity_at(0.5), 0.25);
  {
    std::ofstream out(path);
    out << R"({"opacity": [[0, 0], [1, 0.5]],)";
  }
  expect_error([&] { load_transfer_function(path); }, {path.c_str(), "malformed JSON"});
  {
    std::ofstream out(path);
    out << R"({"opacity": [[1e999, 0]]})";  // nlohmann rejects the overflow while parsing
  }
  expect_error([&] { load_transfer_function(path); }, {path.c_str(), "malformed JSON"});
  {
    std::ofstream out(path);
    out << R"({"opacity": [[0, 2]]})";
  }
  expect_error([&] { load_transfer_function(path); }, {path.c_str(), "opacity[0].alpha"});
  std::remove(path.c_str());
  expect_error([&] { load_transfer_function(path); }, {path.c_str(), "neither a preset", "ct-bone"});
}

}  // namespace
}  // namespace sw
