// The small command-line framework of the `bla` tool: one file per subcommand registers
// itself with BLA_COMMAND; ArgParser gives every subcommand `--help`, typed options and one
// clear error line on bad input.
#pragma once

#include <map>
#include <nlohmann/json_fwd.hpp>
#include <stdexcept>
#include <string>
#include <vector>

namespace bla::tools {

// Bad command-line input: printed as one line, exit status 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class ArgParser {
 public:
  ArgParser(std::string command, std::string summary);

  // --name VALUE (default_value "" and required=false means optional with no default)
  ArgParser& option(const std::string& name, const std::string& value_name, const std::string& help,
                    const std::string& default_value = "", bool required = false);
  ArgParser& flag(const std::string& name, const std::string& help);
  ArgParser& positional(const std::string& name, const std::string& help, bool required = true);

  // Returns false when --help was asked (the help has been printed). Throws UsageError.
  bool parse(int argc, char** argv);

  bool has(const std::string& name) const;  // given on the command line (or flag set)
  std::string get(const std::string& name) const;
  long get_int(const std::string& name) const;
  double get_double(const std::string& name) const;
  std::vector<std::string> positionals() const { return positional_values_; }
  std::string help() const;

 private:
  struct Spec {
    std::string value_name, help, default_value;
    bool is_flag = false, required = false;
  };
  std::string command_, summary_;
  std::vector<std::string> order_;
  std::map<std::string, Spec> specs_;
  std::vector<std::pair<std::string, std::string>> positional_specs_;
  std::vector<bool> positional_required_;
  std::map<std::string, std::string> values_;
  std::vector<std::string> positional_values_;
};

// "1-9", "1,3,7-8" -> {1..9}, {1,3,7,8}; throws UsageError naming the bad part.
std::vector<int> parse_range_list(const std::string& text, int min_value, int max_value);

// "a,b,,c" -> {"a", "b", "c"} (empty items dropped).
std::vector<std::string> split_list(const std::string& text);

// Writes pretty JSON to `path` ("-" = stdout). Throws std::runtime_error naming the file.
void write_json_file(const nlohmann::json& j, const std::string& path);

using CommandFn = int (*)(int argc, char** argv);
struct CommandInfo {
  std::string name, summary;
  CommandFn run;
};
std::vector<CommandInfo>& command_registry();
struct CommandRegistrar {
  CommandRegistrar(const char* name, const char* summary, CommandFn fn);
};

}  // namespace bla::tools

#define BLA_COMMAND(ident, name, summary)                                           \
  static int ident(int argc, char** argv);                                          \
  static ::bla::tools::CommandRegistrar ident##_registrar(name, summary, &ident);   \
  static int ident(int argc, char** argv)
