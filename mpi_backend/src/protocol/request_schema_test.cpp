// request_schema_test.cpp: the limits the parser reads from the embedded proto/schema/request.json.
#include "protocol/request_schema.h"

#include <gtest/gtest.h>

#include <fstream>

#include "transfer/transfer_function.h"
#include "view/view.h"
#include "test_paths.h"

namespace sw {
namespace {

using nlohmann::json;

TEST(RequestSchema, EmbeddedTextIsTheSchemaFile) {
  // The build embeds the file; a stale embedding would make the pool and the server disagree.
  json file = json::parse(std::ifstream(test::source_dir() + "/proto/schema/request.json"));
  EXPECT_EQ(request_schema(), file);
}

TEST(RequestSchema, RangesComeFromTheNamedField) {
  SchemaRange zoom = schema_range("view.zoom");
  EXPECT_DOUBLE_EQ(zoom.lo, request_schema()["properties"]["view"]["properties"]["zoom"]["minimum"].get<double>());
  EXPECT_FALSE(zoom.contains(1e-170));
  EXPECT_FALSE(zoom.contains(1e170));
  EXPECT_TRUE(zoom.contains(1.0));
  SchemaRange ert = schema_range("quality.ert");  // (0, 1]: an exclusive minimum
  EXPECT_TRUE(ert.lo_open);
  EXPECT_FALSE(ert.contains(0.0));
  EXPECT_TRUE(ert.contains(1.0));
  EXPECT_EQ(ert.text(), "(0, 1]");
  EXPECT_EQ(schema_range("width").text(), "[1, 8192]");
  EXPECT_TRUE(schema_range("background[]").contains(0.5));
  EXPECT_THROW(schema_node("view.no_such_field"), std::out_of_range);
}

TEST(RequestSchema, TransferFunctionCountsAreTheSchemas) {
  // render/ keeps its own constants (it has no protocol dependency); they must say what the schema says.
  EXPECT_EQ(kMaxTfPoints, schema_max_size("transfer_function.opacity"));
  EXPECT_EQ(kMaxTfPoints, schema_max_size("transfer_function.color"));
  EXPECT_EQ(kMaxTfLights, schema_max_size("transfer_function.shading.lights"));
}

TEST(RequestSchema, TheViewTakesEveryImageSizeTheSchemaAllows) {
  // view/ checks the size again for views built in code; it must not refuse what the protocol accepts.
  View v;
  v.width = static_cast<int>(schema_range("width").hi);
  v.height = static_cast<int>(schema_range("height").hi);
  EXPECT_NO_THROW(validate_view(v));
  v.width = v.height = static_cast<int>(schema_range("width").lo);
  EXPECT_NO_THROW(validate_view(v));
}

TEST(RequestSchema, DatasetNameRule) {
  for (const char* good : {"cthead", "a", "CT_head-2", "mr.brain", "a.b.c", "0"})
    EXPECT_EQ(dataset_name_error(good), "") << good;
  for (const char* bad : {"", "a..b", "a.", ".a", "-a", "a/b", "a b", "a\n", "..", "a\\b", "caf\xc3\xa9"})
    EXPECT_NE(dataset_name_error(bad), "") << bad;
  std::string longest(request_limits().dataset_name_max, 'a');
  EXPECT_EQ(dataset_name_error(longest), "");
  EXPECT_NE(dataset_name_error(longest + "a"), "");
  // A long name is refused by its length, never handed to the (recursive) std::regex; the message stays short
  // and whole UTF-8.
  std::string huge(1 << 20, 'a');
  huge += "\xc3\xa9";
  std::string message = dataset_name_error(huge);
  EXPECT_LT(message.size(), 400u);
  EXPECT_NO_THROW(json(message).dump());
  EXPECT_NO_THROW(json(dataset_name_error(std::string(56, 'a') + "\xc3\xa9\xc3\xa9")).dump());
}

}  // namespace
}  // namespace sw
