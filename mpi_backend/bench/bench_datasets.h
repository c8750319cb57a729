// bench_datasets.h: the transfer-function preset each shared data set is benchmarked with.
#pragma once

#include <string>
#include <utility>

namespace sw::bench {

// Data set name (file <data>/<name>.json) -> preset; linear-grey for any other.
inline std::string preset_for(const std::string& dataset) {
  static const std::pair<const char*, const char*> kMap[] = {
      {"mrbrain", "mr-brain"}, {"engine", "engine"}, {"cthead", "ct-bone"}, {"aneurism", "aneurism-vessels"}};
  for (const auto& [d, p] : kMap)
    if (dataset == d) return p;
  return "linear-grey";
}

}  // namespace sw::bench
