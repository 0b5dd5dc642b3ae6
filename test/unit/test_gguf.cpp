// GGUF export: metadata, tensor layout and bytes read back with our reader, bad inputs, and
// (where node-llama-cpp is installed) llama.cpp's greedy tokens and probabilities against
// the runtime's on the same random model.
#include <gtest/gtest.h>

#include "lm_test_util.h"
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <set>
#include <sstream>

#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/lm/gguf.h"
#include "bla_drone/lm/kernels.h"
#include "bla_drone/lm/qwen3.h"
#include "bla_drone/lm/tokenizer.h"
#include "support/llama_cpp_harness.h"

namespace fs = std::filesystem;
using namespace bla::io;
using namespace bla::lm;
using bla::tools::find_llama_cpp_dir;
using bla::tools::run_llama_cpp_harness;
using nlohmann::json;

namespace {

using bla::test::error_of;

const std::string kTokenizer = std::string(BLA_TEST_DATA_DIR) + "/tokenizer/small_tokenizer.json";

class GgufTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("bla_test_gguf_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }

  // A small Qwen3 whose vocabulary is the test tokenizer's, rounded up to a multiple of 128
  // so there are padding ids (as Qwen3-0.6B pads 151669 -> 151936).
  static Qwen3Config small_config(bool tied) {
    Qwen3Config c;
    const auto n_tok = static_cast<std::int64_t>(Tokenizer::from_file(kTokenizer).vocab_size());
    c.vocab_size = (n_tok + 127) / 128 * 128;
    c.hidden_size = 64;
    c.intermediate_size = 128;
    c.num_hidden_layers = 2;
    c.num_attention_heads = 4;
    c.num_key_value_heads = 2;
    c.head_dim = 32;  // explicit and != hidden/heads (16), as in Qwen3
    c.rope_theta = 1e6;
    c.rms_norm_eps = 1e-6;
    c.max_position_embeddings = 512;
    c.tie_word_embeddings = tied;
    c.bos_token_id = 3000;
    c.eos_token_ids = {3002};
    c.torch_dtype = "float32";
    return c;
  }

  // Writes config.json + model.safetensors with seeded random weights; `skip` leaves one
  // tensor out. Linear weights ~ N(0, 0.3^2), embeddings N(0, 0.5^2), norms 1 + N(0, 0.1^2):
  // large enough that the layers, not the tied embedding alone, decide the next token (the
  // greedy continuation then changes from step to step) and logits spread far beyond
  // rounding noise.
  std::string write_model(const std::string& name, const Qwen3Config& c, DType dtype = DType::F32,
                          const std::string& skip = "") {
    const std::string d = path(name);
    fs::create_directories(d);
    std::mt19937 gen(1234);
    std::normal_distribution<float> g(0.f, 1.f);
    std::vector<TensorData> tensors;
    for (const auto& [tname, shape] : expected_tensor_shapes(c)) {
      if (tname == skip) continue;
      std::int64_t n = 1;
      for (auto s : shape) n *= s;
      std::vector<float> v(static_cast<std::size_t>(n));
      const bool norm = shape.size() == 1;
      const float scale = tname == "model.embed_tokens.weight" ? 0.5f : 0.3f;
      for (auto& x : v) x = norm ? 1.f + 0.1f * g(gen) : scale * g(gen);
      tensors.push_back(TensorData::from_float(tname, dtype, shape, v));
    }
    write_safetensors(d + "/model.safetensors", tensors);
    save_qwen3_config(c, d + "/config.json");
    return d;
  }

  fs::path dir_;
};

TEST_F(GgufTest, MetadataMatchesConfigAndTokenizer) {
  const Qwen3Config c = small_config(true);
  const std::string model = write_model("m", c);
  GgufExportOptions o;
  o.type = GgufFileType::F32;
  o.name = "small-test";
  const auto s = export_gguf(model, kTokenizer, path("m.gguf"), o);
  EXPECT_EQ(s.tensors, 2 + 11 * 2);  // embed, 2 layers x 11, norm (tied: no output)
  EXPECT_EQ(s.vocab_tokens, c.vocab_size);
  const GgufInfo info = read_gguf_info(path("m.gguf"));
  EXPECT_EQ(info.version, 3u);
  EXPECT_EQ(info.alignment, 32u);
  EXPECT_EQ(info.file_size, s.file_bytes);
  EXPECT_EQ(info.at("general.architecture").as_string("a"), "qwen3");
  EXPECT_EQ(info.at("general.name").as_string("a"), "small-test");
  EXPECT_EQ(info.at("general.alignment").as_uint("a"), 32u);
  EXPECT_EQ(info.at("general.file_type").as_uint("a"), 0u);
  EXPECT_EQ(info.at("qwen3.context_length").as_uint("a"), 512u);
  EXPECT_EQ(info.at("qwen3.embedding_length").as_uint("a"), 64u);
  EXPECT_EQ(info.at("qwen3.block_count").as_uint("a"), 2u);
  EXPECT_EQ(info.at("qwen3.feed_forward_length").as_uint("a"), 128u);
  EXPECT_EQ(info.at("qwen3.attention.head_count").as_uint("a"), 4u);
  EXPECT_EQ(info.at("qwen3.attention.head_count_kv").as_uint("a"), 2u);
  EXPECT_EQ(info.at("qwen3.attention.key_length").as_uint("a"), 32u);
  EXPECT_EQ(info.at("qwen3.attention.value_length").as_uint("a"), 32u);
  EXPECT_FLOAT_EQ(static_cast<float>(info.at("qwen3.attention.layer_norm_rms_epsilon").as_float("a")), 1e-6f);
  EXPECT_FLOAT_EQ(static_cast<float>(info.at("qwen3.rope.freq_base").as_float("a")), 1e6f);
  EXPECT_EQ(info.at("tokenizer.ggml.model").as_string("a"), "gpt2");
  EXPECT_EQ(info.at("tokenizer.ggml.pre").as_string("a"), "qwen2");
  EXPECT_EQ(info.at("tokenizer.ggml.bos_token_id").as_uint("a"), 3000u);
  EXPECT_EQ(info.at("tokenizer.ggml.eos_token_id").as_uint("a"), 3002u);
  EXPECT_EQ(info.at("tokenizer.ggml.padding_token_id").as_uint("a"), 3000u);  // <|endoftext|>

  // Tokens: the tokenizer's strings by id, then [PAD<id>] up to vocab_size.
  const Tokenizer tok = Tokenizer::from_file(kTokenizer);
  const auto& tokens = info.at("tokenizer.ggml.tokens").strings;
  const auto& types = info.at("tokenizer.ggml.token_type").ints;
  ASSERT_EQ(tokens.size(), static_cast<std::size_t>(c.vocab_size));
  ASSERT_EQ(types.size(), tokens.size());
  const auto n_tok = static_cast<std::int32_t>(tok.vocab_size());
  ASSERT_LT(n_tok, c.vocab_size);  // the test needs padding
  for (std::int32_t id = 0; id < n_tok; ++id) EXPECT_EQ(tokens[id], tok.token(id)) << "id " << id;
  for (std::int64_t id = n_tok; id < c.vocab_size; ++id) {
    EXPECT_EQ(tokens[id], "[PAD" + std::to_string(id) + "]");
    EXPECT_EQ(types[id], 5);
  }
  EXPECT_EQ(s.padded_tokens, c.vocab_size - n_tok);
  // Types from the file itself: model vocab normal, special added control, other added user.
  std::ifstream in(kTokenizer);
  const json tj = json::parse(in);
  for (auto it = tj["model"]["vocab"].begin(); it != tj["model"]["vocab"].end(); ++it)
    ASSERT_EQ(types[it.value().get<std::size_t>()], 1) << it.key();
  int control = 0, user = 0;
  for (const auto& a : tj["added_tokens"]) {
    const int expected = a["special"].get<bool>() ? 3 : 4;
    EXPECT_EQ(types[a["id"].get<std::size_t>()], expected) << a["content"];
    (expected == 3 ? control : user)++;
  }
  EXPECT_GT(control, 0);
  EXPECT_GT(user, 0);
  // Merges: "a b" strings, in file order.
  const auto& merges = info.at("tokenizer.ggml.merges").strings;
  ASSERT_EQ(merges.size(), tj["model"]["merges"].size());
  for (std::size_t i = 0; i < merges.size(); ++i) {
    const auto& m = tj["model"]["merges"][i];
    const std::string want = m.is_string() ? m.get<std::string>() : m[0].get<std::string>() + " " + m[1].get<std::string>();
    ASSERT_EQ(merges[i], want) << "merge " << i;
  }
}

TEST_F(GgufTest, TensorLayoutAndF32BytesAreExact) {
  const Qwen3Config c = small_config(true);
  const std::string model = write_model("m", c);
  GgufExportOptions o;
  o.type = GgufFileType::F32;
  export_gguf(model, kTokenizer, path("m.gguf"), o);
  const GgufInfo info = read_gguf_info(path("m.gguf"));
  const ModelWeights w = ModelWeights::open(model);
  std::vector<std::string> want = {"token_embd.weight"};
  for (int l = 0; l < 2; ++l)
    for (const char* p : {"attn_norm", "attn_q", "attn_k", "attn_v", "attn_output", "attn_q_norm", "attn_k_norm",
                          "ffn_norm", "ffn_gate", "ffn_up", "ffn_down"})
      want.push_back("blk." + std::to_string(l) + "." + p + ".weight");
  want.push_back("output_norm.weight");
  ASSERT_EQ(info.tensors.size(), want.size());
  EXPECT_EQ(info.find_tensor("output.weight"), nullptr);  // tied
  std::uint64_t expected_offset = 0;
  const auto hf = expected_tensor_shapes(c);
  for (std::size_t i = 0; i < want.size(); ++i) {
    const auto& t = info.tensors[i];
    EXPECT_EQ(t.name, want[i]);
    EXPECT_EQ(t.type, static_cast<std::uint32_t>(GgmlType::F32));
    EXPECT_EQ(t.offset % 32, 0u) << t.name;
    EXPECT_EQ(t.offset, expected_offset) << t.name;
    // dims innermost first: HF [out, in] -> ne [in, out]
    const auto& shape = hf[i].second;
    ASSERT_EQ(t.ne.size(), shape.size()) << t.name;
    for (std::size_t d = 0; d < shape.size(); ++d)
      EXPECT_EQ(t.ne[d], static_cast<std::uint64_t>(shape[shape.size() - 1 - d])) << t.name;
    const auto& view = w.at(hf[i].first);
    EXPECT_EQ(t.bytes, view.bytes);
    const auto bytes = read_gguf_tensor_data(info, t.name);
    ASSERT_EQ(bytes.size(), view.bytes);
    EXPECT_EQ(std::memcmp(bytes.data(), view.data, view.bytes), 0) << t.name << ": f32 data not bit-equal";
    expected_offset = (t.offset + t.bytes + 31) / 32 * 32;
  }
  EXPECT_EQ(info.tensor("token_embd.weight").ne, (std::vector<std::uint64_t>{64, static_cast<std::uint64_t>(c.vocab_size)}));
  EXPECT_EQ(info.tensor("blk.1.ffn_down.weight").ne, (std::vector<std::uint64_t>{128, 64}));
}

TEST_F(GgufTest, Q8BlocksAreTheRuntimesBytesAndNormsStayF32) {
  const Qwen3Config c = small_config(false);
  const std::string model = write_model("m", c, DType::BF16);
  GgufExportOptions o;
  o.type = GgufFileType::Q8_0;
  export_gguf(model, kTokenizer, path("q8.gguf"), o);
  const GgufInfo info = read_gguf_info(path("q8.gguf"));
  EXPECT_EQ(info.at("general.file_type").as_uint("a"), 7u);
  const ModelWeights w = ModelWeights::open(model);
  ASSERT_NE(info.find_tensor("output.weight"), nullptr);  // untied
  int checked = 0;
  for (const auto& [hf, shape] : expected_tensor_shapes(c)) {
    const std::string name = hf == "model.embed_tokens.weight" ? "token_embd.weight"
                             : hf == "lm_head.weight"          ? "output.weight"
                             : hf == "model.norm.weight"       ? "output_norm.weight"
                                                               : "";
    if (shape.size() == 1) continue;
    const std::string gname = !name.empty() ? name : [&] {
      // model.layers.N.self_attn.q_proj.weight -> blk.N.attn_q.weight
      const std::string rest = hf.substr(std::string("model.layers.").size());
      const std::string n = rest.substr(0, rest.find('.'));
      const std::map<std::string, std::string> m = {
          {"self_attn.q_proj.weight", "attn_q"}, {"self_attn.k_proj.weight", "attn_k"},
          {"self_attn.v_proj.weight", "attn_v"}, {"self_attn.o_proj.weight", "attn_output"},
          {"mlp.gate_proj.weight", "ffn_gate"},  {"mlp.up_proj.weight", "ffn_up"},
          {"mlp.down_proj.weight", "ffn_down"}};
      return "blk." + n + "." + m.at(rest.substr(rest.find('.') + 1)) + ".weight";
    }();
    const auto& t = info.tensor(gname);
    EXPECT_EQ(t.type, static_cast<std::uint32_t>(GgmlType::Q8_0)) << gname;
    const PackedMatrix pm = PackedMatrix::from_tensor(w.at(hf), WeightFormat::Q8);
    const std::size_t row_bytes = static_cast<std::size_t>(shape[1] / 32 * 34);
    ASSERT_EQ(t.bytes, row_bytes * static_cast<std::size_t>(shape[0])) << gname;
    const auto bytes = read_gguf_tensor_data(info, gname);
    std::vector<std::uint8_t> row(row_bytes);
    for (std::int64_t r = 0; r < shape[0]; ++r) {
      pm.q8_row_blocks(r, row.data());
      ASSERT_EQ(std::memcmp(bytes.data() + r * row_bytes, row.data(), row_bytes), 0) << gname << " row " << r;
    }
    ++checked;
  }
  EXPECT_EQ(checked, 2 + 7 * 2);
  for (const auto& t : info.tensors) {
    if (t.ne.size() == 1) {
      EXPECT_EQ(t.type, static_cast<std::uint32_t>(GgmlType::F32)) << t.name;
    }
  }
}

TEST_F(GgufTest, F16AndBf16AreRoundedFromTheStoredValues) {
  const Qwen3Config c = small_config(true);
  const std::string model = write_model("m", c);
  const ModelWeights w = ModelWeights::open(model);
  const auto ref = to_float(w.at("model.layers.0.mlp.up_proj.weight"));
  for (GgufFileType type : {GgufFileType::F16, GgufFileType::BF16}) {
    GgufExportOptions o;
    o.type = type;
    export_gguf(model, kTokenizer, path("h.gguf"), o);
    const GgufInfo info = read_gguf_info(path("h.gguf"));
    EXPECT_EQ(info.at("general.file_type").as_uint("a"), type == GgufFileType::F16 ? 1u : 32u);
    const auto& t = info.tensor("blk.0.ffn_up.weight");
    EXPECT_EQ(t.type, static_cast<std::uint32_t>(type == GgufFileType::F16 ? GgmlType::F16 : GgmlType::BF16));
    EXPECT_EQ(info.tensor("blk.0.attn_q_norm.weight").type, static_cast<std::uint32_t>(GgmlType::F32));
    const auto bytes = read_gguf_tensor_data(info, t.name);
    ASSERT_EQ(bytes.size(), ref.size() * 2);
    for (std::size_t i = 0; i < ref.size(); ++i) {
      std::uint16_t h;
      std::memcpy(&h, bytes.data() + 2 * i, 2);
      ASSERT_EQ(h, type == GgufFileType::F16 ? float_to_f16(ref[i]) : float_to_bf16(ref[i])) << i;
    }
  }
}

TEST_F(GgufTest, BadInputsNameTheFileAndTensor) {
  const Qwen3Config c = small_config(true);
  const std::string model = write_model("m", c, DType::F32, "model.layers.1.self_attn.k_norm.weight");
  EXPECT_CONTAINS(error_of([&] { export_gguf(model, kTokenizer, path("x.gguf"), {}); }),
                  "model.layers.1.self_attn.k_norm.weight");
  EXPECT_FALSE(fs::exists(path("x.gguf")));
  const std::string good = write_model("g", c);
  EXPECT_CONTAINS(error_of([&] { export_gguf(good, path("g/tokenizer.json"), path("x.gguf"), {}); }),
                  "g/tokenizer.json");
  // A vocabulary larger than the model's: the tokenizer cannot fit the embedding rows.
  Qwen3Config small = c;
  small.vocab_size = 1024;
  small.bos_token_id = 1;
  small.eos_token_ids = {2};
  const std::string tiny = write_model("t", small);
  const std::string e = error_of([&] { export_gguf(tiny, kTokenizer, path("x.gguf"), {}); });
  EXPECT_CONTAINS(e, "small_tokenizer.json");
  EXPECT_CONTAINS(e, "vocab_size 1024");
  EXPECT_THROW(gguf_file_type_from_string("q4_k"), LmError);
  // Reader: not a GGUF, and a truncated one.
  { std::ofstream(path("bad.gguf")) << "not a gguf file at all"; }
  EXPECT_CONTAINS(error_of([&] { read_gguf_info(path("bad.gguf")); }), "bad magic");
  GgufExportOptions o;
  o.type = GgufFileType::F32;
  export_gguf(good, kTokenizer, path("ok.gguf"), o);
  fs::resize_file(path("ok.gguf"), fs::file_size(path("ok.gguf")) - 100);
  EXPECT_CONTAINS(error_of([&] { read_gguf_info(path("ok.gguf")); }), "output_norm.weight");
}

// Header numbers that overflow: ne[1] = 2^62 (the byte count wrapped, and reading the tensor
// asked std::vector for more than it can hold), an offset near 2^64 (offset + bytes wrapped
// past the end-of-file check), and a general.alignment of the wrong type (the error did not
// name the file).
TEST_F(GgufTest, OverflowingSizesAndOffsetsAreRejected) {
  const std::string model = write_model("o", small_config(true));
  GgufExportOptions o;
  o.type = GgufFileType::F32;
  export_gguf(model, kTokenizer, path("o.gguf"), o);
  const GgufInfo info = read_gguf_info(path("o.gguf"));
  std::ifstream in(path("o.gguf"), std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), {});
  const GgufTensorInfo& t = info.tensor("token_embd.weight");
  ASSERT_EQ(t.ne.size(), 2u);
  // After the name: n_dims (4), ne[0] (8), ne[1] (8), type (4), offset (8).
  const std::size_t at = bytes.rfind(t.name, info.data_offset) + t.name.size();
  auto patched = [&](const std::string& name, std::size_t where, std::uint64_t value, std::size_t width) {
    std::string b = bytes;
    std::memcpy(b.data() + where, &value, width);
    std::ofstream(path(name), std::ios::binary) << b;
    return path(name);
  };
  std::string p = patched("ne.gguf", at + 12, 1ull << 62, 8);
  std::string e = error_of([&] { read_gguf_info(p); });
  EXPECT_CONTAINS(e, p + ": tensor token_embd.weight: ne[1] = 4611686018427387904 makes the tensor larger than 2^64 bytes");
  p = patched("offset.gguf", at + 24, ~0ull - 31, 8);  // 2^64 - 32, aligned
  e = error_of([&] { read_gguf_info(p); });
  EXPECT_CONTAINS(e, p + ": tensor token_embd.weight (offset 18446744073709551584");
  EXPECT_CONTAINS(e, "past the end of the file");
  const std::size_t key = bytes.find("general.alignment") + std::strlen("general.alignment");
  p = patched("align.gguf", key, 6, 4);  // value type u32 -> f32
  e = error_of([&] { read_gguf_info(p); });
  EXPECT_CONTAINS(e, p + ": gguf: key general.alignment is not an unsigned integer");
}

TEST_F(GgufTest, CommandLineWritesTheFile) {
  const std::string model = write_model("m", small_config(true));
  fs::copy_file(kTokenizer, model + "/tokenizer.json");
  const std::string cmd = std::string(BLA_TOOL) + " export-gguf --model " + model + " --out " + path("c.gguf") +
                          " --type q8_0 --json " + path("c.json") + " > " + path("c.log") + " 2>&1";
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  const GgufInfo info = read_gguf_info(path("c.gguf"));
  EXPECT_EQ(info.tensor("blk.0.attn_q.weight").type, static_cast<std::uint32_t>(GgmlType::Q8_0));
  std::ifstream js(path("c.json"));
  const json j = json::parse(js);
  EXPECT_EQ(j["tensors"], 24);
  EXPECT_EQ(j["file_bytes"].get<std::uint64_t>(), info.file_size);
  const std::string bad = std::string(BLA_TOOL) + " export-gguf --model " + model + " --out " + path("d.gguf") +
                          " --type q3 > /dev/null 2>&1";
  EXPECT_EQ(WEXITSTATUS(std::system(bad.c_str())), 2);
}

// llama.cpp on the exported file, prompted with the same token ids as the runtime.
class GgufLlamaCppTest : public GgufTest {
 protected:
  struct LlamaEval {
    std::vector<std::int32_t> tokens;
    std::vector<double> probs;
  };
  LlamaEval llama_eval(const std::string& gguf, const std::vector<std::int32_t>& prompt, int steps) {
    std::string ids;
    for (auto t : prompt) ids += (ids.empty() ? "" : ",") + std::to_string(t);
    const std::string out = run_llama_cpp_harness(
        std::string(BLA_SOURCE_DIR) + "/scripts/llama_cpp/llama_bench.mjs",
        {"eval", "--model", gguf, "--tokens", ids, "--steps", std::to_string(steps), "--threads", "2", "--probs"},
        dir_llama_);
    const json j = json::parse(out);
    LlamaEval e;
    for (const auto& t : j["tokens"]) e.tokens.push_back(t.get<std::int32_t>());
    for (const auto& p : j["probs"]) e.probs.push_back(p.get<double>());
    return e;
  }
  std::string dir_llama_;
};

TEST_F(GgufLlamaCppTest, GreedyContinuationAndProbabilitiesMatchTheRuntime) {
  std::string why;
  dir_llama_ = find_llama_cpp_dir(&why);
  if (dir_llama_.empty()) GTEST_SKIP() << why;
  const Qwen3Config c = small_config(true);
  const std::string model = write_model("m", c);
  // Plain text and special tokens, as a BLA prompt has.
  const Tokenizer tok = Tokenizer::from_file(kTokenizer);
  std::vector<std::int32_t> prompt = tok.encode("<|im_start|>user\nFly forward when I imagine my left hand.<|im_end|>");
  ASSERT_GT(prompt.size(), 8u);
  const int steps = 8;

  struct Case {
    GgufFileType type;
    WeightFormat runtime;
    double max_logprob_diff;  // over tokens with p > 1e-4
    bool tokens_must_match;
  };
  // F32: the same arithmetic up to summation order (measured ~1e-5). Q8_0: identical weight
  // blocks, but llama.cpp also rounds the activations to 8 bits per block of 32 (measured
  // ~0.3 on this model, whose logits spread over tens of units): looser, and only the first
  // greedy choice must agree (later ones may flip at near-ties).
  for (const Case& cs : {Case{GgufFileType::F32, WeightFormat::F32, 1e-4, true},
                         Case{GgufFileType::Q8_0, WeightFormat::Q8, 0.5, false}}) {
    SCOPED_TRACE(to_string(cs.type));
    GgufExportOptions o;
    o.type = cs.type;
    const std::string gguf = path(std::string("m_") + to_string(cs.type) + ".gguf");
    export_gguf(model, kTokenizer, gguf, o);
    const LlamaEval ll = llama_eval(gguf, prompt, steps);

    RuntimeOptions ro;
    ro.format = cs.runtime;
    ro.threads = 2;
    auto m = Qwen3Model::load(model, ro);
    Session s(m);
    Prompt p(c.hidden_size);
    p.add_tokens(prompt);
    const auto gen = s.generate(p, steps, {}, true);
    ASSERT_EQ(ll.probs.size(), static_cast<std::size_t>(c.vocab_size));
    // Runtime log-softmax of the first step's logits vs log of llama.cpp's probabilities.
    const auto& lg = gen.step_logits.at(0);
    const double mx = *std::max_element(lg.begin(), lg.end());
    double z = 0;
    for (float v : lg) z += std::exp(v - mx);
    double worst = 0, top_p = 0;
    for (std::size_t i = 0; i < lg.size(); ++i) {
      const double lp = lg[i] - mx - std::log(z);
      top_p = std::max(top_p, std::exp(lp));
      if (ll.probs[i] > 1e-4) worst = std::max(worst, std::abs(std::log(ll.probs[i]) - lp));
    }
    EXPECT_LT(worst, cs.max_logprob_diff);
    EXPECT_GT(top_p, 0.01) << "the random model's distribution is too flat to test greedy choices";
    std::cout << "  " << to_string(cs.type) << ": max |log p llama.cpp - log p runtime| = " << worst
              << ", greedy llama.cpp " << ::testing::PrintToString(ll.tokens) << " runtime "
              << ::testing::PrintToString(gen.tokens) << std::endl;
    if (cs.tokens_must_match) {
      EXPECT_GT(std::set<std::int32_t>(gen.tokens.begin(), gen.tokens.end()).size(), 2u)
          << "the continuation should vary, or comparing it tests little";
      EXPECT_EQ(ll.tokens, gen.tokens);
    } else {
      ASSERT_FALSE(ll.tokens.empty());
      EXPECT_EQ(ll.tokens.front(), gen.tokens.front());
    }
  }
}

}  // namespace
