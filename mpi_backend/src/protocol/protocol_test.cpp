// protocol_test.cpp: every proto/vectors file against the C++ request parser (the Python tests read the same files).
#include "protocol/protocol.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "protocol/dataset_catalog.h"
#include "test_paths.h"

namespace sw {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr int kRanks = 4;  // pool size the vectors assume for grid checks

std::vector<fs::path> vector_files() {
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(test::source_dir() + "/proto/vectors"))
    if (e.path().extension() == ".json") files.push_back(e.path());
  std::sort(files.begin(), files.end());
  return files;
}

TEST(Protocol, VectorsParseAsExpected) {
  DatasetCatalog catalog{{test::source_dir() + "/data"}};
  auto files = vector_files();
  ASSERT_GE(files.size(), 15u);
  for (const fs::path& path : files) {
    SCOPED_TRACE(path.filename().string());
    json vec = json::parse(std::ifstream(path));
    const json& expect = vec["expect"];
    try {
      Request r = parse_request(vec["request"].dump(), kRanks);
      if (r.type == RequestType::render || r.type == RequestType::load) catalog.resolve(r.dataset);
      ASSERT_TRUE(expect["ok"].get<bool>()) << "accepted a request the vector rejects";
      if (expect.contains("type")) EXPECT_EQ(request_type_name(r.type), expect["type"].get<std::string>());
      if (expect.contains("width")) EXPECT_EQ(r.view.width, expect["width"].get<int>());
      if (expect.contains("height")) EXPECT_EQ(r.view.height, expect["height"].get<int>());
      if (expect.contains("format")) EXPECT_EQ(format_wire_name(r.format), expect["format"].get<std::string>());
      if (expect.contains("content_type")) EXPECT_EQ(mime_type(r.format), expect["content_type"].get<std::string>());
      if (expect.contains("id")) EXPECT_EQ(r.id, expect["id"]);
    } catch (const ProtocolError& e) {
      ASSERT_FALSE(expect["ok"].get<bool>()) << "rejected a valid request: " << e.what();
      const json& err = expect["error"];
      EXPECT_EQ(e.code, err["code"].get<std::string>()) << e.what();
      EXPECT_EQ(e.field, err["field"].get<std::string>()) << e.what();
      EXPECT_NE(std::string(e.what()).find(err["message_contains"].get<std::string>()), std::string::npos)
          << "message '" << e.what() << "' lacks '" << err["message_contains"].get<std::string>() << "'";
      json reply = error_reply(nullptr, e);
      EXPECT_FALSE(reply["ok"].get<bool>());
      EXPECT_EQ(reply["error"]["field"], err["field"]);
    }
  }
}

TEST(Protocol, MalformedJsonIsAnInvalidRequest) {
  try {
    parse_request(std::string("{\"v\": 1, \"type\": "), kRanks);
    FAIL() << "malformed JSON accepted";
  } catch (const ProtocolError& e) {
    EXPECT_EQ(e.code, "invalid_request");
    EXPECT_NE(std::string(e.what()).find("JSON"), std::string::npos);
  }
}

TEST(Protocol, CatalogListsBundledDataset) {
  DatasetCatalog catalog{{test::source_dir() + "/data"}};
  auto names = catalog.names();
  EXPECT_NE(std::find(names.begin(), names.end(), "cthead"), names.end());
  EXPECT_EQ(fs::path(catalog.resolve("cthead")).filename(), "cthead.json");
}

}  // namespace
}  // namespace sw
