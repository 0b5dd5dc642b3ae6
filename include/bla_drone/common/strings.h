// The string helpers every parser needs (instructions, channel lists, source names, CLI
// lists): ASCII only, locale-free, so that parsing does not change with the environment.
#pragma once

#include <string>
#include <string_view>
#include <vector>

namespace bla::common {

// Without leading and trailing ASCII white space.
std::string trim(std::string_view s);
// ASCII letters lowered, every other byte (UTF-8 included) unchanged.
std::string lower_ascii(std::string_view s);
// The pieces between the separators, each trimmed; empty pieces dropped.
std::vector<std::string> split(std::string_view s, char separator);
std::string join(const std::vector<std::string>& items, std::string_view separator);

}  // namespace bla::common
