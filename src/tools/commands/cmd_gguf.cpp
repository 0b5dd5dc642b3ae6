// `bla export-gguf`: writes a Qwen3 model folder as a GGUF file llama.cpp can run.
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iomanip>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "bla_drone/lm/gguf.h"
#include "support/cli.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::string mib(std::uint64_t bytes) {
  std::ostringstream s;
  s << std::fixed << std::setprecision(1) << static_cast<double>(bytes) / (1024.0 * 1024.0) << " MiB";
  return s.str();
}

}  // namespace

BLA_COMMAND(run_export_gguf, "export-gguf", "write a Qwen3 model folder as GGUF (llama.cpp) in f32, f16, bf16 or q8_0") {
  bla::tools::ArgParser args("export-gguf",
                             "Writes the model in DIR (config.json + safetensors) and its tokenizer.json as a\n"
                             "GGUF v3 file for llama.cpp. Norm weights stay F32; q8_0 blocks are the runtime's\n"
                             "own 8-bit quantisation, byte for byte.");
  args.option("model", "DIR", "model folder (config.json, model.safetensors or a sharded index)", "", true)
      .option("tokenizer", "FILE", "tokenizer.json (default DIR/tokenizer.json)")
      .option("out", "FILE", "output .gguf file", "", true)
      .option("type", "TYPE", "tensor type: f32, f16, bf16 or q8_0", "f16")
      .option("name", "NAME", "general.name (default: the folder's name)")
      .option("json", "FILE", "write the summary as JSON");
  if (!args.parse(argc, argv)) return 0;
  bla::lm::GgufExportOptions options;
  try {
    options.type = bla::lm::gguf_file_type_from_string(args.get("type"));
  } catch (const bla::lm::LmError& e) {
    throw bla::tools::UsageError(std::string("--type: ") + e.what());
  }
  const std::string model = args.get("model");
  const std::string tokenizer =
      args.has("tokenizer") ? args.get("tokenizer") : (fs::path(model) / "tokenizer.json").string();
  if (args.has("name")) options.name = args.get("name");
  options.progress = [](const std::string& group, int tensors, std::uint64_t bytes) {
    std::cout << "  " << std::left << std::setw(12) << group << std::right << std::setw(3) << tensors
              << " tensor(s) " << std::setw(12) << mib(bytes) << std::endl;
  };
  std::cout << "bla export-gguf: " << model << " -> " << args.get("out") << " (" << bla::lm::to_string(options.type)
            << ")" << std::endl;
  const auto t0 = std::chrono::steady_clock::now();
  const auto s = bla::lm::export_gguf(model, tokenizer, args.get("out"), options);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::cout << "wrote " << s.path << ": " << mib(s.file_bytes) << ", " << s.tensors << " tensors ("
            << mib(s.tensor_bytes) << " of data), " << s.metadata_keys << " metadata keys, " << s.vocab_tokens
            << " tokens (" << s.padded_tokens << " padding), " << std::fixed << std::setprecision(1) << secs << " s"
            << std::endl;
  if (args.has("json"))
    bla::tools::write_json_file(json{{"model", model},
                                     {"tokenizer", tokenizer},
                                     {"out", s.path},
                                     {"type", bla::lm::to_string(options.type)},
                                     {"file_bytes", s.file_bytes},
                                     {"tensor_bytes", s.tensor_bytes},
                                     {"tensors", s.tensors},
                                     {"metadata_keys", s.metadata_keys},
                                     {"vocab_tokens", s.vocab_tokens},
                                     {"padded_tokens", s.padded_tokens},
                                     {"seconds", secs}},
                                args.get("json"));
  return 0;
}
