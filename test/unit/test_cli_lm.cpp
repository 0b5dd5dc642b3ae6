// `bla tokenize` and `bla generate` as a user runs them, on a small random Qwen3 model with
// the bundled test tokenizer: outputs, JSON fields, agreement with an in-process Session,
// and one-line errors with exit status 1 (bad files) or 2 (bad usage).
#include <gtest/gtest.h>

#include "cli_runner.h"
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <string>
#include <vector>

#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/lm/qwen3.h"
#include "bla_drone/lm/tokenizer.h"

namespace fs = std::filesystem;
using nlohmann::json;
using namespace bla::io;
using namespace bla::lm;

namespace {

using bla::test::RunResult;
using bla::test::run_bla;

using bla::test::count_lines;

json read_json(const fs::path& p) {
  std::ifstream in(p);
  return json::parse(in);
}

std::string quoted(const fs::path& p) { return "'" + p.string() + "'"; }

const std::string kTokenizer = std::string(BLA_TEST_DATA_DIR) + "/tokenizer/small_tokenizer.json";

class CliLmTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new fs::path(fs::temp_directory_path() / ("bla_cli_lm_" + std::to_string(::getpid())));
    fs::remove_all(*dir_);
    fs::create_directories(*dir_ / "model");
    // A 2-layer model over the tokenizer's vocabulary (3,012 ids), GQA, head_dim 16.
    const Tokenizer tok = Tokenizer::from_file(kTokenizer);
    Qwen3Config c;
    c.vocab_size = static_cast<std::int64_t>(tok.vocab_size());
    c.hidden_size = 64;
    c.intermediate_size = 128;
    c.num_hidden_layers = 2;
    c.num_attention_heads = 4;
    c.num_key_value_heads = 2;
    c.head_dim = 16;
    c.max_position_embeddings = 256;
    c.tie_word_embeddings = true;
    c.eos_token_ids = {3000};
    c.torch_dtype = "float32";
    std::mt19937 rng(5);
    std::normal_distribution<float> nd(0.0f, 1.0f);
    std::vector<TensorData> tensors;
    for (const auto& [name, shape] : expected_tensor_shapes(c)) {
      std::vector<float> v(static_cast<std::size_t>(shape_numel(shape, name)));
      const float s = shape.size() == 1 ? 0.0f : name == "model.embed_tokens.weight" ? 1.0f
                                                : 1.0f / std::sqrt(static_cast<float>(shape[1]));
      for (auto& x : v) x = shape.size() == 1 ? 1.0f + 0.1f * nd(rng) : s * nd(rng);
      tensors.push_back(TensorData::from_float(name, DType::F32, shape, v));
    }
    save_qwen3_config(c, (*dir_ / "model" / "config.json").string());
    write_safetensors((*dir_ / "model" / "model.safetensors").string(), tensors);
    fs::copy_file(kTokenizer, *dir_ / "model" / "tokenizer.json");
    // Embedding rows to splice: [2, 64] named "embeddings", and a single tensor of another name.
    std::vector<float> rows(2 * 64);
    for (auto& x : rows) x = nd(rng);
    *rows_ = rows;
    write_safetensors((*dir_ / "emb.safetensors").string(),
                      {TensorData::from_float("embeddings", DType::F32, {2, 64}, rows)});
    write_safetensors((*dir_ / "emb_other.safetensors").string(),
                      {TensorData::from_float("brain", DType::F32, {2, 64}, rows)});
    write_safetensors((*dir_ / "emb_wide.safetensors").string(),
                      {TensorData::from_float("embeddings", DType::F32, {1, 65},
                                              std::vector<float>(65, 0.5f))});
  }
  static void TearDownTestSuite() {
    fs::remove_all(*dir_);
    delete dir_;
  }
  static fs::path model() { return *dir_ / "model"; }
  static fs::path* dir_;
  static std::vector<float>* rows_;
};

fs::path* CliLmTest::dir_ = nullptr;
std::vector<float>* CliLmTest::rows_ = new std::vector<float>();

// The in-process run the tool must reproduce.
Session::Generation in_process(const Prompt& p, int steps, const std::vector<std::int32_t>& allowed,
                               const fs::path& model_dir) {
  RuntimeOptions opt;
  opt.threads = 1;
  Session s(Qwen3Model::load(model_dir.string(), opt));
  return s.generate(p, steps, allowed, true);
}

}  // namespace

TEST_F(CliLmTest, TokenizeEncodesAndDecodes) {
  RunResult r = run_bla("tokenize --tokenizer " + kTokenizer + " 'Hello world'");
  EXPECT_EQ(r.status, 0) << r.output;
  EXPECT_EQ(r.output, "39 301 385 1879\n");
  const fs::path j = *dir_ / "tok.json";
  r = run_bla("tokenize --tokenizer " + kTokenizer + " --json " + quoted(j) + " 'a<|endoftext|>b'");
  EXPECT_EQ(r.output, "64 3000 65\n");
  json out = read_json(j);
  EXPECT_EQ(out["ids"], json({64, 3000, 65}));
  EXPECT_EQ(out["tokens"], json({"a", "<|endoftext|>", "b"}));
  r = run_bla("tokenize --no-special --tokenizer " + kTokenizer + " '<|endoftext|>'");
  EXPECT_EQ(r.output, "27 91 408 78 723 427 91 29\n");
  r = run_bla("tokenize --decode --tokenizer " + kTokenizer + " --json " + quoted(j) + " '39,301,385,1879'");
  EXPECT_EQ(r.status, 0);
  EXPECT_EQ(r.output, "Hello world\n");
  EXPECT_EQ(read_json(j)["text"], "Hello world");
  r = run_bla("tokenize --decode --tokenizer " + kTokenizer + " '64 3000 65'");
  EXPECT_EQ(r.output, "a<|endoftext|>b\n");
  r = run_bla("tokenize --decode --no-special --tokenizer " + kTokenizer + " '64 3000 65'");
  EXPECT_EQ(r.output, "ab\n");
}

TEST_F(CliLmTest, GenerateMatchesSessionAndWritesJson) {
  const fs::path j = *dir_ / "gen.json";
  const RunResult r = run_bla("generate --model " + quoted(model()) +
                              " --prompt 'Hello world' --steps 4 --threads 1 --json " + quoted(j));
  ASSERT_EQ(r.status, 0) << r.output;
  const Tokenizer tok = Tokenizer::from_file(kTokenizer);
  const std::vector<std::int32_t> ids = tok.encode("Hello world");
  Prompt p(64);
  p.add_tokens(ids);
  const Session::Generation want = in_process(p, 4, {}, model());
  const json out = read_json(j);
  EXPECT_EQ(out["prompt_ids"].get<std::vector<std::int32_t>>(), ids);
  EXPECT_EQ(out["positions"], 4);
  EXPECT_EQ(out["generated_ids"].get<std::vector<std::int32_t>>(), want.tokens);
  EXPECT_EQ(out["text"], tok.decode(want.tokens));
  EXPECT_EQ(out["format"], "f32");
  ASSERT_EQ(out["steps"].size(), 4u);
  for (std::size_t s = 0; s < 4; ++s) {
    const auto l = out["steps"][s]["logits"].get<std::vector<float>>();
    ASSERT_EQ(l.size(), tok.vocab_size());
    for (std::size_t i = 0; i < l.size(); ++i) ASSERT_EQ(l[i], want.step_logits[s][i]) << s << " " << i;
    EXPECT_EQ(out["steps"][s]["token"], want.tokens[s]);
  }
  EXPECT_GT(out["timing"]["generate_ms"].get<double>(), 0.0);
  EXPECT_TRUE(out["timing"].contains("load_ms"));
  // The printed lines.
  std::string line = "generated ids:";
  for (auto t : want.tokens) line += " " + std::to_string(t);
  EXPECT_NE(r.output.find(line + "\n"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("generated text: " + json(tok.decode(want.tokens)).dump()), std::string::npos);
}

TEST_F(CliLmTest, GenerateWithIdsAllowedAndEmbeddings) {
  const fs::path j = *dir_ / "gen2.json";
  for (const char* file : {"emb.safetensors", "emb_other.safetensors"}) {
    const RunResult r = run_bla("generate --model " + quoted(model()) + " --ids '1,2,3 4' --embeddings " +
                                quoted(*dir_ / file) + " --at 1 --allowed '3007,3008,3009' --steps 3" +
                                " --threads 1 --json " + quoted(j));
    ASSERT_EQ(r.status, 0) << r.output;
    Prompt p(64);
    p.add_token(1).add_embeddings(rows_->data(), 2).add_tokens({2, 3, 4});
    const std::vector<std::int32_t> allowed = {3007, 3008, 3009};
    const Session::Generation want = in_process(p, 3, allowed, model());
    const json out = read_json(j);
    EXPECT_EQ(out["positions"], 6);
    EXPECT_EQ(out["embedding_rows"], 2);
    EXPECT_EQ(out["embeddings_at"], 1);
    EXPECT_EQ(out["layout"], json({1, -1, -1, 2, 3, 4}));
    EXPECT_EQ(out["generated_ids"].get<std::vector<std::int32_t>>(), want.tokens);
    for (std::size_t s = 0; s < 3; ++s) {
      EXPECT_EQ(out["steps"][s]["ids"].get<std::vector<std::int32_t>>(), allowed);
      EXPECT_EQ(out["steps"][s]["logits"].get<std::vector<float>>(), want.step_logits[s]);
      const auto t = out["steps"][s]["token"].get<std::int32_t>();
      EXPECT_TRUE(t >= 3007 && t <= 3009) << t;
    }
  }
  // Other formats run and choose among the allowed ids too.
  for (const char* fmt : {"bf16", "q8"}) {
    const RunResult r = run_bla("generate --model " + quoted(model()) + " --ids 5 --allowed 10,20 --steps 2 --format " +
                                fmt + " --json " + quoted(j));
    ASSERT_EQ(r.status, 0) << r.output;
    const json out = read_json(j);
    EXPECT_EQ(out["format"], fmt);
    for (auto t : out["generated_ids"]) EXPECT_TRUE(t == 10 || t == 20);
  }
}

TEST_F(CliLmTest, ErrorsAreOneLineWithExitCodes) {
  struct Case {
    std::string args;
    int status;
    std::string needle;
  };
  const std::string m = " --model " + quoted(model());
  const std::vector<Case> cases = {
      {"generate --prompt hi", 2, "missing --model"},
      {"generate" + m, 2, "exactly one of --prompt"},
      {"generate" + m + " --prompt hi --ids 1", 2, "exactly one of --prompt"},
      {"generate" + m + " --ids 1,x", 2, "'x' is not a token id"},
      {"generate" + m + " --ids 1 --format f8", 2, "--format"},
      {"generate" + m + " --ids 1 --steps -1", 2, "--steps"},
      {"generate" + m + " --ids 3012", 2, "3012 is outside the vocabulary"},
      {"generate" + m + " --ids 1 --allowed 9999", 2, "9999"},
      {"generate" + m + " --ids 1 --at 1", 2, "--at needs --embeddings"},
      {"generate" + m + " --ids 1 --embeddings " + quoted(*dir_ / "emb.safetensors") + " --at 2", 2, "--at must be"},
      {"generate --model " + quoted(*dir_ / "nowhere") + " --ids 1", 1, "nowhere"},
      {"generate" + m + " --ids 1 --embeddings " + quoted(*dir_ / "emb_wide.safetensors"), 1,
       "emb_wide.safetensors: tensor embeddings is F32 [1, 65], expected F32 [rows, 64]"},
      {"generate" + m + " --ids 1 --embeddings " + quoted(*dir_ / "missing.safetensors"), 1, "missing.safetensors"},
      {"generate" + m + " --prompt hi --tokenizer " + quoted(*dir_ / "no_tok.json"), 1, "no_tok.json"},
      {"tokenize 'hi'", 2, "missing --tokenizer"},
      {"tokenize --tokenizer " + kTokenizer, 2, "missing TEXT|IDS"},
      {"tokenize --decode --tokenizer " + kTokenizer + " '1,,-3'", 2, "'-3' is not a token id"},
      {"tokenize --tokenizer " + quoted(*dir_ / "no_tok.json") + " hi", 1, "no_tok.json"},
  };
  for (const Case& c : cases) {
    const RunResult r = run_bla(c.args);
    EXPECT_EQ(r.status, c.status) << c.args << "\n" << r.output;
    EXPECT_EQ(count_lines(r.output), 1) << c.args << "\n" << r.output;
    EXPECT_NE(r.output.find(c.needle), std::string::npos) << c.args << "\n" << r.output;
  }
  // A broken model file: exit 1 naming the file.
  const fs::path broken = *dir_ / "broken";
  fs::create_directories(broken);
  fs::copy_file(model() / "config.json", broken / "config.json");
  fs::copy_file(model() / "model.safetensors", broken / "model.safetensors");
  fs::resize_file(broken / "model.safetensors", fs::file_size(broken / "model.safetensors") / 2);
  const RunResult r = run_bla("generate --model " + quoted(broken) + " --ids 1");
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_EQ(count_lines(r.output), 1) << r.output;
  EXPECT_NE(r.output.find("model.safetensors"), std::string::npos) << r.output;
  for (const char* cmd : {"tokenize", "generate"}) {
    const RunResult h = run_bla(std::string(cmd) + " --help");
    EXPECT_EQ(h.status, 0);
    EXPECT_NE(h.output.find("usage: bla " + std::string(cmd)), std::string::npos) << h.output;
  }
}
