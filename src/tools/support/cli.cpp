#include "cli.h"

#include <algorithm>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bla_drone/common/files.h"

namespace bla::tools {

std::vector<std::string> split_list(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

ArgParser::ArgParser(std::string command, std::string summary)
    : command_(std::move(command)), summary_(std::move(summary)) {
  flag("help", "show this help and exit");
}

ArgParser& ArgParser::option(const std::string& name, const std::string& value_name,
                             const std::string& help, const std::string& default_value,
                             bool required) {
  specs_[name] = Spec{value_name, help, default_value, false, required};
  order_.push_back(name);
  return *this;
}

ArgParser& ArgParser::flag(const std::string& name, const std::string& help) {
  specs_[name] = Spec{"", help, "", true, false};
  order_.push_back(name);
  return *this;
}

ArgParser& ArgParser::positional(const std::string& name, const std::string& help, bool required) {
  positional_specs_.emplace_back(name, help);
  positional_required_.push_back(required);
  return *this;
}

std::string ArgParser::help() const {
  std::ostringstream out;
  out << "usage: bla " << command_;
  for (const auto& name : order_) {
    const Spec& s = specs_.at(name);
    if (name == "help") continue;
    std::string item = "--" + name + (s.is_flag ? "" : " " + s.value_name);
    out << ' ' << (s.required ? item : "[" + item + "]");
  }
  for (std::size_t i = 0; i < positional_specs_.size(); ++i)
    out << ' ' << (positional_required_[i] ? positional_specs_[i].first
                                           : "[" + positional_specs_[i].first + "]");
  out << "\n\n" << summary_ << "\n\n";
  for (const auto& [name, help] : positional_specs_) out << "  " << name << "\n      " << help << "\n";
  for (const auto& name : order_) {
    const Spec& s = specs_.at(name);
    out << "  --" << name << (s.is_flag ? "" : " " + s.value_name) << "\n      " << s.help;
    if (!s.default_value.empty()) out << " (default: " << s.default_value << ")";
    if (s.required) out << " (required)";
    out << "\n";
  }
  return out.str();
}

bool ArgParser::parse(int argc, char** argv) {
  for (int i = 1; i < argc; ++i) {
    std::string arg = argv[i];
    if (arg.size() > 2 && arg.compare(0, 2, "--") == 0) {
      std::string name = arg.substr(2), value;
      const auto eq = name.find('=');
      bool inline_value = eq != std::string::npos;
      if (inline_value) {
        value = name.substr(eq + 1);
        name = name.substr(0, eq);
      }
      auto it = specs_.find(name);
      if (it == specs_.end())
        throw UsageError("unknown option --" + name + " (see bla " + command_ + " --help)");
      if (it->second.is_flag) {
        if (inline_value) throw UsageError("--" + name + " takes no value");
        values_[name] = "1";
      } else {
        if (!inline_value) {
          if (i + 1 >= argc) throw UsageError("--" + name + " needs a value (" + it->second.value_name + ")");
          value = argv[++i];
        }
        values_[name] = value;
      }
      if (name == "help") {
        std::cout << help();
        return false;
      }
    } else if (arg == "-h") {
      std::cout << help();
      return false;
    } else {
      positional_values_.push_back(arg);
    }
  }
  for (const auto& name : order_)
    if (specs_[name].required && !values_.count(name))
      throw UsageError("missing --" + name + " " + specs_[name].value_name + " (see bla " + command_ + " --help)");
  std::size_t needed = std::count(positional_required_.begin(), positional_required_.end(), true);
  if (positional_values_.size() < needed)
    throw UsageError("missing " + positional_specs_[positional_values_.size()].first + " (see bla " +
                     command_ + " --help)");
  if (positional_values_.size() > positional_specs_.size())
    throw UsageError("unexpected argument '" + positional_values_[positional_specs_.size()] + "'");
  return true;
}

bool ArgParser::has(const std::string& name) const { return values_.count(name) > 0; }

std::string ArgParser::get(const std::string& name) const {
  auto it = values_.find(name);
  if (it != values_.end()) return it->second;
  auto spec = specs_.find(name);
  if (spec == specs_.end()) throw std::logic_error("option --" + name + " was never declared");
  return spec->second.default_value;
}

long ArgParser::get_int(const std::string& name) const {
  const std::string text = get(name);
  try {
    std::size_t used = 0;
    long v = std::stol(text, &used);
    if (used != text.size()) throw std::invalid_argument(text);
    return v;
  } catch (const std::exception&) {
    throw UsageError("--" + name + " expects an integer, got '" + text + "'");
  }
}

double ArgParser::get_double(const std::string& name) const {
  const std::string text = get(name);
  try {
    std::size_t used = 0;
    double v = std::stod(text, &used);
    if (used != text.size()) throw std::invalid_argument(text);
    return v;
  } catch (const std::exception&) {
    throw UsageError("--" + name + " expects a number, got '" + text + "'");
  }
}

std::vector<int> parse_range_list(const std::string& text, int min_value, int max_value) {
  std::vector<int> out;
  std::stringstream ss(text);
  std::string part;
  auto to_int = [&](const std::string& s) {
    try {
      std::size_t used = 0;
      int v = std::stoi(s, &used);
      if (used != s.size()) throw std::invalid_argument(s);
      return v;
    } catch (const std::exception&) {
      throw UsageError("'" + s + "' in '" + text + "' is not a number");
    }
  };
  while (std::getline(ss, part, ',')) {
    if (part.empty()) throw UsageError("empty item in list '" + text + "'");
    const auto dash = part.find('-', 1);
    int lo = 0, hi = 0;
    if (dash == std::string::npos) {
      lo = hi = to_int(part);
    } else {
      lo = to_int(part.substr(0, dash));
      hi = to_int(part.substr(dash + 1));
    }
    if (lo > hi) throw UsageError("range '" + part + "' runs backwards");
    if (lo < min_value || hi > max_value)
      throw UsageError("'" + part + "' is outside " + std::to_string(min_value) + "-" +
                       std::to_string(max_value));
    for (int v = lo; v <= hi; ++v)
      if (std::find(out.begin(), out.end(), v) == out.end()) out.push_back(v);
  }
  if (out.empty()) throw UsageError("empty list '" + text + "'");
  return out;
}

void write_json_file(const nlohmann::json& j, const std::string& path) {
  if (path == "-") {
    std::cout << j.dump(2) << "\n";
    return;
  }
  bla::common::write_file<std::runtime_error>(path, j.dump(2) + "\n");
}

std::vector<CommandInfo>& command_registry() {
  static std::vector<CommandInfo> registry;
  return registry;
}

CommandRegistrar::CommandRegistrar(const char* name, const char* summary, CommandFn fn) {
  command_registry().push_back({name, summary, fn});
}

}  // namespace bla::tools
