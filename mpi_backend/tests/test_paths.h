// test_paths.h: where tests find the repository and the shared data sets.
#pragma once
#include <string>

namespace sw::test {
inline std::string source_dir() { return SW_SOURCE_DIR; }             // repository root
inline std::string shared_data() { return SW_SHARED_DATA; }           // ../shared/data
inline std::string bundled_dataset() { return source_dir() + "/data/cthead.json"; }
}  // namespace sw::test
