// `bla tokenize` and `bla generate`: the byte-level BPE tokenizer and greedy Qwen3
// generation from the command line, with caller embeddings spliced into the prompt (as the
// BLA brain tokens are) and logits restricted to an allowed token set.
#include <algorithm>
#include <chrono>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/qwen3.h"
#include "bla_drone/lm/tokenizer.h"
#include "support/cli.h"

using nlohmann::json;
namespace io = bla::io;
namespace lm = bla::lm;
namespace tools = bla::tools;

namespace {

// "1 2 3", "1,2,3" or "1, 2, 3" -> ids; throws UsageError naming the option and the item.
std::vector<std::int32_t> parse_ids(const std::string& text, const std::string& option) {
  std::vector<std::int32_t> ids;
  std::string item;
  auto flush = [&] {
    if (item.empty()) return;
    std::size_t used = 0;
    long long v = -1;
    try {
      v = std::stoll(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != item.size() || v < 0 || v > 2147483647LL)
      throw tools::UsageError(option + ": '" + item + "' is not a token id");
    ids.push_back(static_cast<std::int32_t>(v));
    item.clear();
  };
  for (char c : text) {
    if (c == ',' || c == ' ' || c == '\t' || c == '\n') {
      flush();
    } else {
      item.push_back(c);
    }
  }
  flush();
  if (ids.empty()) throw tools::UsageError(option + ": no token ids in '" + text + "'");
  return ids;
}

std::string join_ids(const std::vector<std::int32_t>& ids) {
  std::ostringstream out;
  for (std::size_t i = 0; i < ids.size(); ++i) out << (i ? " " : "") << ids[i];
  return out.str();
}

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

BLA_COMMAND(cmd_tokenize, "tokenize", "encode text to token ids, or decode ids to text") {
  tools::ArgParser args("tokenize",
                        "Encodes TEXT with a Hugging Face tokenizer.json and prints the ids, or "
                        "with --decode prints the text of IDS (\"1 2 3\" or \"1,2,3\").");
  args.option("tokenizer", "FILE", "tokenizer.json", "", true)
      .flag("decode", "decode IDS to text instead of encoding")
      .flag("no-special",
            "encode: special added tokens in TEXT are plain text; decode: drop special tokens")
      .option("json", "FILE", "also write {ids, tokens} (encode) or {ids, text} (decode); - = stdout")
      .positional("TEXT|IDS", "the text to encode, or the ids to decode");
  if (!args.parse(argc, argv)) return 0;
  const lm::Tokenizer tok = lm::Tokenizer::from_file(args.get("tokenizer"));
  const std::string input = args.positionals().at(0);
  const bool special = !args.has("no-special");
  json j;
  if (args.has("decode")) {
    const std::vector<std::int32_t> ids = parse_ids(input, "IDS");
    const std::string text = tok.decode(ids, !special);
    std::cout << text << "\n";
    j = {{"ids", ids}, {"text", text}};
  } else {
    const std::vector<std::int32_t> ids = tok.encode(input, special);
    std::vector<std::string> tokens;
    for (std::int32_t id : ids) tokens.push_back(tok.token(id));
    std::cout << join_ids(ids) << "\n";
    j = {{"ids", ids}, {"tokens", tokens}};
  }
  if (args.has("json")) tools::write_json_file(j, args.get("json"));
  return 0;
}

BLA_COMMAND(cmd_generate, "generate", "greedy continuation of a prompt with a Qwen3 model") {
  tools::ArgParser args(
      "generate",
      "Loads a Qwen3-architecture model (config.json + safetensors) and continues the prompt "
      "greedily for --steps tokens. --embeddings splices input embedding rows (a safetensors "
      "file holding one 2-D F32 tensor [rows, hidden], named \"embeddings\" when it holds "
      "several) before the --at-th prompt token. --allowed restricts every choice to those ids.");
  args.option("model", "DIR", "model folder: config.json and model.safetensors (or a sharded index)", "", true)
      .option("prompt", "TEXT", "prompt text (encoded with --tokenizer)")
      .option("ids", "IDS", "prompt token ids instead of text (\"1 2 3\" or \"1,2,3\")")
      .option("tokenizer", "FILE", "tokenizer.json", "DIR/tokenizer.json")
      .option("embeddings", "FILE", "safetensors file of embedding rows [rows, hidden] to splice in")
      .option("at", "POS", "prompt token index the embeddings are inserted before", "0")
      .option("allowed", "IDS", "choose only among these ids (\"5,9,20\")")
      .option("steps", "N", "tokens to generate", "3")
      .option("format", "FMT", "weight storage: f32, bf16 or q8", "f32")
      .option("threads", "N", "threads (0: all hardware threads)", "0")
      .option("json", "FILE", "write prompt, positions, tokens, per-step logits and timing; - = stdout");
  if (!args.parse(argc, argv)) return 0;

  if (args.has("prompt") == args.has("ids"))
    throw tools::UsageError("give exactly one of --prompt TEXT and --ids IDS");
  if (args.has("at") && !args.has("embeddings")) throw tools::UsageError("--at needs --embeddings");
  const long steps = args.get_int("steps");
  if (steps < 0 || steps > 100000) throw tools::UsageError("--steps must be 0..100000, got " + args.get("steps"));
  const long threads = args.get_int("threads");
  if (threads < 0 || threads > 1024) throw tools::UsageError("--threads must be 0..1024, got " + args.get("threads"));
  lm::RuntimeOptions options;
  try {
    options.format = lm::weight_format_from_string(args.get("format"));
  } catch (const lm::LmError&) {
    throw tools::UsageError("--format must be f32, bf16 or q8, got '" + args.get("format") + "'");
  }
  options.threads = static_cast<int>(threads);
  std::vector<std::int32_t> allowed;
  if (args.has("allowed")) allowed = parse_ids(args.get("allowed"), "--allowed");

  const std::string dir = args.get("model");
  const bool explicit_tokenizer = args.has("tokenizer");
  const std::string tokenizer_path =
      explicit_tokenizer ? args.get("tokenizer") : (std::filesystem::path(dir) / "tokenizer.json").string();
  // The tokenizer is needed for --prompt; with --ids it only decodes the output, so a
  // model folder without one still runs (text is then left out).
  std::unique_ptr<lm::Tokenizer> tok;
  if (args.has("prompt") || explicit_tokenizer || std::filesystem::exists(tokenizer_path))
    tok = std::make_unique<lm::Tokenizer>(lm::Tokenizer::from_file(tokenizer_path));

  const auto t_load = std::chrono::steady_clock::now();
  const auto model = lm::Qwen3Model::load(dir, options);
  const double load_ms = ms_since(t_load);
  const lm::Qwen3Config& config = model->config();

  const std::vector<std::int32_t> ids =
      args.has("prompt") ? tok->encode(args.get("prompt")) : parse_ids(args.get("ids"), "--ids");
  for (std::int32_t id : ids)
    if (id >= config.vocab_size)
      throw tools::UsageError("--ids: token id " + std::to_string(id) + " is outside the vocabulary (" +
                              std::to_string(config.vocab_size) + ")");
  for (std::int32_t id : allowed)
    if (id >= config.vocab_size)
      throw tools::UsageError("--allowed: token id " + std::to_string(id) +
                              " is outside the vocabulary (" + std::to_string(config.vocab_size) + ")");

  lm::Prompt prompt(config.hidden_size);
  std::int64_t rows = 0;
  long at = 0;
  if (args.has("embeddings")) {
    at = args.get_int("at");
    if (at < 0 || at > static_cast<long>(ids.size()))
      throw tools::UsageError("--at must be 0.." + std::to_string(ids.size()) + " (the prompt has " +
                              std::to_string(ids.size()) + " tokens), got " + args.get("at"));
    const std::string path = args.get("embeddings");
    const io::SafetensorsFile file = io::SafetensorsFile::open(path);
    const io::TensorView* t = file.find("embeddings");
    if (!t && file.size() == 1) t = file.find(file.names().front());
    if (!t)
      throw lm::LmError(path + ": no tensor \"embeddings\" (and " + std::to_string(file.size()) +
                        " tensors, so none is taken instead)");
    if (t->dtype != io::DType::F32 || t->shape.size() != 2 || t->shape[1] != config.hidden_size)
      throw lm::LmError(path + ": tensor " + t->name + " is " + io::to_string(t->dtype) + " " +
                        io::shape_to_string(t->shape) + ", expected F32 [rows, " +
                        std::to_string(config.hidden_size) + "]");
    rows = t->shape[0];
    const std::vector<float> values = io::to_float(*t);  // [rows, hidden]
    prompt.add_tokens(std::vector<std::int32_t>(ids.begin(), ids.begin() + at));
    prompt.add_embeddings(values.data(), rows);
    prompt.add_tokens(std::vector<std::int32_t>(ids.begin() + at, ids.end()));
  } else {
    prompt.add_tokens(ids);
  }

  lm::Session session(model);
  const auto t_gen = std::chrono::steady_clock::now();
  const lm::Session::Generation gen =
      session.generate(prompt, static_cast<int>(steps), allowed, true);
  const double gen_ms = ms_since(t_gen);

  const std::string text = tok ? tok->decode(gen.tokens) : std::string();
  std::cout << "prompt: " << prompt.size() << " positions (" << ids.size() << " tokens";
  if (rows > 0) std::cout << ", " << rows << " embedding rows before token " << at;
  std::cout << ")\n";
  std::cout << "generated ids: " << join_ids(gen.tokens) << "\n";
  if (tok) std::cout << "generated text: " << json(text).dump() << "\n";
  std::cout << "time: load " << load_ms << " ms, generate " << gen_ms << " ms\n";

  if (args.has("json")) {
    json j;
    j["model"] = dir;
    j["format"] = lm::to_string(options.format);
    j["threads"] = threads;
    j["prompt_ids"] = ids;
    j["positions"] = prompt.size();
    std::vector<std::int32_t> layout;  // per position: the token id, or -1 for an embedding row
    for (std::int64_t i = 0; i < prompt.size(); ++i) layout.push_back(prompt.token(i));
    j["layout"] = layout;
    j["embedding_rows"] = rows;
    if (rows > 0) j["embeddings_at"] = at;
    j["generated_ids"] = gen.tokens;
    j["text"] = tok ? json(text) : json(nullptr);
    j["allowed"] = allowed;
    json per_step = json::array();
    for (std::size_t s = 0; s < gen.tokens.size(); ++s) {
      json e{{"step", s}, {"token", gen.tokens[s]}, {"logits", gen.step_logits[s]}};
      if (!allowed.empty()) e["ids"] = allowed;
      per_step.push_back(std::move(e));
    }
    j["steps"] = std::move(per_step);
    j["timing"] = {{"load_ms", load_ms},
                   {"generate_ms", gen_ms},
                   {"ms_per_token", gen.tokens.empty() ? 0.0 : gen_ms / static_cast<double>(gen.tokens.size())}};
    tools::write_json_file(j, args.get("json"));
  }
  return 0;
}
