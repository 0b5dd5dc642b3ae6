// Whole-file reads and writes with errors that name the file, in the error type of the
// library that asks (read_file<LmError>(path)), so every reader reports a missing or
// unreadable file the same way: "<path>: cannot open (<hint>)".
#pragma once

#include <optional>
#include <string>
#include <string_view>

#include "bla_drone/common/error.h"

namespace bla::common {

// The file's bytes, or nullopt with `why` ("cannot open: No such file or directory",
// "read error at byte 4096").
std::optional<std::string> try_read_file(const std::string& path, std::string& why);
// Writes `content` to path + ".tmp" and renames it over `path`, so that a reader never sees
// half a file; false with `why` on failure (the temporary is removed).
bool try_write_file(const std::string& path, std::string_view content, std::string& why);

// Throws ErrorT("<path>: <why>[ (<hint>)]").
template <class ErrorT = CommonError>
std::string read_file(const std::string& path, const std::string& hint = "") {
  std::string why;
  std::optional<std::string> text = try_read_file(path, why);
  if (!text) throw ErrorT(path + ": " + why + (hint.empty() ? "" : " (" + hint + ")"));
  return std::move(*text);
}

template <class ErrorT = CommonError>
void write_file(const std::string& path, std::string_view content) {
  std::string why;
  if (!try_write_file(path, content, why)) throw ErrorT(path + ": " + why);
}

}  // namespace bla::common
