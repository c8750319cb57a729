// dataset_catalog.cpp: resolving data set names in the data folders.
#include "protocol/dataset_catalog.h"

#include <algorithm>
#include <filesystem>

#include "protocol/protocol.h"

namespace sw {

namespace fs = std::filesystem;

namespace {
const char* const kExtensions[] = {".json", ".nrrd", ".nhdr"};  // header files a data set may have
}

std::string DatasetCatalog::resolve(const std::string& name) const {
  for (const std::string& dir : dirs)
    for (const char* ext : kExtensions) {
      fs::path p = fs::path(dir) / (name + ext);
      std::error_code ec;
      if (fs::is_regular_file(p, ec)) return p.string();
    }
  std::string known;
  for (const std::string& n : names()) known += (known.empty() ? "" : ", ") + n;
  throw ProtocolError("not_found", "dataset", "dataset: no data set named '" + name + "' (known: " + known + ")");
}

std::vector<std::string> DatasetCatalog::names() const {
  std::vector<std::string> out;
  for (const std::string& dir : dirs) {
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(dir, ec)) {
      const std::string ext = e.path().extension().string();
      if (std::find(std::begin(kExtensions), std::end(kExtensions), ext) == std::end(kExtensions)) continue;
      out.push_back(e.path().stem().string());
    }
  }
  std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

}  // namespace sw
