// Where the package's data (models/, urdf/) is at run time, so that an installed package
// finds its own share folder instead of the source tree it was built from. Looked for in
// this order:
//   1. $BLA_DRONE_SHARE, when set (a folder that lacks models/ or urdf/ is an error, not
//      skipped: an override that is ignored would hide a typo);
//   2. <prefix>/share/bla_drone beside the loaded libbla_common (<prefix>/lib/), i.e. the
//      install space, when it holds models/ and urdf/;
//   3. the source tree the library was compiled from (the devel space's data), unless
//      $BLA_DRONE_NO_SOURCE_FALLBACK is set to anything but "" or "0".
// Nothing is cached: a test or a tool may change the environment between calls.
#pragma once

#include <string>
#include <vector>

#include "bla_drone/common/error.h"

namespace bla::common {

inline constexpr const char* kShareEnv = "BLA_DRONE_SHARE";
inline constexpr const char* kNoSourceFallbackEnv = "BLA_DRONE_NO_SOURCE_FALLBACK";

enum class ShareOrigin { Environment, Installed, SourceTree };
const char* to_string(ShareOrigin origin);  // "BLA_DRONE_SHARE", "install space", "source tree"

struct PackageShare {
  std::string dir;
  ShareOrigin origin = ShareOrigin::SourceTree;
};

// The first place of the order above that holds the data. Throws CommonError naming every
// place looked at (and why each was not taken) when none does.
PackageShare find_package_share();
std::string package_share_dir();  // find_package_share().dir
std::string models_dir();         // <share>/models
std::string default_urdf_path();  // <share>/urdf/quadrotor.urdf

// `path` made absolute and normalised, as the manifests and metrics record file names (an
// empty path stays empty: a file there is none of).
std::string absolute_path(const std::string& path);

}  // namespace bla::common
