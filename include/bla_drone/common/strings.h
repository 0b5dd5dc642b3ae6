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
// Text from outside (an instruction, a label) made safe for one log line: bytes outside
// printable ASCII as \xNN (UTF-8 included, so a line never holds a broken sequence), cut
// after `max_bytes` of the input with "... (N bytes)" appended.
std::string excerpt(std::string_view text, std::size_t max_bytes = 80);

// The byte offset of the first sequence that is not well-formed UTF-8 (RFC 3629: no overlong
// forms, no surrogates, nothing past U+10FFFF, no truncated sequence), or npos.
std::size_t invalid_utf8_at(std::string_view text);

// JSON readers refuse documents nested deeper than this before parsing them: nlohmann parses
// any depth, but its dump() and copies recurse once per level, so 100,000 nested arrays (a
// 200 kB file) overflow the stack. Real files nest a few levels.
constexpr std::size_t kMaxJsonNesting = 256;
// The byte offset of the first '[' or '{' (outside strings) that opens level max_depth + 1,
// or npos when the text never nests that deep. A linear scan; malformed text is the
// parser's to report.
std::size_t json_nesting_beyond(std::string_view text, std::size_t max_depth = kMaxJsonNesting);

}  // namespace bla::common
