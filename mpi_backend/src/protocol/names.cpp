// names.cpp: the protocol's name registries: one table of (wire name, enum value) per concept.
#include "protocol/names.h"

#include <stdexcept>
#include <utility>

namespace sw {

namespace {

template <class E>
using NameTable = std::vector<std::pair<std::string, E>>;  // (wire name, value), in the schema's order

const NameTable<RequestType>& request_types() {
  static const NameTable<RequestType> t = {{"render", RequestType::render}, {"ping", RequestType::ping},
                                           {"status", RequestType::status}, {"load", RequestType::load},
                                           {"unload", RequestType::unload}, {"shutdown", RequestType::shutdown}};
  return t;
}

const NameTable<QualityMode>& quality_modes() {
  static const NameTable<QualityMode> t = {{"still", QualityMode::still}, {"interactive", QualityMode::interactive}};
  return t;
}

const NameTable<ImageFormat>& image_formats() {
  static const NameTable<ImageFormat> t = {{"png", ImageFormat::png}, {"jpeg", ImageFormat::jpeg},
                                           {"webp", ImageFormat::webp}, {"raw", ImageFormat::raw_rgba8},
                                           {"float", ImageFormat::raw_float}};
  return t;
}

template <class E>
std::vector<std::string> names_of(const NameTable<E>& table) {
  std::vector<std::string> names;
  for (const auto& entry : table) names.push_back(entry.first);
  return names;
}

// The wire name of `value`, or nullptr when the table has none.
template <class E>
const char* name_in(const NameTable<E>& table, E value) {
  for (const auto& entry : table)
    if (entry.second == value) return entry.first.c_str();
  return nullptr;
}

template <class E>
E value_in(const NameTable<E>& table, const std::string& name, const char* what) {
  for (const auto& entry : table)
    if (entry.first == name) return entry.second;
  checked_name(name, names_of(table), what);  // throws
  throw std::logic_error("unreachable");
}

}  // namespace

std::string joined_names(const std::vector<std::string>& names) {
  std::string s;
  for (const std::string& n : names) s += (s.empty() ? "" : ", ") + n;
  return s;
}

const std::string& checked_name(const std::string& name, const std::vector<std::string>& names, const char* what) {
  for (const std::string& n : names)
    if (n == name) return name;
  throw std::invalid_argument("unknown " + std::string(what) + " '" + name + "' (one of: " + joined_names(names) + ")");
}

const std::vector<std::string>& request_type_names() {
  static const std::vector<std::string> names = names_of(request_types());
  return names;
}
const char* request_type_name(RequestType t) { return name_in(request_types(), t); }
RequestType request_type_from_name(const std::string& name) { return value_in(request_types(), name, "type"); }

const std::vector<std::string>& quality_mode_names() {
  static const std::vector<std::string> names = names_of(quality_modes());
  return names;
}
const char* quality_mode_name(QualityMode m) { return name_in(quality_modes(), m); }
QualityMode quality_mode_from_name(const std::string& name) { return value_in(quality_modes(), name, "quality mode"); }

const std::vector<std::string>& image_format_names() {
  static const std::vector<std::string> names = names_of(image_formats());
  return names;
}
const char* format_wire_name(ImageFormat f) {
  const char* name = name_in(image_formats(), f);
  return name ? name : "tiff";  // tiff_float: swrender's float file
}
ImageFormat image_format_from_name(const std::string& name) { return value_in(image_formats(), name, "format"); }

}  // namespace sw
