// volume_io_test.cpp: loading raw + JSON and NRRD volumes, and every refusal message.
//
// Small files are written to a fresh temporary folder per test; the values
// are chosen so that a wrong byte order, axis order or type shows up as a
// wrong value. The real data sets (../shared/data and the bundled cthead) are
// checked against their sidecars.
#include "io/volume_io.h"

#include <gtest/gtest.h>
#include <unistd.h>
#include <zlib.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <limits>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "test_paths.h"

namespace sw {
namespace {

namespace fs = std::filesystem;
using Bytes = std::vector<unsigned char>;
using Json = nlohmann::json;

constexpr std::array<int, 3> test_dims{3, 2, 4};  // small, every axis a different length
constexpr ScalarType all_types[] = {ScalarType::u8, ScalarType::u16, ScalarType::i16, ScalarType::f32};

/*
 * sample_values: 24 values of type t, extremes included, no two alike, so a
 * swapped byte order or a transposed axis changes what is read.
 */
std::vector<double> sample_values(ScalarType t) {
  std::vector<double> v(24);  // x fastest, as in the file
  for (int i = 0; i < 24; ++i) {
    switch (t) {
      case ScalarType::u8: v[i] = (i * 37 + 5) % 256; break;
      case ScalarType::u16: v[i] = (i * 2731 + 258) % 65536; break;
      case ScalarType::i16: v[i] = i * 2731 - 32768 + 3; break;
      case ScalarType::f32: v[i] = (i - 11) * 0.375; break;
    }
  }
  switch (t) {
    case ScalarType::u8: v[0] = 0, v[23] = 255; break;
    case ScalarType::u16: v[0] = 0, v[23] = 65535; break;
    case ScalarType::i16: v[0] = -32768, v[23] = 32767, v[5] = -1; break;
    case ScalarType::f32: v[0] = -1.5e30, v[23] = 3.0e38, v[5] = 1e-30; break;
  }
  return v;
}

/*
 * as_float: a value as the loader must store it.
 */
float as_float(double v) { return float(v); }

/*
 * encode: values of type t as stored bytes in the given byte order
 * (built from the bit pattern, so it does not depend on the host's order).
 */
Bytes encode(ScalarType t, bool little_endian, const std::vector<double>& values) {
  size_t size = scalar_size(t);  // bytes per value
  Bytes bytes;                   // result
  for (double v : values) {
    uint32_t bits = 0;  // the value's bit pattern
    switch (t) {
      case ScalarType::u8: bits = uint8_t(v); break;
      case ScalarType::u16: bits = uint16_t(v); break;
      case ScalarType::i16: bits = uint16_t(int16_t(v)); break;
      case ScalarType::f32: {
        float f = float(v);  // value as stored
        std::memcpy(&bits, &f, 4);
        break;
      }
    }
    for (size_t k = 0; k < size; ++k) {
      size_t shift = 8 * (little_endian ? k : size - 1 - k);  // byte k of the stored word
      bytes.push_back((unsigned char)((bits >> shift) & 0xff));
    }
  }
  return bytes;
}

/*
 * gzip: a complete single-member gzip stream of raw.
 */
Bytes gzip(const Bytes& raw) {
  z_stream zs{};  // deflate state
  EXPECT_EQ(deflateInit2(&zs, Z_BEST_SPEED, Z_DEFLATED, 16 + MAX_WBITS, 8, Z_DEFAULT_STRATEGY), Z_OK);
  Bytes out(deflateBound(&zs, raw.size()) + 64);  // compressed stream
  zs.next_in = const_cast<Bytef*>(raw.data());
  zs.avail_in = uInt(raw.size());
  zs.next_out = out.data();
  zs.avail_out = uInt(out.size());
  EXPECT_EQ(deflate(&zs, Z_FINISH), Z_STREAM_END);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  return out;
}

Bytes concat(Bytes a, const Bytes& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

Bytes text_bytes(const std::string& s) { return Bytes(s.begin(), s.end()); }

void write_file(const std::string& path, const Bytes& bytes) {
  std::ofstream out(path, std::ios::binary);  // file being written
  out.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
  ASSERT_TRUE(out.good()) << path;
}

Bytes read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);  // file being read
  return Bytes(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

/*
 * error_of: the VolumeError message load_volume gives for path, or
 * "(no error)" if it loads.
 */
std::string error_of(const std::string& path) {
  try {
    load_volume(path);
  } catch (const VolumeError& e) {
    return e.what();
  }
  return "(no error)";
}

void expect_contains(const std::string& message, std::initializer_list<const char*> words) {
  for (const char* w : words) EXPECT_NE(message.find(w), std::string::npos) << "missing '" << w << "' in: " << message;
}

void expect_values(const Volume& v, ScalarType t, const std::vector<double>& values) {
  ASSERT_EQ(v.data.size(), values.size());
  for (size_t i = 0; i < values.size(); ++i) EXPECT_EQ(v.data[i], as_float(values[i])) << "voxel " << i;
  EXPECT_EQ(v.value_range[0], double(as_float(*std::min_element(values.begin(), values.end()))));
  EXPECT_EQ(v.value_range[1], double(as_float(*std::max_element(values.begin(), values.end()))));
  EXPECT_EQ(v.dtype, t);
}

// VolumeIo Test Fixture: a fresh temporary folder per test.
class VolumeIo : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* test = ::testing::UnitTest::GetInstance()->current_test_info();  // this test's name
    dir_ = fs::temp_directory_path() / ("sw_volume_io_" + std::to_string(getpid()) + "_" + test->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string file(const std::string& name) const { return (dir_ / name).string(); }

  // Writes name.json and, when meta names one, its data file `payload`; returns the sidecar path.
  std::string sidecar(const std::string& name, Json meta, const Bytes& payload) {
    if (meta.contains("file")) write_file(file(meta["file"].get<std::string>()), payload);
    write_file(file(name + ".json"), text_bytes(meta.dump(2)));
    return file(name + ".json");
  }

  // A valid uint16 little-endian raw sidecar description for the test dims.
  static Json u16_meta(const std::string& data_file) {
    return Json{{"file", data_file},
                {"dims", {test_dims[0], test_dims[1], test_dims[2]}},
                {"dtype", "uint16"},
                {"endianness", "little"},
                {"spacing", {1.0, 1.0, 2.0}}};
  }

  fs::path dir_;  // temporary folder of this test
};

// Raw + JSON Sidecar

TEST_F(VolumeIo, RawSidecarEveryTypeByteOrderAndCompression) {
  for (ScalarType t : all_types)
    for (bool little : {true, false})
      for (bool compressed : {false, true}) {
        SCOPED_TRACE(std::string(scalar_name(t)) + (little ? " little" : " big") + (compressed ? " gzip" : " raw"));
        std::vector<double> values = sample_values(t);  // what the file holds
        Bytes raw = encode(t, little, values);           // stored bytes
        std::string stem = std::string("vol_") + scalar_name(t) + (little ? "_le" : "_be") + (compressed ? "_gz" : "");
        Json meta{{"file", stem + (compressed ? ".raw.gz" : ".raw")},
                  {"dims", {3, 2, 4}},
                  {"dtype", scalar_name(t)},
                  {"endianness", little ? "little" : "big"},
                  {"spacing", {0.5, 1.0, 2.5}}};
        if (compressed) meta["compression"] = "gzip", meta["uncompressed_bytes"] = raw.size();
        std::string path = sidecar(stem, meta, compressed ? gzip(raw) : raw);

        VolumeFileInfo info = read_volume_info(path);
        EXPECT_EQ(info.path, file(meta["file"].get<std::string>()));
        EXPECT_EQ(info.dims, test_dims);
        EXPECT_EQ(info.little_endian, little);
        EXPECT_EQ(info.gzip, compressed);
        EXPECT_EQ(info.header_bytes, 0u);

        Volume v = load_volume(path);
        EXPECT_EQ(v.dims, test_dims);
        EXPECT_EQ(v.spacing.x, 0.5);
        EXPECT_EQ(v.spacing.y, 1.0);
        EXPECT_EQ(v.spacing.z, 2.5);
        EXPECT_EQ(v.name, stem);
        expect_values(v, t, values);
        // x fastest, then y, then z: voxel (2, 1, 3) is the last one, (1, 0, 2) is (2*2+0)*3+1.
        EXPECT_EQ(v.at(2, 1, 3), as_float(values[23]));
        EXPECT_EQ(v.at(1, 0, 2), as_float(values[13]));
        EXPECT_EQ(v.max_extent(), 10.0);  // 4 voxels * 2.5
      }
}

TEST_F(VolumeIo, SidecarAcceptsShortTypeNamesAndDefaults) {
  const char* short_names[] = {"u8", "u16", "i16", "f32"};  // same order as all_types
  for (int k = 0; k < 4; ++k) {
    std::vector<double> values = sample_values(all_types[k]);  // what the file holds
    Json meta = u16_meta(std::string("short_") + short_names[k] + ".raw");
    meta["dtype"] = short_names[k];
    Volume v = load_volume(sidecar(std::string("short_") + short_names[k], meta, encode(all_types[k], true, values)));
    expect_values(v, all_types[k], values);
  }
  // uint8 needs no endianness; spacing defaults to 1, 1, 1.
  Json meta{{"file", "bare.raw"}, {"dims", {3, 2, 4}}, {"dtype", "uint8"}};
  std::vector<double> values = sample_values(ScalarType::u8);  // what the file holds
  Volume v = load_volume(sidecar("bare", meta, encode(ScalarType::u8, true, values)));
  expect_values(v, ScalarType::u8, values);
  EXPECT_EQ(v.spacing.x, 1.0);
  EXPECT_EQ(v.spacing.z, 1.0);
}

TEST_F(VolumeIo, GzipWithSeveralMembersIsOneStream) {
  std::vector<double> values = sample_values(ScalarType::u16);  // what the file holds
  Bytes raw = encode(ScalarType::u16, true, values);              // stored bytes
  Bytes first(raw.begin(), raw.begin() + 17), second(raw.begin() + 17, raw.end());  // split mid-value
  Json meta = u16_meta("two.raw.gz");
  meta["compression"] = "gzip";
  Volume v = load_volume(sidecar("two", meta, concat(gzip(first), gzip(second))));
  expect_values(v, ScalarType::u16, values);
}

// NRRD

// An NRRD header for the test dims with the given type/encoding/extra lines.
std::string nrrd_header(const std::string& type, const std::string& encoding, const std::string& extra) {
  return "NRRD0004\n# written by volume_io_test\ntype: " + type + "\ndimension: 3\nsizes: 3 2 4\n" + extra +
         "encoding: " + encoding + "\n";
}

TEST_F(VolumeIo, NrrdAttachedRawBigEndian) {
  std::vector<double> values = sample_values(ScalarType::u16);  // what the file holds
  std::string header = nrrd_header("unsigned short", "raw", "spacings: 0.5 1 2.5\nendian: big\nkey:=value\n") + "\n";
  write_file(file("attached.nrrd"), concat(text_bytes(header), encode(ScalarType::u16, false, values)));

  VolumeFileInfo info = read_volume_info(file("attached.nrrd"));
  EXPECT_EQ(info.path, file("attached.nrrd"));
  EXPECT_EQ(info.header_bytes, header.size());
  EXPECT_FALSE(info.little_endian);
  EXPECT_FALSE(info.gzip);

  Volume v = load_volume(file("attached.nrrd"));
  EXPECT_EQ(v.dims, test_dims);
  EXPECT_EQ(v.spacing.x, 0.5);
  EXPECT_EQ(v.spacing.z, 2.5);
  EXPECT_EQ(v.name, "attached");
  expect_values(v, ScalarType::u16, values);
}

TEST_F(VolumeIo, NrrdAttachedGzipSpaceDirections) {
  std::vector<double> values = sample_values(ScalarType::f32);  // what the file holds
  std::string header = nrrd_header("float", "gzip",
                                   "space: left-posterior-superior\n"
                                   "space directions: (3,4,0) (0, 1, 0) (0,0,-2.5)\n"
                                   "endian: little\n") +
                       "\n";
  write_file(file("attached_gz.nrrd"), concat(text_bytes(header), gzip(encode(ScalarType::f32, true, values))));

  Volume v = load_volume(file("attached_gz.nrrd"));
  EXPECT_DOUBLE_EQ(v.spacing.x, 5.0);  // |(3,4,0)|
  EXPECT_DOUBLE_EQ(v.spacing.y, 1.0);
  EXPECT_DOUBLE_EQ(v.spacing.z, 2.5);  // |(0,0,-2.5)|
  expect_values(v, ScalarType::f32, values);
}

TEST_F(VolumeIo, NrrdDetachedRawWithCrlfAndByteSkip) {
  std::vector<double> values = sample_values(ScalarType::i16);  // what the file holds
  Bytes raw = encode(ScalarType::i16, true, values);              // stored bytes
  write_file(file("detached.raw"), raw);
  std::string header = "NRRD0005\r\ntype: short\r\ndimension: 3\r\nsizes: 3 2 4\r\nendian: little\r\n"
                       "encoding: raw\r\ndata file: detached.raw\r\n";
  write_file(file("detached.nhdr"), text_bytes(header));
  Volume v = load_volume(file("detached.nhdr"));
  EXPECT_EQ(v.name, "detached");
  expect_values(v, ScalarType::i16, values);

  // byte skip N skips a prefix; byte skip -1 takes the last bytes of the file.
  write_file(file("prefixed.raw"), concat(text_bytes("JUNK!"), raw));
  write_file(file("skip5.nhdr"), text_bytes(nrrd_header("int16", "raw", "endian: little\nbyte skip: 5\n") +
                                            "data file: prefixed.raw\n"));
  EXPECT_EQ(read_volume_info(file("skip5.nhdr")).header_bytes, 5u);
  expect_values(load_volume(file("skip5.nhdr")), ScalarType::i16, values);
  write_file(file("skip_end.nhdr"), text_bytes(nrrd_header("int16", "raw", "endian: little\nbyte skip: -1\n") +
                                               "data file: prefixed.raw\n"));
  EXPECT_EQ(read_volume_info(file("skip_end.nhdr")).header_bytes, 5u);
  expect_values(load_volume(file("skip_end.nhdr")), ScalarType::i16, values);
}

TEST_F(VolumeIo, NrrdDetachedGzipInSubfolder) {
  std::vector<double> values = sample_values(ScalarType::u8);  // what the file holds
  fs::create_directories(dir_ / "sub");
  write_file(file("sub/vol.raw.gz"), gzip(encode(ScalarType::u8, true, values)));
  write_file(file("gz.nhdr"), text_bytes(nrrd_header("uchar", "gz", "datafile: sub/vol.raw.gz\n")));
  VolumeFileInfo info = read_volume_info(file("gz.nhdr"));
  EXPECT_EQ(info.path, file("sub/vol.raw.gz"));
  EXPECT_TRUE(info.gzip);
  expect_values(load_volume(file("gz.nhdr")), ScalarType::u8, values);
}

TEST_F(VolumeIo, NrrdTypeSpellings) {
  struct Spelling {
    const char* type;     // NRRD type field
    ScalarType expected;  // type it means
  };
  const Spelling spellings[] = {{"uchar", ScalarType::u8},           {"unsigned char", ScalarType::u8},
                                {"uint8", ScalarType::u8},           {"ushort", ScalarType::u16},
                                {"unsigned short", ScalarType::u16}, {"uint16", ScalarType::u16},
                                {"short", ScalarType::i16},          {"int16", ScalarType::i16},
                                {"float", ScalarType::f32}};
  for (const Spelling& s : spellings) {
    write_file(file("t.nhdr"), text_bytes(nrrd_header(s.type, "raw", "endian: big\ndata file: t.raw\n")));
    EXPECT_EQ(read_volume_info(file("t.nhdr")).dtype, s.expected) << s.type;
  }
}

// Refusals: each message names the file, the problem and the limit.

TEST_F(VolumeIo, NanAndInfVoxelsNameTheVoxel) {
  std::vector<double> values = sample_values(ScalarType::f32);  // what the file holds
  values[13] = std::numeric_limits<double>::quiet_NaN();        // voxel (1, 0, 2)
  Json meta = u16_meta("nan.raw");
  meta["dtype"] = "float32";
  expect_contains(error_of(sidecar("nan", meta, encode(ScalarType::f32, true, values))),
                  {"nan.raw", "NaN", "(1, 0, 2)", "finite"});

  values[13] = 0;
  values[23] = -std::numeric_limits<double>::infinity();  // voxel (2, 1, 3)
  meta["file"] = "inf.raw";
  meta["endianness"] = "big";
  expect_contains(error_of(sidecar("inf", meta, encode(ScalarType::f32, false, values))),
                  {"inf.raw", "-Inf", "(2, 1, 3)"});
}

TEST_F(VolumeIo, ZeroNegativeAndOversizedDims) {
  Bytes raw = encode(ScalarType::u16, true, sample_values(ScalarType::u16));  // valid for 3x2x4
  Json meta = u16_meta("dims.raw");
  meta["dims"] = {3, 0, 4};
  expect_contains(error_of(sidecar("zero", meta, raw)), {"zero.json", "dims", "3x0x4", "zero or negative"});
  meta["dims"] = {-3, 2, 4};
  expect_contains(error_of(sidecar("negative", meta, raw)), {"negative.json", "-3", "zero or negative"});
  meta["dims"] = {9000, 1, 1};
  expect_contains(error_of(sidecar("axis", meta, raw)), {"axis.json", "9000", "limit", "8192"});
  meta["dims"] = {8192, 8192, 64};
  expect_contains(error_of(sidecar("total", meta, raw)), {"total.json", "4294967296", "limit", "2147483648"});
  meta["dims"] = {3, 2.5, 4};
  expect_contains(error_of(sidecar("fraction", meta, raw)), {"fraction.json", "'dims'", "integers"});
  meta["dims"] = {3, 2};
  expect_contains(error_of(sidecar("short", meta, raw)), {"short.json", "'dims'", "3 integers"});
}

TEST_F(VolumeIo, PayloadSizeMismatches) {
  Bytes raw = encode(ScalarType::u16, true, sample_values(ScalarType::u16));  // 48 bytes: right for 3x2x4
  Json meta = u16_meta("short.raw");
  expect_contains(error_of(sidecar("short", meta, Bytes(raw.begin(), raw.end() - 1))),
                  {"short.raw", "truncated", "expected 48 bytes", "3x2x4", "got 47"});
  meta["file"] = "long.raw";
  expect_contains(error_of(sidecar("long", meta, concat(raw, Bytes(2, 0)))),
                  {"long.raw", "larger than expected", "expected 48 bytes", "got 50"});

  meta["file"] = "stated.raw";
  meta["uncompressed_bytes"] = 100;
  expect_contains(error_of(sidecar("stated", meta, raw)),
                  {"stated.json", "uncompressed_bytes", "expected 48 bytes", "100"});

  meta.erase("uncompressed_bytes");
  meta["compression"] = "gzip";
  meta["file"] = "short.raw.gz";
  expect_contains(error_of(sidecar("short_gz", meta, gzip(Bytes(raw.begin(), raw.end() - 1)))),
                  {"short.raw.gz", "truncated", "expected 48 bytes", "got 47"});
  meta["file"] = "long.raw.gz";
  expect_contains(error_of(sidecar("long_gz", meta, gzip(concat(raw, Bytes(12, 7))))),
                  {"long.raw.gz", "larger than expected", "expected 48 bytes", "got 60"});
  Bytes stream = gzip(raw);  // complete stream, cut below
  meta["file"] = "cut.raw.gz";
  expect_contains(error_of(sidecar("cut", meta, Bytes(stream.begin(), stream.begin() + stream.size() / 2))),
                  {"cut.raw.gz", "truncated gzip stream", "48"});
  meta["file"] = "plain.raw.gz";
  expect_contains(error_of(sidecar("plain", meta, raw)), {"plain.raw.gz", "gzip"});
  meta["file"] = "junk.raw.gz";
  expect_contains(error_of(sidecar("junk", meta, concat(stream, text_bytes("not gzip at all")))),
                  {"junk.raw.gz", "after the end of the gzip stream"});
}

TEST_F(VolumeIo, UnknownTypeCompressionAndEndianness) {
  Bytes raw = encode(ScalarType::u16, true, sample_values(ScalarType::u16));  // valid for 3x2x4
  Json meta = u16_meta("v.raw");
  meta["dtype"] = "float64";
  expect_contains(error_of(sidecar("dtype", meta, raw)), {"dtype.json", "unknown dtype", "float64", "uint16"});
  meta = u16_meta("v.raw");
  meta["compression"] = "bzip2";
  expect_contains(error_of(sidecar("compression", meta, raw)), {"compression.json", "compression", "bzip2", "gzip"});
  meta = u16_meta("v.raw");
  meta["endianness"] = "middle";
  expect_contains(error_of(sidecar("order", meta, raw)), {"order.json", "endianness", "middle"});
}

TEST_F(VolumeIo, MissingSidecarFields) {
  Bytes raw = encode(ScalarType::u16, true, sample_values(ScalarType::u16));  // valid for 3x2x4
  for (const char* field : {"file", "dims", "dtype", "endianness"}) {
    Json meta = u16_meta("v.raw");
    meta.erase(field);
    std::string message = error_of(sidecar(std::string("no_") + field, meta, raw));  // refusal text
    expect_contains(message, {"missing field", field});
    EXPECT_NE(message.find(std::string("no_") + field + ".json"), std::string::npos) << message;
  }
  Json meta = u16_meta("absent.raw");
  write_file(file("absent.json"), text_bytes(meta.dump()));
  expect_contains(error_of(file("absent.json")), {"absent.raw", "cannot open"});
  expect_contains(error_of(file("nothing.json")), {"nothing.json", "no such"});
  write_file(file("broken.json"), text_bytes("{\"file\": "));
  expect_contains(error_of(file("broken.json")), {"broken.json", "not valid JSON"});
}

TEST_F(VolumeIo, BadSpacing) {
  Bytes raw = encode(ScalarType::u16, true, sample_values(ScalarType::u16));  // valid for 3x2x4
  Json meta = u16_meta("v.raw");
  meta["spacing"] = {1.0, 0.0, 1.0};
  expect_contains(error_of(sidecar("zero_spacing", meta, raw)), {"zero_spacing.json", "spacing", "finite and > 0"});
  meta["spacing"] = {1.0, 1.0, -2.0};
  expect_contains(error_of(sidecar("negative_spacing", meta, raw)), {"negative_spacing.json", "-2", "> 0"});
  meta["spacing"] = {1.0, "one", 1.0};
  expect_contains(error_of(sidecar("text_spacing", meta, raw)), {"text_spacing.json", "'spacing'", "3 numbers"});
  // JSON cannot hold NaN or Inf; NRRD can.
  write_file(file("nan_spacing.nhdr"),
             text_bytes(nrrd_header("uchar", "raw", "spacings: 1 nan 1\ndata file: v.raw\n")));
  expect_contains(error_of(file("nan_spacing.nhdr")), {"nan_spacing.nhdr", "spacings", "finite"});
  write_file(file("inf_direction.nhdr"),
             text_bytes(nrrd_header("uchar", "raw", "space directions: (1,0,0) (0,inf,0) (0,0,1)\ndata file: v.raw\n")));
  expect_contains(error_of(file("inf_direction.nhdr")), {"inf_direction.nhdr", "space directions", "finite"});
  write_file(file("none_direction.nhdr"),
             text_bytes(nrrd_header("uchar", "raw", "space directions: none (0,1,0) (0,0,1)\ndata file: v.raw\n")));
  expect_contains(error_of(file("none_direction.nhdr")), {"none_direction.nhdr", "none"});
}

TEST_F(VolumeIo, NrrdRefusals) {
  write_file(file("v.raw"), encode(ScalarType::u16, true, sample_values(ScalarType::u16)));
  struct Case {
    const char* name;    // header file
    std::string header;  // its text
    std::initializer_list<const char*> words;  // expected in the message
  };
  const Case cases[] = {
      {"encoding.nhdr", nrrd_header("ushort", "bzip2", "endian: little\ndata file: v.raw\n"),
       {"encoding", "bzip2", "raw, gzip"}},
      {"text.nhdr", nrrd_header("ushort", "ascii", "endian: little\ndata file: v.raw\n"), {"encoding", "ascii"}},
      {"type.nhdr", nrrd_header("double", "raw", "endian: little\ndata file: v.raw\n"), {"type", "double", "float"}},
      {"dimension.nhdr", "NRRD0004\ntype: ushort\ndimension: 4\nsizes: 1 3 2 4\nendian: little\nencoding: raw\n"
                         "data file: v.raw\n",
       {"dimension", "4", "only dimension 3"}},
      {"sizes.nhdr", "NRRD0004\ntype: ushort\ndimension: 3\nendian: little\nencoding: raw\ndata file: v.raw\n",
       {"missing field 'sizes'"}},
      {"no_type.nhdr", "NRRD0004\ndimension: 3\nsizes: 3 2 4\nencoding: raw\ndata file: v.raw\n",
       {"missing field 'type'"}},
      {"no_encoding.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 3 2 4\ndata file: v.raw\n",
       {"missing field 'encoding'"}},
      {"endian.nhdr", nrrd_header("ushort", "raw", "data file: v.raw\n"), {"missing field 'endian'"}},
      {"no_data.nhdr", nrrd_header("ushort", "raw", "endian: little\n"), {"missing field 'data file'"}},
      {"zero.nhdr", "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 3 0 4\nendian: little\nencoding: raw\n"
                    "data file: v.raw\n",
       {"zero or negative"}},
      {"magic.nhdr", "NRRX0004\n", {"NRRD000x"}},
      {"short.nhdr", nrrd_header("ushort", "raw", "endian: little\nspacings: 1 1\ndata file: v.raw\n"),
       {"spacings", "3 numbers"}},
      {"mismatch.nhdr", nrrd_header("uchar", "raw", "data file: v.raw\n"),
       {"v.raw", "larger than expected", "expected 24 bytes", "got 48"}},
  };
  for (const Case& c : cases) {
    write_file(file(c.name), text_bytes(c.header));
    std::string message = error_of(file(c.name));  // refusal text
    expect_contains(message, c.words);
    if (std::string(c.name) != "mismatch.nhdr") expect_contains(message, {c.name});
  }
  // An attached header with no blank line has no payload.
  write_file(file("noblank.nrrd"), text_bytes(nrrd_header("uchar", "raw", "")));
  expect_contains(error_of(file("noblank.nrrd")), {"noblank.nrrd", "truncated", "blank line"});
}

// volume_from_bytes, update_value_range and the helpers

TEST(VolumeFromBytes, ChecksSizeAndConverts) {
  VolumeFileInfo info;  // a rank's own block, described by hand
  info.path = "block.raw";
  info.dims = {2, 2, 1};
  info.dtype = ScalarType::i16;
  info.little_endian = false;
  info.name = "block";
  Bytes bytes = {0x80, 0x00, 0xff, 0xff, 0x01, 0x00, 0x7f, 0xff};  // -32768, -1, 256, 32767 big-endian
  Volume v = volume_from_bytes(info, bytes);
  EXPECT_EQ(v.data, (std::vector<float>{-32768, -1, 256, 32767}));
  EXPECT_EQ(v.value_range[0], -32768);
  EXPECT_EQ(v.value_range[1], 32767);
  EXPECT_EQ(v.name, "block");

  bytes.pop_back();
  try {
    volume_from_bytes(info, bytes);
    ADD_FAILURE() << "a 7-byte payload for 2x2x1 int16 was accepted";
  } catch (const VolumeError& e) {
    expect_contains(e.what(), {"block.raw", "truncated", "expected 8 bytes", "got 7"});
  }

  v.data = {3, -2, 7.5, 0};
  update_value_range(v);
  EXPECT_EQ(v.value_range[0], -2);
  EXPECT_EQ(v.value_range[1], 7.5);
}

TEST(VolumeFromBytes, ScalarSizesAndNames) {
  EXPECT_EQ(scalar_size(ScalarType::u8), 1u);
  EXPECT_EQ(scalar_size(ScalarType::u16), 2u);
  EXPECT_EQ(scalar_size(ScalarType::i16), 2u);
  EXPECT_EQ(scalar_size(ScalarType::f32), 4u);
  EXPECT_STREQ(scalar_name(ScalarType::u8), "uint8");
  EXPECT_STREQ(scalar_name(ScalarType::u16), "uint16");
  EXPECT_STREQ(scalar_name(ScalarType::i16), "int16");
  EXPECT_STREQ(scalar_name(ScalarType::f32), "float32");
  Volume v;  // extent only
  v.dims = {256, 256, 113};
  v.spacing = {1, 1, 2};
  EXPECT_EQ(v.max_extent(), 256.0);
}

// Real Data Sets

/*
 * expect_matches_sidecar: the loaded volume's dims, spacing and value range
 * equal what the sidecar at json_path states.
 */
void expect_matches_sidecar(const std::string& json_path, const std::string& name) {
  SCOPED_TRACE(json_path);
  std::ifstream in(json_path);  // sidecar text
  ASSERT_TRUE(in.good());
  Json meta = Json::parse(in);  // what the sidecar states
  Volume v = load_volume(json_path);
  EXPECT_EQ(v.name, name);
  for (int a = 0; a < 3; ++a) {
    EXPECT_EQ(v.dims[a], meta["dims"][a].get<int>());
    EXPECT_EQ(v.spacing[a], meta["spacing"][a].get<double>());
  }
  EXPECT_EQ(v.data.size(), v.voxel_count());
  EXPECT_EQ(v.value_range[0], meta["value_range"][0].get<double>());
  EXPECT_EQ(v.value_range[1], meta["value_range"][1].get<double>());
}

TEST(VolumeIoData, SharedNucleonAndEngine) {
  expect_matches_sidecar(test::shared_data() + "/nucleon.json", "nucleon");
  expect_matches_sidecar(test::shared_data() + "/engine.json", "engine");
}

TEST(VolumeIoData, BundledCtheadIsTheSharedFile) {
  expect_matches_sidecar(test::bundled_dataset(), "cthead");
  Volume v = load_volume(test::bundled_dataset());
  EXPECT_EQ(v.dims, (std::array<int, 3>{256, 256, 113}));
  EXPECT_EQ(v.dtype, ScalarType::u16);
  EXPECT_EQ(v.value_range[1], 3272);
  std::string shared = test::shared_data() + "/cthead.u16.raw.gz";  // the original
  ASSERT_TRUE(fs::exists(shared)) << shared << " is missing (SharedNucleonAndEngine needs the shared folder too)";
  EXPECT_TRUE(read_file(shared) == read_file(test::source_dir() + "/data/cthead.u16.raw.gz"))
      << "data/cthead.u16.raw.gz differs from " << shared;
}

}  // namespace
}  // namespace sw
