// `bla`: the command-line tool of bla_drone. Each subcommand lives in its own file and
// registers itself (see cli.h).
#include <algorithm>
#include <cstring>
#include <iostream>
#include <string>

#include "bla_drone/eeg/recording.h"
#include "support/cli.h"

namespace {

void print_usage(std::ostream& out) {
  auto commands = bla::tools::command_registry();
  std::sort(commands.begin(), commands.end(),
            [](const auto& a, const auto& b) { return a.name < b.name; });
  out << "usage: bla COMMAND [options]   (bla COMMAND --help for details)\n\ncommands:\n";
  for (const auto& c : commands) {
    out << "  " << c.name << std::string(c.name.size() < 16 ? 16 - c.name.size() : 1, ' ')
        << c.summary << "\n";
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2 || !std::strcmp(argv[1], "--help") || !std::strcmp(argv[1], "-h") ||
      !std::strcmp(argv[1], "help")) {
    print_usage(std::cout);
    return argc < 2 ? 2 : 0;
  }
  const std::string name = argv[1];
  for (const auto& c : bla::tools::command_registry()) {
    if (c.name != name) continue;
    try {
      return c.run(argc - 1, argv + 1);
    } catch (const bla::tools::UsageError& e) {
      std::cerr << "bla " << name << ": " << e.what() << "\n";
      return 2;
    } catch (const std::exception& e) {
      std::cerr << "bla " << name << ": error: " << e.what() << "\n";
      return 1;
    }
  }
  std::cerr << "bla: unknown command '" << name << "' (bla --help lists them)\n";
  return 2;
}
