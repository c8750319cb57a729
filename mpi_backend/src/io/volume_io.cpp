// volume_io.cpp: reads a volume file (raw + JSON sidecar, or NRRD) into float voxels.
//
// Two stages, as volume_io.h promises: read_volume_info parses and checks only the
// metadata (a JSON sidecar as in ../shared/data, or an NRRD header); load_volume
// then reads the payload (raw or gzip), checks its size against the dims and
// converts it with volume_from_bytes. Every failure is a VolumeError whose
// message starts with the offending file's path, then states the problem and,
// where there is one, the limit or the expected value.
#include "io/volume_io.h"

#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <climits>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <sstream>

#include <nlohmann/json.hpp>

namespace sw {

namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;

constexpr size_t max_nrrd_header_bytes = size_t(1) << 20;   // longest NRRD header we parse (1 MiB)
constexpr size_t read_chunk_bytes = size_t(1) << 18;        // compressed bytes read per fread (256 KiB)
constexpr uint64_t max_counted_extra_bytes = uint64_t(1) << 30;  // stop counting surplus gzip output here

/*
 * fail: throws the VolumeError "<path>: <problem>".
 */
[[noreturn]] void fail(const std::string& path, const std::string& problem) {
  throw VolumeError(path + ": " + problem);
}

/*
 * dims_text: "256x256x113", the form every size message uses.
 */
std::string dims_text(const std::array<int64_t, 3>& dims) {
  return std::to_string(dims[0]) + "x" + std::to_string(dims[1]) + "x" + std::to_string(dims[2]);
}

/*
 * host_is_little_endian: byte order of this machine, found at run time.
 */
bool host_is_little_endian() {
  const uint16_t one = 1;  // 0x0001, whose first byte is 1 on a little-endian host
  unsigned char first;     // lowest-addressed byte of `one`
  std::memcpy(&first, &one, 1);
  return first == 1;
}

/*
 * check_dims: every axis in [1, max_volume_axis] and the product at most
 * max_volume_voxels. Takes int64 so that values too big for int are caught
 * before they are narrowed.
 */
void check_dims(const std::string& path, const std::array<int64_t, 3>& dims) {
  const char* axis_names = "xyz";  // axis letter by index
  for (int a = 0; a < 3; ++a) {
    if (dims[a] <= 0)
      fail(path, "dims " + dims_text(dims) + ": axis " + axis_names[a] + " has " + std::to_string(dims[a]) +
                     " voxels; zero or negative dims are invalid, every axis needs at least 1 voxel");
    if (dims[a] > max_volume_axis)
      fail(path, "dims " + dims_text(dims) + ": axis " + axis_names[a] + " has " + std::to_string(dims[a]) +
                     " voxels, over the limit of " + std::to_string(max_volume_axis) + " per axis");
  }
  uint64_t voxels = uint64_t(dims[0]) * uint64_t(dims[1]) * uint64_t(dims[2]);  // total voxel count
  if (voxels > max_volume_voxels)
    fail(path, "dims " + dims_text(dims) + " give " + std::to_string(voxels) + " voxels, over the limit of " +
                   std::to_string(max_volume_voxels) + " voxels (2^31) in total");
}

/*
 * check_spacing: every component finite and > 0; `field` names where it came from.
 */
void check_spacing(const std::string& path, const Vec3& spacing, const std::string& field) {
  for (int a = 0; a < 3; ++a)
    if (!std::isfinite(spacing[a]) || spacing[a] <= 0) {
      std::ostringstream msg;  // problem text
      msg << field << " [" << spacing[0] << ", " << spacing[1] << ", " << spacing[2] << "]: component " << a
          << " is " << spacing[a] << "; spacing must be finite and > 0";
      fail(path, msg.str());
    }
}

/*
 * dims64: the int dims of a VolumeFileInfo widened for check_dims and messages.
 */
std::array<int64_t, 3> dims64(const std::array<int, 3>& dims) { return {dims[0], dims[1], dims[2]}; }

/*
 * payload_bytes: size of the decompressed payload the dims and type call for.
 */
size_t payload_bytes(const VolumeFileInfo& info) {
  return size_t(info.dims[0]) * size_t(info.dims[1]) * size_t(info.dims[2]) * scalar_size(info.dtype);
}

/*
 * size_problem: the message for a payload of `actual` bytes where `expected`
 * were needed; `at_least` marks an actual size that was only counted so far.
 */
std::string size_problem(const VolumeFileInfo& info, size_t expected, uint64_t actual, bool at_least = false) {
  std::string need = "expected " + std::to_string(expected) + " bytes (dims " + dims_text(dims64(info.dims)) +
                     " x " + std::to_string(scalar_size(info.dtype)) + "-byte " + scalar_name(info.dtype) +
                     "), got " + (at_least ? "at least " : "") + std::to_string(actual);  // shared tail
  if (actual < expected) return "truncated payload: " + need;
  return "payload larger than expected: " + need + "; the dims do not match the data";
}

/*
 * lower: ASCII lower-case copy.
 */
std::string lower(std::string s) {
  for (char& c : s) c = char(std::tolower((unsigned char)c));
  return s;
}

/*
 * trim: copy without leading and trailing white space.
 */
std::string trim(const std::string& s) {
  size_t first = s.find_first_not_of(" \t\r\n");  // first kept character
  if (first == std::string::npos) return "";
  size_t last = s.find_last_not_of(" \t\r\n");  // last kept character
  return s.substr(first, last - first + 1);
}

/*
 * split_words: the white-space separated words of s.
 */
std::vector<std::string> split_words(const std::string& s) {
  std::istringstream in(s);        // word reader
  std::vector<std::string> words;  // result
  for (std::string w; in >> w;) words.push_back(w);
  return words;
}

/*
 * parse_int64: whole-string decimal integer; false if s is anything else.
 */
bool parse_int64(const std::string& s, int64_t* out) {
  if (s.empty()) return false;
  errno = 0;
  char* end = nullptr;                               // first unparsed character
  long long value = std::strtoll(s.c_str(), &end, 10);  // parsed value
  if (errno != 0 || *end != '\0') return false;
  *out = value;
  return true;
}

/*
 * parse_double: whole-string number (strtod syntax, so "nan" and "inf" parse
 * and are rejected later by check_spacing); false if s is anything else.
 */
bool parse_double(const std::string& s, double* out) {
  if (s.empty()) return false;
  char* end = nullptr;                         // first unparsed character
  double value = std::strtod(s.c_str(), &end);  // parsed value
  if (*end != '\0') return false;
  *out = value;
  return true;
}

/*
 * resolve_beside: `file` as named inside the metadata file `meta_path`:
 * relative names are relative to the metadata file's folder.
 */
std::string resolve_beside(const std::string& meta_path, const std::string& file) {
  fs::path p(file);  // named data file
  if (p.is_absolute()) return p.string();
  return (fs::path(meta_path).parent_path() / p).string();
}

/*
 * dtype_from_name: the sidecar's numpy dtype name (or its short form).
 */
bool dtype_from_name(const std::string& name, ScalarType* out) {
  static const std::map<std::string, ScalarType> names = {
      {"uint8", ScalarType::u8},   {"u8", ScalarType::u8},   {"uint16", ScalarType::u16},
      {"u16", ScalarType::u16},    {"int16", ScalarType::i16}, {"i16", ScalarType::i16},
      {"float32", ScalarType::f32}, {"f32", ScalarType::f32}};  // accepted spellings
  auto it = names.find(name);
  if (it == names.end()) return false;
  *out = it->second;
  return true;
}

/*
 * dtype_from_nrrd_type: the NRRD `type` field, with the spec's synonyms.
 */
bool dtype_from_nrrd_type(const std::string& type, ScalarType* out) {
  static const std::map<std::string, ScalarType> names = {
      {"uchar", ScalarType::u8},
      {"unsigned char", ScalarType::u8},
      {"uint8", ScalarType::u8},
      {"uint8_t", ScalarType::u8},
      {"ushort", ScalarType::u16},
      {"unsigned short", ScalarType::u16},
      {"unsigned short int", ScalarType::u16},
      {"uint16", ScalarType::u16},
      {"uint16_t", ScalarType::u16},
      {"short", ScalarType::i16},
      {"short int", ScalarType::i16},
      {"signed short", ScalarType::i16},
      {"signed short int", ScalarType::i16},
      {"int16", ScalarType::i16},
      {"int16_t", ScalarType::i16},
      {"float", ScalarType::f32}};  // accepted spellings
  auto it = names.find(type);
  if (it == names.end()) return false;
  *out = it->second;
  return true;
}

/*
 * parse_endianness: "little" or "big" into *little_endian.
 */
bool parse_endianness(const std::string& s, bool* little_endian) {
  if (s == "little") *little_endian = true;
  else if (s == "big") *little_endian = false;
  else return false;
  return true;
}

// JSON Sidecar

/*
 * json_field: meta[key], or a "missing field" error.
 */
const Json& json_field(const std::string& path, const Json& meta, const char* key) {
  auto it = meta.find(key);  // the field, if present
  if (it == meta.end() || it->is_null()) fail(path, std::string("missing field '") + key + "'");
  return *it;
}

/*
 * json_int64: an integral JSON number (not 2.5, not "3") as int64.
 */
bool json_int64(const Json& j, int64_t* out) {
  if (j.is_number_unsigned()) {
    uint64_t u = j.get<uint64_t>();  // value before clamping
    *out = u > uint64_t(INT64_MAX) ? INT64_MAX : int64_t(u);
    return true;
  }
  if (j.is_number_integer()) {
    *out = j.get<int64_t>();
    return true;
  }
  return false;
}

/*
 * read_json_info: a sidecar with file, dims, dtype, endianness (required for
 * multi-byte types), spacing (default 1,1,1), compression (gzip or none) and
 * uncompressed_bytes (checked against the dims when present).
 */
VolumeFileInfo read_json_info(const std::string& path) {
  std::ifstream in(path, std::ios::binary);  // sidecar text
  if (!in) fail(path, "cannot open the file: " + std::string(std::strerror(errno)));
  Json meta;  // parsed sidecar
  try {
    meta = Json::parse(in);
  } catch (const Json::exception& e) {
    fail(path, std::string("not valid JSON: ") + e.what());
  }
  if (!meta.is_object()) fail(path, "a volume sidecar must be a JSON object");

  VolumeFileInfo info;  // result
  info.name = fs::path(path).stem().string();

  const Json& file = json_field(path, meta, "file");  // data file name
  if (!file.is_string() || file.get<std::string>().empty())
    fail(path, "field 'file' must be a non-empty string naming the data file");
  info.path = resolve_beside(path, file.get<std::string>());

  const Json& dims = json_field(path, meta, "dims");  // [x, y, z]
  std::array<int64_t, 3> dims_read{0, 0, 0};          // dims before narrowing to int
  if (!dims.is_array() || dims.size() != 3)
    fail(path, "field 'dims' must be an array of 3 integers [x, y, z], got " + dims.dump());
  for (int a = 0; a < 3; ++a)
    if (!json_int64(dims[a], &dims_read[a]))
      fail(path, "field 'dims' must be an array of 3 integers [x, y, z], got " + dims.dump());
  check_dims(path, dims_read);
  for (int a = 0; a < 3; ++a) info.dims[a] = int(dims_read[a]);

  const Json& dtype = json_field(path, meta, "dtype");  // numpy type name
  if (!dtype.is_string() || !dtype_from_name(dtype.get<std::string>(), &info.dtype))
    fail(path, "unknown dtype " + dtype.dump() + " (supported: uint8, uint16, int16, float32 or u8, u16, i16, f32)");

  if (scalar_size(info.dtype) > 1 || meta.contains("endianness")) {
    const Json& order = json_field(path, meta, "endianness");  // byte order
    if (!order.is_string() || !parse_endianness(order.get<std::string>(), &info.little_endian))
      fail(path, "unknown endianness " + order.dump() + " (expected \"little\" or \"big\")");
  }

  if (meta.contains("spacing") && !meta["spacing"].is_null()) {
    const Json& spacing = meta["spacing"];  // [sx, sy, sz]
    if (!spacing.is_array() || spacing.size() != 3 || !spacing[0].is_number() || !spacing[1].is_number() ||
        !spacing[2].is_number())
      fail(path, "field 'spacing' must be an array of 3 numbers [sx, sy, sz], got " + spacing.dump());
    for (int a = 0; a < 3; ++a) info.spacing[a] = spacing[a].get<double>();
    check_spacing(path, info.spacing, "spacing");
  }

  if (meta.contains("compression") && !meta["compression"].is_null()) {
    const Json& compression = meta["compression"];  // "gzip" or "none"
    std::string method = compression.is_string() ? lower(compression.get<std::string>()) : "?";  // normalized name
    if (method == "gzip" || method == "gz") info.gzip = true;
    else if (method == "none" || method == "raw" || method.empty()) info.gzip = false;
    else fail(path, "unknown compression " + compression.dump() + " (supported: gzip or none)");
  }

  if (meta.contains("uncompressed_bytes") && !meta["uncompressed_bytes"].is_null()) {
    int64_t stated = 0;  // uncompressed_bytes as written
    if (!json_int64(meta["uncompressed_bytes"], &stated) || stated < 0)
      fail(path, "field 'uncompressed_bytes' must be a non-negative integer, got " + meta["uncompressed_bytes"].dump());
    size_t expected = payload_bytes(info);  // bytes the dims call for
    if (uint64_t(stated) != expected)
      fail(path, "dims " + dims_text(dims_read) + " x " + std::to_string(scalar_size(info.dtype)) + "-byte " +
                     scalar_name(info.dtype) + " do not match uncompressed_bytes: expected " +
                     std::to_string(expected) + " bytes, sidecar says " + std::to_string(stated));
  }
  return info;
}

// NRRD Header

/*
 * parse_space_directions: "(1,0,0) (0,1,0) (0,0,2)" into the three vector
 * lengths, which are the voxel spacings. "none" is refused: every axis of a
 * 3-D volume must be spatial.
 */
Vec3 parse_space_directions(const std::string& path, const std::string& text) {
  Vec3 spacing;        // result
  int axis = 0;        // next axis to fill
  size_t at = 0;       // parse position in text
  while (true) {
    at = text.find_first_not_of(" \t", at);
    if (at == std::string::npos) break;
    if (axis == 3) fail(path, "'space directions' has more than 3 vectors: " + text);
    if (text.compare(at, 4, "none") == 0)
      fail(path, "'space directions' gives 'none' for axis " + std::to_string(axis) +
                     "; all 3 axes of a volume must be spatial");
    if (text[at] != '(') fail(path, "'space directions' is not a list of (a,b,c) vectors: " + text);
    size_t close = text.find(')', at);  // end of this vector
    if (close == std::string::npos) fail(path, "'space directions' has an unclosed '(': " + text);
    std::string inside = text.substr(at + 1, close - at - 1);  // "a,b,c"
    double length_squared = 0;                                // sum of squared components
    int components = 0;                                       // components seen
    std::istringstream parts(inside);                         // component reader
    for (std::string part; std::getline(parts, part, ',');) {
      double value = 0;  // one component
      if (!parse_double(trim(part), &value))
        fail(path, "'space directions' has a non-numeric component '" + trim(part) + "'");
      length_squared += value * value;
      ++components;
    }
    if (components == 0) fail(path, "'space directions' has an empty vector: " + text);
    spacing[axis++] = std::sqrt(length_squared);
    at = close + 1;
  }
  if (axis != 3) fail(path, "'space directions' must give 3 vectors, got " + std::to_string(axis) + ": " + text);
  return spacing;
}

/*
 * read_nrrd_info: an NRRD header (attached .nrrd or detached .nhdr) with
 * dimension 3, a supported type, raw or gzip encoding, sizes, endian (for
 * multi-byte types) and spacings or space directions (default 1,1,1).
 */
VolumeFileInfo read_nrrd_info(const std::string& path) {
  std::ifstream in(path, std::ios::binary);  // header (and maybe payload)
  if (!in) fail(path, "cannot open the file: " + std::string(std::strerror(errno)));

  std::string line;       // current header line
  size_t header_end = 0;  // bytes consumed so far, including newlines
  if (!std::getline(in, line) || line.compare(0, 4, "NRRD") != 0)
    fail(path, "not an NRRD file: it must start with the magic 'NRRD000x'");
  header_end = line.size() + 1;

  std::map<std::string, std::string> fields;  // field name (lower case) -> value
  bool blank_line_seen = false;               // header ended by an empty line (payload may follow)
  while (std::getline(in, line)) {
    header_end += line.size() + (in.eof() ? 0 : 1);
    if (header_end > max_nrrd_header_bytes)
      fail(path, "NRRD header longer than " + std::to_string(max_nrrd_header_bytes) +
                     " bytes (is the blank line ending it missing?)");
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty()) {
      blank_line_seen = true;
      break;
    }
    if (line[0] == '#') continue;
    if (line.find(":=") != std::string::npos) continue;  // key/value pair, not a field
    size_t colon = line.find(": ");                      // field separator
    if (colon == std::string::npos) fail(path, "malformed NRRD header line '" + line + "' (expected 'field: value')");
    std::string key = lower(trim(line.substr(0, colon)));  // field name
    if (key == "datafile") key = "data file";
    if (key == "byteskip") key = "byte skip";
    if (key == "lineskip") key = "line skip";
    fields[key] = trim(line.substr(colon + 2));
  }
  auto field = [&](const char* key) -> const std::string& {  // required field or a "missing field" error
    auto it = fields.find(key);
    if (it == fields.end()) fail(path, std::string("missing field '") + key + "' in the NRRD header");
    return it->second;
  };

  VolumeFileInfo info;  // result
  info.name = fs::path(path).stem().string();

  const std::string& dimension = field("dimension");  // number of axes
  if (dimension != "3")
    fail(path, "NRRD dimension is " + dimension + "; only dimension 3 (a scalar volume) is supported");

  if (!dtype_from_nrrd_type(field("type"), &info.dtype))
    fail(path, "unknown NRRD type '" + fields["type"] +
                   "' (supported: uchar/uint8, ushort/uint16, short/int16, float)");

  std::vector<std::string> sizes = split_words(field("sizes"));  // one word per axis
  std::array<int64_t, 3> dims_read{0, 0, 0};                     // sizes before narrowing to int
  if (sizes.size() != 3) fail(path, "NRRD 'sizes' must give 3 integers, got '" + fields["sizes"] + "'");
  for (int a = 0; a < 3; ++a)
    if (!parse_int64(sizes[a], &dims_read[a]))
      fail(path, "NRRD 'sizes' must give 3 integers, got '" + fields["sizes"] + "'");
  check_dims(path, dims_read);
  for (int a = 0; a < 3; ++a) info.dims[a] = int(dims_read[a]);

  std::string encoding = lower(field("encoding"));  // payload encoding
  if (encoding == "raw") info.gzip = false;
  else if (encoding == "gzip" || encoding == "gz") info.gzip = true;
  else fail(path, "unknown NRRD encoding '" + fields["encoding"] + "' (supported: raw, gzip, gz)");

  if (scalar_size(info.dtype) > 1) {
    if (!parse_endianness(lower(field("endian")), &info.little_endian))
      fail(path, "unknown NRRD endian '" + fields["endian"] + "' (expected little or big)");
  }

  if (fields.count("spacings")) {
    std::vector<std::string> words = split_words(fields["spacings"]);  // one spacing per axis
    if (words.size() != 3) fail(path, "NRRD 'spacings' must give 3 numbers, got '" + fields["spacings"] + "'");
    for (int a = 0; a < 3; ++a)
      if (!parse_double(words[a], &info.spacing[a]))
        fail(path, "NRRD 'spacings' must give 3 numbers, got '" + fields["spacings"] + "'");
    check_spacing(path, info.spacing, "spacings");
  } else if (fields.count("space directions")) {
    info.spacing = parse_space_directions(path, fields["space directions"]);
    check_spacing(path, info.spacing, "space directions (vector lengths)");
  }

  if (fields.count("line skip") && fields["line skip"] != "0")
    fail(path, "NRRD 'line skip' " + fields["line skip"] + " is not supported (only 0)");
  int64_t byte_skip = 0;  // bytes before the payload in the data file, -1 = payload at the end
  if (fields.count("byte skip") && !parse_int64(fields["byte skip"], &byte_skip))
    fail(path, "NRRD 'byte skip' must be an integer, got '" + fields["byte skip"] + "'");
  if (byte_skip < -1) fail(path, "NRRD 'byte skip' must be >= -1, got " + std::to_string(byte_skip));
  if (byte_skip != 0 && info.gzip)
    fail(path, "NRRD 'byte skip' " + std::to_string(byte_skip) + " with gzip encoding is not supported (only 0)");

  bool detached_header = lower(fs::path(path).extension().string()) == ".nhdr";  // .nhdr: payload elsewhere
  if (fields.count("data file")) {
    const std::string& name = fields["data file"];  // detached payload file
    if (name.empty() || name.rfind("LIST", 0) == 0 || split_words(name).size() != 1)
      fail(path, "NRRD 'data file' '" + name + "' names several files; only one data file is supported");
    info.path = resolve_beside(path, name);
    info.header_bytes = 0;
  } else if (detached_header) {
    fail(path, "missing field 'data file' in the NRRD header (a detached .nhdr header must name its data file)");
  } else {
    if (!blank_line_seen)
      fail(path, "truncated NRRD file: no blank line ends the header, so there is no attached payload");
    info.path = path;
    info.header_bytes = header_end;
  }

  if (byte_skip == -1) {
    std::error_code error;                                     // file_size failure
    uintmax_t file_bytes = fs::file_size(info.path, error);    // size of the data file
    if (error) fail(info.path, "cannot open the data file: " + error.message());
    size_t expected = payload_bytes(info);                     // payload at the end of the file
    if (file_bytes < info.header_bytes + expected)
      fail(info.path, size_problem(info, expected, file_bytes - std::min<uintmax_t>(file_bytes, info.header_bytes)));
    info.header_bytes = file_bytes - expected;
  } else {
    info.header_bytes += size_t(byte_skip);
  }
  return info;
}

// Payload Reading

/*
 * read_raw_payload: the `expected` bytes after header_bytes, refusing a file
 * that holds fewer (truncated) or more (dims do not match the data).
 */
std::vector<unsigned char> read_raw_payload(const VolumeFileInfo& info, size_t expected) {
  std::error_code error;                                   // file_size failure
  uintmax_t file_bytes = fs::file_size(info.path, error);  // whole data file
  if (error) fail(info.path, "cannot open the data file: " + error.message());
  uint64_t available = file_bytes > info.header_bytes ? file_bytes - info.header_bytes : 0;  // payload bytes present
  if (available != expected) fail(info.path, size_problem(info, expected, available));

  std::unique_ptr<FILE, int (*)(FILE*)> file(std::fopen(info.path.c_str(), "rb"), &std::fclose);  // data file
  if (!file) fail(info.path, "cannot open the data file: " + std::string(std::strerror(errno)));
  if (fseeko(file.get(), off_t(info.header_bytes), SEEK_SET) != 0)
    fail(info.path, "cannot seek past the " + std::to_string(info.header_bytes) + "-byte header");
  std::vector<unsigned char> bytes(expected);  // payload
  size_t got = std::fread(bytes.data(), 1, expected, file.get());  // bytes actually read
  if (got != expected) fail(info.path, size_problem(info, expected, got) + " (read error)");
  return bytes;
}

/*
 * read_gzip_payload: inflates the gzip stream after header_bytes straight into
 * a buffer of `expected` bytes, reading the file in chunks. Concatenated gzip
 * members are one stream (as gzip -d treats them). Output beyond `expected` is
 * counted, not kept, so the message can say how big the payload really is.
 */
std::vector<unsigned char> read_gzip_payload(const VolumeFileInfo& info, size_t expected) {
  std::unique_ptr<FILE, int (*)(FILE*)> file(std::fopen(info.path.c_str(), "rb"), &std::fclose);  // data file
  if (!file) fail(info.path, "cannot open the data file: " + std::string(std::strerror(errno)));
  if (fseeko(file.get(), off_t(info.header_bytes), SEEK_SET) != 0)
    fail(info.path, "cannot seek past the " + std::to_string(info.header_bytes) + "-byte header");

  z_stream zs{};  // inflate state
  if (inflateInit2(&zs, 16 + MAX_WBITS) != Z_OK) fail(info.path, "cannot initialise zlib");  // 16+: gzip wrapper only
  std::unique_ptr<z_stream, int (*)(z_stream*)> zs_guard(&zs, &inflateEnd);                 // inflateEnd on exit

  std::vector<unsigned char> bytes(expected);            // decompressed payload
  std::vector<unsigned char> chunk(read_chunk_bytes);    // compressed input
  std::vector<unsigned char> spill(size_t(1) << 16);     // sink for output beyond `expected`
  size_t produced = 0;        // bytes written into `bytes`
  uint64_t extra = 0;         // bytes decompressed beyond `expected`
  bool member_ended = false;  // the last gzip member reached its end (CRC checked)
  int members = 0;            // gzip members finished
  while (extra <= max_counted_extra_bytes) {
    if (zs.avail_in == 0) {
      size_t got = std::fread(chunk.data(), 1, chunk.size(), file.get());  // compressed bytes read
      if (got == 0) break;
      zs.next_in = chunk.data();
      zs.avail_in = uInt(got);
    }
    if (member_ended) {  // more input after a finished member: the next member starts
      inflateReset(&zs);
      member_ended = false;
    }
    bool into_payload = produced < expected;  // still filling `bytes`, else counting surplus
    zs.next_out = into_payload ? bytes.data() + produced : spill.data();
    zs.avail_out = into_payload ? uInt(std::min<size_t>(expected - produced, UINT_MAX)) : uInt(spill.size());
    uInt room = zs.avail_out;        // output space offered to inflate
    int rc = inflate(&zs, Z_NO_FLUSH);  // zlib status
    size_t out = room - zs.avail_out;   // bytes inflate produced
    if (into_payload) produced += out;
    else extra += out;
    if (rc == Z_STREAM_END) {
      member_ended = true;
      ++members;
    } else if (rc == Z_BUF_ERROR) {
      continue;  // needs more input: the next pass reads it (or ends the loop at EOF)
    } else if (rc != Z_OK) {
      if (members > 0 && rc == Z_DATA_ERROR)
        fail(info.path, "bytes after the end of the gzip stream are not gzip data (zlib: " +
                            std::string(zs.msg ? zs.msg : "data error") + ")");
      fail(info.path, "corrupt or not gzip data (zlib: " + std::string(zs.msg ? zs.msg : "error") + ")");
    }
  }
  if (extra > 0) fail(info.path, size_problem(info, expected, expected + extra, extra > max_counted_extra_bytes));
  if (std::ferror(file.get())) fail(info.path, "read error in the gzip stream");
  if (!member_ended)
    fail(info.path, "truncated gzip stream: it stops after " + std::to_string(produced) + " of the expected " +
                        std::to_string(expected) + " bytes, before its end marker");
  if (produced < expected) fail(info.path, size_problem(info, expected, produced));
  return bytes;
}

/*
 * convert_scalars: `count` stored values of type T (byte-swapped when the file
 * order differs from the host's) into floats.
 */
template <typename T>
void convert_scalars(const unsigned char* bytes, size_t count, bool swap, float* out) {
  for (size_t i = 0; i < count; ++i) {
    unsigned char word[sizeof(T)];  // one stored value
    std::memcpy(word, bytes + i * sizeof(T), sizeof(T));
    if (swap) std::reverse(word, word + sizeof(T));
    T value;  // value in host order
    std::memcpy(&value, word, sizeof(T));
    out[i] = float(value);
  }
}

}  // namespace

// Volume Public Functions

/*
 * read_volume_info: chooses the reader by extension (.json, .nrrd, .nhdr),
 * else by the first byte ('{' or "NRRD").
 */
VolumeFileInfo read_volume_info(const std::string& path) {
  std::error_code error;  // exists failure
  if (!fs::is_regular_file(path, error)) fail(path, "no such volume file");
  std::string extension = lower(fs::path(path).extension().string());  // ".json", ".nrrd", ...
  if (extension == ".json") return read_json_info(path);
  if (extension == ".nrrd" || extension == ".nhdr") return read_nrrd_info(path);
  std::ifstream in(path, std::ios::binary);  // for sniffing
  char magic[4] = {0, 0, 0, 0};              // first bytes of the file
  in.read(magic, 4);
  if (std::memcmp(magic, "NRRD", 4) == 0) return read_nrrd_info(path);
  if (magic[0] == '{') return read_json_info(path);
  fail(path, "unknown volume file type '" + extension + "' (expected a .json sidecar, .nrrd or .nhdr)");
}

/*
 * load_volume: read_volume_info, then the payload, then volume_from_bytes.
 */
Volume load_volume(const std::string& path) {
  VolumeFileInfo info = read_volume_info(path);  // metadata, already checked
  size_t expected = payload_bytes(info);          // decompressed bytes the dims call for
  std::vector<unsigned char> bytes =
      info.gzip ? read_gzip_payload(info, expected) : read_raw_payload(info, expected);  // payload
  return volume_from_bytes(info, bytes);
}

/*
 * volume_from_bytes: checks dims, spacing and size, converts to float in
 * host order, refuses NaN and Inf (naming the first such voxel), and sets the
 * value range.
 */
Volume volume_from_bytes(const VolumeFileInfo& info, const std::vector<unsigned char>& bytes) {
  check_dims(info.path, dims64(info.dims));
  check_spacing(info.path, info.spacing, "spacing");
  size_t expected = payload_bytes(info);  // bytes the dims call for
  if (bytes.size() != expected) fail(info.path, size_problem(info, expected, bytes.size()));

  Volume v;  // result
  v.dims = info.dims;
  v.spacing = info.spacing;
  v.dtype = info.dtype;
  v.name = info.name;
  v.data.resize(v.voxel_count());
  bool swap = info.little_endian != host_is_little_endian();  // file order differs from the host's
  switch (info.dtype) {
    case ScalarType::u8: convert_scalars<uint8_t>(bytes.data(), v.data.size(), swap, v.data.data()); break;
    case ScalarType::u16: convert_scalars<uint16_t>(bytes.data(), v.data.size(), swap, v.data.data()); break;
    case ScalarType::i16: convert_scalars<int16_t>(bytes.data(), v.data.size(), swap, v.data.data()); break;
    case ScalarType::f32: convert_scalars<float>(bytes.data(), v.data.size(), swap, v.data.data()); break;
  }

  if (info.dtype == ScalarType::f32) {
    auto bad = std::find_if(v.data.begin(), v.data.end(), [](float f) { return !std::isfinite(f); });  // first non-finite
    if (bad != v.data.end()) {
      size_t i = size_t(bad - v.data.begin());                  // its index
      size_t x = i % size_t(v.dims[0]);                           // its x
      size_t y = (i / size_t(v.dims[0])) % size_t(v.dims[1]);     // its y
      size_t z = i / (size_t(v.dims[0]) * size_t(v.dims[1]));     // its z
      const char* what = std::isnan(*bad) ? "NaN" : (*bad > 0 ? "+Inf" : "-Inf");  // kind of bad value
      fail(info.path, std::string(what) + " voxel at (x, y, z) = (" + std::to_string(x) + ", " + std::to_string(y) +
                          ", " + std::to_string(z) + "); every voxel must be finite");
    }
  }
  update_value_range(v);
  return v;
}

}  // namespace sw
