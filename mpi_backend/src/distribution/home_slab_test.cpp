// home_slab_test.cpp: the decompression cache of gzip payloads (one entry per data set).
#include "distribution/home_slab.h"

#include "io/volume_io.h"

#include <gtest/gtest.h>
#include <unistd.h>
#include <zlib.h>

#include <filesystem>
#include <fstream>
#include <thread>

#include <nlohmann/json.hpp>

namespace sw {
namespace {

namespace fs = std::filesystem;

TEST(HomeSlab, CacheEntryNamesGiveTheirDataSet) {
  EXPECT_EQ(cache_entry_of("cthead-1234-5678.raw"), "cthead");
  EXPECT_EQ(cache_entry_of("a-2-1234-5678.raw"), "a-2") << "a name with a dash and digits";
  EXPECT_EQ(cache_entry_of("a-2-1234-5678.raw.tmp42"), "a-2") << "a temporary of a killed pool";
  EXPECT_EQ(cache_entry_of("notes.txt"), "");
  EXPECT_EQ(cache_entry_of("a-1234.raw"), "");
}

TEST(HomeSlab, ANewVersionOfAGzipPayloadReplacesTheOldCacheEntry) {
  const fs::path dir = fs::temp_directory_path() / ("sw-home-slab-test-" + std::to_string(::getpid()));
  const fs::path cache = dir / "cache";
  fs::create_directories(cache);
  auto write = [&](unsigned char value, int n) {
    std::vector<unsigned char> bytes(n, value);
    gzFile gz = gzopen((dir / "vol.u8.raw.gz").c_str(), "wb");
    gzwrite(gz, bytes.data(), static_cast<unsigned>(bytes.size()));
    gzclose(gz);
    nlohmann::json meta = {{"file", "vol.u8.raw.gz"}, {"dims", {n, 1, 1}}, {"dtype", "uint8"}, {"compression", "gzip"}};
    std::ofstream(dir / "vol.json") << meta.dump();
    return read_volume_info((dir / "vol.json").string());
  };
  std::ofstream(cache / "other-1-2.raw") << "x";  // another data set's entry stays
  size_t offset = 1;
  const std::string first = raw_payload_path(write(7, 1000), cache.string(), &offset);
  EXPECT_EQ(offset, 0u);
  EXPECT_EQ(fs::file_size(first), 1000u);
  const std::string second = raw_payload_path(write(9, 2000), cache.string(), &offset);
  EXPECT_NE(second, first);
  EXPECT_EQ(fs::file_size(second), 2000u);
  EXPECT_FALSE(fs::exists(first)) << "the older version's entry is removed";
  EXPECT_TRUE(fs::exists(cache / "other-1-2.raw"));
  size_t entries = 0;
  for (const auto& e : fs::directory_iterator(cache)) entries += e.is_regular_file();
  EXPECT_EQ(entries, 2u);
  fs::remove_all(dir);
}

TEST(HomeSlab, WritersOfOneGzipPayloadAtOnceAllGetTheWholeEntry) {
  // Several processes or threads may decompress the same payload at once (ctest's parallel
  // tests, the error estimate's thread beside the engine): none may remove another's temporary.
  const fs::path dir = fs::temp_directory_path() / ("sw-home-slab-race-" + std::to_string(::getpid()));
  const fs::path cache = dir / "cache";
  fs::create_directories(cache);
  const int n = 1 << 20;  // 256 x 4096 x 1: long enough for the writers to overlap
  std::vector<unsigned char> bytes(n, 5);
  gzFile gz = gzopen((dir / "vol.u8.raw.gz").c_str(), "wb");
  gzwrite(gz, bytes.data(), static_cast<unsigned>(bytes.size()));
  gzclose(gz);
  nlohmann::json meta = {{"file", "vol.u8.raw.gz"}, {"dims", {256, 4096, 1}}, {"dtype", "uint8"}, {"compression", "gzip"}};
  std::ofstream(dir / "vol.json") << meta.dump();
  const VolumeFileInfo info = read_volume_info((dir / "vol.json").string());
  size_t offset = 1;
  const fs::path entry = raw_payload_path(info, cache.string(), &offset);
  std::ofstream(cache / (entry.filename().string() + ".tmp999999990000")) << "a dead writer's temporary";
  for (const auto& e : fs::directory_iterator(cache))
    if (e.path().extension() == ".raw") fs::remove(e.path());  // every writer below decompresses
  std::vector<std::string> paths(6), errors(6);
  std::vector<std::thread> writers;
  for (int t = 0; t < 6; ++t)
    writers.emplace_back([&, t] {
      try {
        size_t offset = 1;
        paths[t] = raw_payload_path(info, cache.string(), &offset);
      } catch (const std::exception& e) {
        errors[t] = e.what();
      }
    });
  for (auto& w : writers) w.join();
  for (int t = 0; t < 6; ++t) {
    EXPECT_EQ(errors[t], "") << "writer " << t;
    EXPECT_EQ(paths[t], paths[0]);
  }
  EXPECT_EQ(fs::file_size(paths[0]), size_t(n));
  size_t entries = 0;
  for (const auto& e : fs::directory_iterator(cache)) entries += e.is_regular_file();
  EXPECT_EQ(entries, 1u) << "no temporary is left, the dead writer's included";
  fs::remove_all(dir);
}

}  // namespace
}  // namespace sw
