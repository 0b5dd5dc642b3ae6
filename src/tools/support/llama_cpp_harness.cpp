#include "llama_cpp_harness.h"

#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>

namespace fs = std::filesystem;

namespace bla::tools {

namespace {

std::string shell_quote(const std::string& s) {
  std::string q = "'";
  for (char c : s) {
    if (c == '\'') q += "'\\''";
    else q += c;
  }
  return q + "'";
}

}  // namespace

std::string find_llama_cpp_dir(std::string* why_not) {
  std::string dir;
  if (const char* d = std::getenv("BLA_LLAMA_CPP_DIR"); d && *d) {
    dir = d;
  } else if (const char* h = std::getenv("HOME"); h && *h) {
    dir = std::string(h) + "/.cache/bla_drone/llama_cpp";
  } else {
    if (why_not) *why_not = "neither BLA_LLAMA_CPP_DIR nor HOME is set";
    return "";
  }
  if (!fs::exists(fs::path(dir) / "node_modules" / "node-llama-cpp" / "package.json")) {
    if (why_not) *why_not = "node-llama-cpp is not installed in " + dir + " (run scripts/install_llama_cpp)";
    return "";
  }
  if (std::system("node --version >/dev/null 2>&1") != 0) {
    if (why_not) *why_not = "node is not on PATH";
    return "";
  }
  return dir;
}

std::string run_llama_cpp_harness(const std::string& script, const std::vector<std::string>& args,
                                  const std::string& dir) {
  const std::string err_file = (fs::temp_directory_path() /
                                ("bla_llama_cpp_" + std::to_string(::getpid()) + ".err")).string();
  std::string cmd = "BLA_LLAMA_CPP_DIR=" + shell_quote(dir) + " node " + shell_quote(script);
  for (const auto& a : args) cmd += " " + shell_quote(a);
  cmd += " 2>" + shell_quote(err_file);
  FILE* pipe = ::popen(cmd.c_str(), "r");
  if (!pipe) throw LlamaCppError(script + ": cannot start node");
  std::string out;
  char buf[65536];
  std::size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, pipe)) > 0) out.append(buf, n);
  const int status = ::pclose(pipe);
  std::string err;
  {
    std::ifstream e(err_file);
    std::string line;
    while (std::getline(e, line))
      if (!line.empty()) err = line;  // the last non-empty line says why
  }
  std::remove(err_file.c_str());
  if (status != 0)
    throw LlamaCppError(script + ": llama.cpp harness failed (status " + std::to_string(status) + ")" +
                  (err.empty() ? std::string() : ": " + err));
  return out;
}

}  // namespace bla::tools
