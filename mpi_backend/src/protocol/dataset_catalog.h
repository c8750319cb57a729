// dataset_catalog.h: data set names -> files in the pool's data folders.
#pragma once

#include <string>
#include <vector>

namespace sw {

// DatasetCatalog Definition: NAME resolves to DIR/NAME.json (raw + sidecar) or
// DIR/NAME.nrrd / DIR/NAME.nhdr in the first data folder that has it.
struct DatasetCatalog {
  std::vector<std::string> dirs;  // data folders, searched in order

  // Path of the data set's header file; throws ProtocolError(not_found, "dataset").
  std::string resolve(const std::string& name) const;
  // Every data set name found, sorted.
  std::vector<std::string> names() const;
};

}  // namespace sw
