#include "bla_drone/common/paths.h"

#include <dlfcn.h>

#include <cstdlib>
#include <filesystem>
#include <optional>
#include <string>
#include <system_error>
#include <vector>

#include "bla_drone/common/strings.h"

namespace fs = std::filesystem;

namespace bla::common {

namespace {

// Any object of this library: dladdr on its address names the file it was loaded from.
const char kLibraryAnchor = 0;

bool holds_data(const fs::path& dir) {
  std::error_code ec;
  return fs::is_directory(dir / "models", ec) && fs::is_directory(dir / "urdf", ec);
}

std::string env_or_empty(const char* name) {
  const char* value = std::getenv(name);
  return value ? value : "";
}

// <prefix>/share/bla_drone for the <prefix>/lib/libbla_common.so that holds this code, or
// nullopt (with the reason) when the loader cannot say where that is.
std::optional<fs::path> installed_share(std::string& why) {
  Dl_info info{};
  if (dladdr(static_cast<const void*>(&kLibraryAnchor), &info) == 0 || !info.dli_fname || !*info.dli_fname) {
    why = "the loader does not name the file of libbla_common";
    return std::nullopt;
  }
  std::error_code ec;
  const fs::path library = fs::absolute(info.dli_fname, ec);
  if (ec) {
    why = std::string(info.dli_fname) + ": " + ec.message();
    return std::nullopt;
  }
  why = "beside " + library.string();
  return (library.parent_path().parent_path() / "share" / "bla_drone").lexically_normal();
}

bool source_fallback_disabled() {
  const std::string v = trim(env_or_empty(kNoSourceFallbackEnv));
  return !v.empty() && v != "0";
}

}  // namespace

const char* to_string(ShareOrigin origin) {
  switch (origin) {
    case ShareOrigin::Environment:
      return kShareEnv;
    case ShareOrigin::Installed:
      return "install space";
    case ShareOrigin::SourceTree:
      return "source tree";
  }
  return "?";
}

PackageShare find_package_share() {
  const std::string override_dir = env_or_empty(kShareEnv);
  if (!override_dir.empty()) {
    if (!holds_data(override_dir))
      throw CommonError(std::string(kShareEnv) + "=" + override_dir +
                        ": not bla_drone's share folder (it needs models/ and urdf/)");
    return {override_dir, ShareOrigin::Environment};
  }
  std::vector<std::string> looked{std::string(kShareEnv) + " (unset)"};

  std::string why;
  if (const std::optional<fs::path> installed = installed_share(why)) {
    if (holds_data(*installed)) return {installed->string(), ShareOrigin::Installed};
    looked.push_back(installed->string() + " (" + why + "; no models/ and urdf/ there)");
  } else {
    looked.push_back("the install space (" + why + ")");
  }

  const std::string source = BLA_SOURCE_SHARE;
  if (source_fallback_disabled()) {
    looked.push_back(source + " (source tree; skipped: " + kNoSourceFallbackEnv + " is set)");
  } else {
    if (holds_data(source)) return {source, ShareOrigin::SourceTree};
    looked.push_back(source + " (source tree; no models/ and urdf/ there)");
  }
  throw CommonError("bla_drone's data (models/, urdf/) not found; looked at: " + join(looked, ", ") + ". Set " +
                    kShareEnv + " to the package's share folder.");
}

std::string package_share_dir() { return find_package_share().dir; }

std::string models_dir() { return (fs::path(package_share_dir()) / "models").string(); }

std::string default_urdf_path() { return (fs::path(package_share_dir()) / "urdf" / "quadrotor.urdf").string(); }

std::string absolute_path(const std::string& path) {
  return path.empty() ? path : std::filesystem::absolute(path).lexically_normal().string();
}

}  // namespace bla::common
