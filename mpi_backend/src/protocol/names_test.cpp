// names_test.cpp: every name registry is its enum in proto/schema/request.json (same names, same order), every
// enum of the schema has its registry, and the protocol's own registries round-trip and list their names when a
// name is unknown (tests/server/test_names.py checks the Python lists against the same enums).
#include "protocol/names.h"

#include <gtest/gtest.h>

#include <functional>
#include <map>

#include "composite/compositor.h"
#include "partition/partition.h"
#include "protocol/request_schema.h"
#include "render/blend.h"
#include "transfer/transfer_function.h"

namespace sw {
namespace {

using nlohmann::json;

// Schema field (its dotted path, as schema_node() takes it) -> the C++ registry of its names.
const std::map<std::string, std::function<std::vector<std::string>()>>& registries() {
  static const std::map<std::string, std::function<std::vector<std::string>()>> r = {
      {"type", request_type_names},
      {"method", partition_method_choices},
      {"compositing", composite_strategy_names},
      {"blend", blend_mode_names},
      {"quality.mode", quality_mode_names},
      {"format", image_format_names},
      {"transfer_function.domain", tf_domain_names},
  };
  return r;
}

// How many "enum" nodes lie under `node`.
int enum_count(const json& node) {
  int n = node.is_object() && node.contains("enum") ? 1 : 0;
  if (node.is_structured())
    for (const json& child : node) n += enum_count(child);
  return n;
}

TEST(Names, EveryRegistryIsItsSchemaEnum) {
  for (const auto& [field, names] : registries())
    EXPECT_EQ(schema_node(field).at("enum").get<std::vector<std::string>>(), names()) << field;
}

TEST(Names, EverySchemaEnumHasARegistry) {
  EXPECT_EQ(enum_count(request_schema()), static_cast<int>(registries().size()))
      << "an enum of proto/schema/request.json has no C++ registry in names_test.cpp";
}

TEST(Names, ProtocolRegistriesRoundTrip) {
  for (size_t n = 0; n < request_type_names().size(); ++n)
    EXPECT_EQ(request_type_name(request_type_from_name(request_type_names()[n])), request_type_names()[n]);
  for (size_t n = 0; n < quality_mode_names().size(); ++n)
    EXPECT_EQ(quality_mode_name(quality_mode_from_name(quality_mode_names()[n])), quality_mode_names()[n]);
  for (size_t n = 0; n < image_format_names().size(); ++n)
    EXPECT_EQ(format_wire_name(image_format_from_name(image_format_names()[n])), image_format_names()[n]);
  EXPECT_EQ(image_format_from_name("raw"), ImageFormat::raw_rgba8);
  EXPECT_EQ(image_format_from_name("float"), ImageFormat::raw_float);
  EXPECT_STREQ(format_wire_name(ImageFormat::tiff_float), "tiff");
  EXPECT_EQ(request_type_from_name("unload"), RequestType::unload);
  EXPECT_EQ(quality_mode_from_name("interactive"), QualityMode::interactive);
}

TEST(Names, UnknownNamesListTheValidOnes) {
  try {
    image_format_from_name("gif");
    FAIL() << "an unknown format must throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_STREQ(e.what(), "unknown format 'gif' (one of: png, jpeg, webp, raw, float)");
  }
  try {
    quality_mode_from_name("fast");
    FAIL() << "an unknown quality mode must throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_STREQ(e.what(), "unknown quality mode 'fast' (one of: still, interactive)");
  }
  EXPECT_THROW(request_type_from_name("tiff"), std::invalid_argument);
  EXPECT_THROW(image_format_from_name("tiff"), std::invalid_argument);  // a file of swrender's, never a reply
  EXPECT_EQ(joined_names({"a", "b", "c"}), "a, b, c");
}

}  // namespace
}  // namespace sw
