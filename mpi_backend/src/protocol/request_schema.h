// request_schema.h: proto/schema/request.json, embedded at build time, and the limits the request parser
// takes from it. The schema is the one statement of the protocol's limits: the server reads the same file
// (server/app/request_schema.py), so a limit is changed in one place and both sides refuse the same requests.
#pragma once

#include <cstddef>
#include <string>

#include <nlohmann/json.hpp>

namespace sw {

// A numeric range read from a schema node's minimum / exclusiveMinimum / maximum / exclusiveMaximum.
struct SchemaRange {
  double lo = -1e308, hi = 1e308;       // bounds (the widest double when the schema gives none)
  bool lo_open = false, hi_open = false;  // exclusive bounds
  bool contains(double v) const { return (lo_open ? v > lo : v >= lo) && (hi_open ? v < hi : v <= hi); }
  std::string text() const;              // "[0.001, 1000]", "(0, 1]"
};

// The whole schema, parsed once.
const nlohmann::json& request_schema();

// The schema node of a request field by its dotted protocol path ("view.zoom", "grid[]" for the items of an
// array, "transfer_function.opacity" inside the inline form); local "$ref"s are followed. Throws
// std::out_of_range for a path the schema does not describe (a programming error: the tests parse every field).
const nlohmann::json& schema_node(const std::string& field);
SchemaRange schema_range(const std::string& field);
// maxLength (strings) or maxItems (arrays) of a field.
std::size_t schema_max_size(const std::string& field);

// Request Limits: the schema's statements the parser checks, gathered once.
struct RequestLimits {
  int max_depth;                      // deepest JSON nesting (the header object is level 1)
  std::size_t dataset_name_max;       // characters of a data set name
  std::string dataset_name_pattern;   // ECMAScript pattern a data set name must match
  std::size_t id_max;                 // characters of a string id
  std::size_t preset_name_max;        // characters of a transfer function preset name
};
const RequestLimits& request_limits();

// Whether `name` is a data set name by the schema's rule (length first, so the pattern never runs on a long
// string); the message of the refusal, or an empty string.
std::string dataset_name_error(const std::string& name);

}  // namespace sw
