// select.cpp: the one place that maps a partition method's name to its function.
#include <stdexcept>

#include "partition/methods.h"

namespace sw {

namespace {

struct MethodEntry {
  const char* name;  // name on the command line and the wire
  PartitionFn build; // the method
};

const MethodEntry kMethods[] = {
    {"slice", partition_slice},
    {"volume", partition_volume},
    {"sheared", partition_sheared},
    {"1d", partition_1d},
    {"2d", partition_2d},
    {"1d-balanced", partition_1d_balanced},
    {"2d-balanced", partition_2d_balanced},
};

std::string method_list() {
  std::string s;  // "slice, volume, ..."
  for (const MethodEntry& e : kMethods) s += (s.empty() ? "" : ", ") + std::string(e.name);
  return s;
}

}  // namespace

std::vector<std::string> partition_method_names() {
  std::vector<std::string> names;
  for (const MethodEntry& e : kMethods) names.push_back(e.name);
  return names;
}

const char* const kAutoMethod = "auto";

std::vector<std::string> partition_method_choices() {
  std::vector<std::string> names = partition_method_names();
  names.push_back(kAutoMethod);
  return names;
}

PartitionMethod PartitionMethod::create(const std::string& name) {
  for (const MethodEntry& e : kMethods)
    if (name == e.name) return PartitionMethod{e.name, e.build};
  throw std::invalid_argument("unknown partition method \"" + name + "\" (valid methods: " + method_list() + ")");
}

Partition PartitionMethod::operator()(const ViewFactorization& f, const PartitionOptions& o) const {
  if (o.ranks < 1) throw std::invalid_argument("partition: ranks must be >= 1, got " + std::to_string(o.ranks));
  if (f.ni < 1 || f.nj < 1 || f.nk < 1) throw std::invalid_argument("partition: the volume has no voxels");
  if (o.grid && (o.grid->rows < 1 || o.grid->cols < 1 || o.grid->rows * o.grid->cols != o.ranks))
    throw std::invalid_argument("partition: grid " + std::to_string(o.grid->rows) + "x" +
                                std::to_string(o.grid->cols) + " does not multiply to " +
                                std::to_string(o.ranks) + " ranks");
  return build(f, o);
}

Partition make_partition(const std::string& method, const ViewFactorization& f, const PartitionOptions& o) {
  return PartitionMethod::create(method)(f, o);
}

}  // namespace sw
