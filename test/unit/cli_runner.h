// Runs the `bla` tool as a user would (a child process, stdout and stderr together) for the
// command-line tests.
#pragma once

#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <string>

namespace bla::test {

struct RunResult {
  int status = -1;
  std::string output;  // stdout and stderr together
};

// `arguments` go through the shell after the path of the tool (BLA_TOOL).
inline RunResult run_bla(const std::string& arguments) {
  const std::string command = std::string(BLA_TOOL) + " " + arguments + " 2>&1";
  RunResult r;
  FILE* pipe = popen(command.c_str(), "r");
  if (!pipe) return r;
  std::array<char, 4096> buffer{};
  std::size_t n = 0;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) r.output.append(buffer.data(), n);
  const int raw = pclose(pipe);
  r.status = WIFEXITED(raw) ? WEXITSTATUS(raw) : -1;
  return r;
}

inline int count_lines(const std::string& s) {
  int n = 0;
  for (char c : s) n += c == '\n';
  return n;
}

}  // namespace bla::test
