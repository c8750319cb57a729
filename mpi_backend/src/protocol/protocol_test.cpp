// protocol_test.cpp: every proto/vectors file against the C++ request parser (the Python tests read the same files).
#include "protocol/protocol.h"

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include <sys/mman.h>

#include "protocol/dataset_catalog.h"
#include "protocol/render_reply.h"
#include "protocol/request_schema.h"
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

// thread_minor_faults (ranks[].page_faults) counts the first touch of fresh pages: a new anonymous mapping in
// 4 KiB pages (no huge pages whatever the kernel's THP mode), one byte written in each.
TEST(RenderReply, ThreadMinorFaultsCountFreshPages) {
  constexpr size_t kPages = 2048, kPage = 4096;
  char* p = static_cast<char*>(mmap(nullptr, kPages * kPage, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0));
  ASSERT_NE(p, MAP_FAILED);
  madvise(p, kPages * kPage, MADV_NOHUGEPAGE);
  const int64_t before = thread_minor_faults();
  for (size_t n = 0; n < kPages; ++n) p[n * kPage] = char(n);
  const int64_t touched = thread_minor_faults() - before;
  munmap(p, kPages * kPage);
  EXPECT_GE(touched, int64_t(kPages)) << "one fault a fresh page";
  EXPECT_LT(touched, int64_t(kPages) + 64) << "and little else";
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
      if (expect.contains("type")) { EXPECT_EQ(request_type_name(r.type), expect["type"].get<std::string>()); }
      if (expect.contains("width")) { EXPECT_EQ(r.view.width, expect["width"].get<int>()); }
      if (expect.contains("height")) { EXPECT_EQ(r.view.height, expect["height"].get<int>()); }
      if (expect.contains("format")) { EXPECT_EQ(format_wire_name(r.format), expect["format"].get<std::string>()); }
      if (expect.contains("content_type")) {
        EXPECT_EQ(mime_type(r.format), expect["content_type"].get<std::string>());
      }
      if (expect.contains("id")) { EXPECT_EQ(r.id, expect["id"]); }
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

TEST(Protocol, NestingDeeperThanTheLimitIsRefusedWhileParsing) {
  // 100000 levels: refused by the parse callback before a deep value exists (no recursion, no crash).
  const int limit = request_limits().max_depth;
  for (int depth : {limit + 1, 100000}) {
    std::string header = "{\"v\": 1, \"type\": \"render\", \"dataset\": \"cthead\", \"transfer_function\": " +
                         std::string(depth - 1, '[') + std::string(depth - 1, ']') + "}";
    try {
      parse_request(header, kRanks);
      FAIL() << "accepted nesting " << depth;
    } catch (const ProtocolError& e) {
      EXPECT_EQ(e.code, "invalid_request");
      EXPECT_EQ(e.field, "transfer_function");
      EXPECT_NE(std::string(e.what()).find("deeper than " + std::to_string(limit)), std::string::npos) << e.what();
    }
    EXPECT_EQ(request_id_of(header), json(nullptr));
  }
  // At the limit the nesting itself is fine (the value is then refused for what it is, not for its depth).
  std::string at_limit = "{\"v\": 1, \"type\": \"ping\", \"id\": " + std::string(limit - 1, '[') +
                         std::string(limit - 1, ']') + "}";
  EXPECT_NO_THROW(parse_request(at_limit, kRanks));
}

TEST(Protocol, HugeIntegersNeverWrapIntoARange) {
  for (const char* width : {"18446744073709551615", "9223372036854775808", "-9223372036854775808"}) {
    std::string header = std::string("{\"v\": 1, \"type\": \"render\", \"dataset\": \"cthead\", \"width\": ") + width + "}";
    try {
      parse_request(header, kRanks);
      FAIL() << "accepted width " << width;
    } catch (const ProtocolError& e) {
      EXPECT_EQ(e.field, "width") << e.what();
    }
  }
  std::string grid = "{\"v\": 1, \"type\": \"render\", \"dataset\": \"cthead\", \"method\": \"2d\", "
                     "\"grid\": [4294967296, 4294967296]}";  // the product would overflow 64 bits
  try {
    parse_request(grid, kRanks);
    FAIL() << "accepted the grid";
  } catch (const ProtocolError& e) {
    EXPECT_EQ(e.field, "grid[0]") << e.what();
  }
}

TEST(Protocol, FramingIsDelimiterThenOneHeader) {
  EXPECT_EQ(framing_error(3, 1), "");  // [identity] [""] [header]
  EXPECT_EQ(framing_error(4, 2), "");  // a longer envelope
  EXPECT_NE(framing_error(2, 2).find("no delimiter"), std::string::npos);
  EXPECT_NE(framing_error(2, 1).find("no header"), std::string::npos);
  EXPECT_NE(framing_error(4, 1).find("got 2 frames"), std::string::npos);
}

TEST(Protocol, CatalogListsBundledDataset) {
  DatasetCatalog catalog{{test::source_dir() + "/data"}};
  auto names = catalog.names();
  EXPECT_NE(std::find(names.begin(), names.end(), "cthead"), names.end());
  EXPECT_EQ(fs::path(catalog.resolve("cthead")).filename(), "cthead.json");
}

}  // namespace
}  // namespace sw
