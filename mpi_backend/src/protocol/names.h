// names.h: the wire names of the protocol's own enums (request types, quality modes, reply image formats), one
// C++ list each, in the order of their enum in proto/schema/request.json. The other registries a request names
// are beside what they name: partition_method_choices() (partition/select.cpp), composite_strategy_names()
// (composite/select.cpp), blend_mode_names() (render/blend.cpp), tf_domain_names() (transfer/). names_test.cpp
// checks every one against the schema's enum, and that every enum of the schema has its registry.
#pragma once

#include <string>
#include <vector>

#include "io/image_io.h"

namespace sw {

enum class RequestType { render, ping, status, load, unload, shutdown };  // unload: drop a (deleted) data set
enum class QualityMode { still, interactive };  // interactive: a frame while the user drags (cheaper settings)

// Each registry lists its names in enum order (the schema's); each *_from_name throws std::invalid_argument
// "unknown <what> '<name>' (one of: <the names>)".
const std::vector<std::string>& request_type_names();
const char* request_type_name(RequestType t);
RequestType request_type_from_name(const std::string& name);

const std::vector<std::string>& quality_mode_names();
const char* quality_mode_name(QualityMode m);
QualityMode quality_mode_from_name(const std::string& name);

// The encodings of a reply's image: png, jpeg, webp, raw (RGBA8), float (RGBA float32). ImageFormat::tiff_float
// is a file swrender writes, never a reply: format_wire_name gives it "tiff", and no wire name maps to it.
const std::vector<std::string>& image_format_names();
const char* format_wire_name(ImageFormat f);
ImageFormat image_format_from_name(const std::string& name);

// "a, b, c": a registry in an error message or a --help text.
std::string joined_names(const std::vector<std::string>& names);
// `name` when it is one of `names`; else throws std::invalid_argument "unknown <what> '<name>' (one of: ...)".
const std::string& checked_name(const std::string& name, const std::vector<std::string>& names, const char* what);

}  // namespace sw
