// GGUF v3 writer for Qwen3 checkpoints and a reader of its header (see gguf.h).
#include "bla_drone/lm/gguf.h"

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "bla_drone/common/strings.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/lm/kernels.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace bla::lm {

// The weight-file types of bla::io, used throughout this file.
using io::DType;
using io::ModelWeights;
using io::TensorView;
using io::element_size;
using io::float_to_bf16;
using io::float_to_f16;
using io::to_float;

namespace {

// GGUF metadata value types (gguf.h in ggml: GGUF_TYPE_*).
enum GgufType : std::uint32_t {
  kU8 = 0, kI8 = 1, kU16 = 2, kI16 = 3, kU32 = 4, kI32 = 5, kF32 = 6, kBool = 7,
  kString = 8, kArray = 9, kU64 = 10, kI64 = 11, kF64 = 12
};

constexpr std::uint32_t kGgufMagic = 0x46554747;  // "GGUF" read as a little-endian u32
constexpr std::uint32_t kGgufVersion = 3;
constexpr std::uint64_t kAlignment = 32;
constexpr std::uint64_t kQ8BlockBytes = 2 + 32;  // fp16 scale + 32 int8

// llama.cpp's llama_ftype values for general.file_type.
std::uint32_t llama_ftype(GgufFileType t) {
  switch (t) {
    case GgufFileType::F32: return 0;
    case GgufFileType::F16: return 1;
    case GgufFileType::Q8_0: return 7;
    case GgufFileType::BF16: return 32;
  }
  return 0;
}

GgmlType matrix_type(GgufFileType t) {
  switch (t) {
    case GgufFileType::F32: return GgmlType::F32;
    case GgufFileType::F16: return GgmlType::F16;
    case GgufFileType::Q8_0: return GgmlType::Q8_0;
    case GgufFileType::BF16: return GgmlType::BF16;
  }
  return GgmlType::F32;
}

std::uint64_t align_up(std::uint64_t v, std::uint64_t a) { return (v + a - 1) / a * a; }

// ------------------------------------------------------------------ metadata building

// Serialises key/value pairs straight into the header bytes.
class KvWriter {
 public:
  void str(const std::string& key, const std::string& v) { begin(key, kString); put_string(v); }
  void u32(const std::string& key, std::uint32_t v) { begin(key, kU32); put(v); }
  void f32(const std::string& key, float v) { begin(key, kF32); put(v); }
  void boolean(const std::string& key, bool v) { begin(key, kBool); put(static_cast<std::uint8_t>(v)); }
  void strings(const std::string& key, const std::vector<std::string>& v) {
    begin(key, kArray);
    put(static_cast<std::uint32_t>(kString));
    put(static_cast<std::uint64_t>(v.size()));
    for (const auto& s : v) put_string(s);
  }
  void i32s(const std::string& key, const std::vector<std::int32_t>& v) {
    begin(key, kArray);
    put(static_cast<std::uint32_t>(kI32));
    put(static_cast<std::uint64_t>(v.size()));
    for (auto x : v) put(x);
  }
  int count() const { return count_; }
  const std::string& bytes() const { return out_; }

  template <class T>
  void put(T v) {
    char b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    out_.append(b, sizeof(T));
  }
  void put_string(const std::string& s) {
    put(static_cast<std::uint64_t>(s.size()));
    out_ += s;
  }

 private:
  void begin(const std::string& key, std::uint32_t type) {
    put_string(key);
    put(type);
    ++count_;
  }
  std::string out_;
  int count_ = 0;
};

// The tokenizer.json pieces GGUF needs: vocabulary (byte-level strings), merges, added tokens.
struct TokenizerTables {
  std::vector<std::string> tokens;      // by id, padded
  std::vector<std::int32_t> types;      // llama_token_type: 1 normal, 3 control, 4 user, 5 unused
  std::vector<std::string> merges;      // "a b"
  std::map<std::string, std::int64_t> added_ids;  // content -> id
  std::int64_t padded = 0;
};

TokenizerTables read_tokenizer_tables(const std::string& path, std::int64_t vocab_size) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw LmError(path + ": cannot open tokenizer file");
  json j;
  try {
    j = json::parse(in);
  } catch (const std::exception& e) {
    throw LmError(path + ": not valid JSON: " + e.what());
  }
  if (!j.is_object() || !j.contains("model") || !j["model"].is_object())
    throw LmError(path + ": field model: missing (not a tokenizer.json)");
  const json& model = j["model"];
  if (model.value("type", std::string()) != "BPE")
    throw LmError(path + ": field model.type: expected \"BPE\" (byte-level BPE), got " +
                  model.value("type", std::string("<none>")));
  if (!model.contains("vocab") || !model["vocab"].is_object())
    throw LmError(path + ": field model.vocab: missing or not an object");

  TokenizerTables t;
  t.tokens.assign(static_cast<std::size_t>(vocab_size), std::string());
  t.types.assign(static_cast<std::size_t>(vocab_size), 0);
  auto place = [&](std::int64_t id, const std::string& text, std::int32_t type, const char* field) {
    if (id < 0 || id >= vocab_size)
      throw LmError(path + ": field " + field + ": token \"" + text + "\" has id " + std::to_string(id) +
                    ", outside the model's vocab_size " + std::to_string(vocab_size));
    t.tokens[static_cast<std::size_t>(id)] = text;
    t.types[static_cast<std::size_t>(id)] = type;
  };
  for (auto it = model["vocab"].begin(); it != model["vocab"].end(); ++it) {
    if (!it.value().is_number_integer())
      throw LmError(path + ": field model.vocab: id of \"" + it.key() + "\" is not an integer");
    place(it.value().get<std::int64_t>(), it.key(), 1, "model.vocab");
  }
  if (j.contains("added_tokens") && j["added_tokens"].is_array()) {
    for (const auto& a : j["added_tokens"]) {
      if (!a.contains("id") || !a.contains("content"))
        throw LmError(path + ": field added_tokens: entry without id or content");
      const auto id = a["id"].get<std::int64_t>();
      const auto content = a["content"].get<std::string>();
      // Special added tokens are control tokens to llama.cpp; the others (<think>, ...)
      // are user-defined: matched as text, not hidden when detokenising.
      place(id, content, a.value("special", false) ? 3 : 4, "added_tokens");
      t.added_ids[content] = id;
    }
  }
  // Ids the tokenizer does not use (Qwen3 pads 151669 -> 151936) get the HF converter's
  // placeholder names and the "unused" type, so the list length equals the embedding rows.
  for (std::int64_t id = 0; id < vocab_size; ++id) {
    if (t.types[static_cast<std::size_t>(id)] == 0) {
      t.tokens[static_cast<std::size_t>(id)] = "[PAD" + std::to_string(id) + "]";
      t.types[static_cast<std::size_t>(id)] = 5;
      ++t.padded;
    }
  }
  if (model.contains("merges") && model["merges"].is_array()) {
    t.merges.reserve(model["merges"].size());
    for (const auto& m : model["merges"]) {
      if (m.is_string()) {
        t.merges.push_back(m.get<std::string>());
      } else if (m.is_array() && m.size() == 2 && m[0].is_string() && m[1].is_string()) {
        t.merges.push_back(m[0].get<std::string>() + " " + m[1].get<std::string>());
      } else {
        throw LmError(path + ": field model.merges: entry " + std::to_string(t.merges.size()) +
                      " is neither \"a b\" nor [\"a\", \"b\"]");
      }
    }
  }
  return t;
}

// HF name -> GGUF name for every tensor the exporter writes.
std::string gguf_name(const std::string& hf) {
  static const std::pair<const char*, const char*> layer_parts[] = {
      {"input_layernorm.weight", "attn_norm.weight"},
      {"self_attn.q_proj.weight", "attn_q.weight"},
      {"self_attn.k_proj.weight", "attn_k.weight"},
      {"self_attn.v_proj.weight", "attn_v.weight"},
      {"self_attn.o_proj.weight", "attn_output.weight"},
      {"self_attn.q_norm.weight", "attn_q_norm.weight"},
      {"self_attn.k_norm.weight", "attn_k_norm.weight"},
      {"post_attention_layernorm.weight", "ffn_norm.weight"},
      {"mlp.gate_proj.weight", "ffn_gate.weight"},
      {"mlp.up_proj.weight", "ffn_up.weight"},
      {"mlp.down_proj.weight", "ffn_down.weight"},
  };
  if (hf == "model.embed_tokens.weight") return "token_embd.weight";
  if (hf == "model.norm.weight") return "output_norm.weight";
  if (hf == "lm_head.weight") return "output.weight";
  const std::string prefix = "model.layers.";
  if (hf.compare(0, prefix.size(), prefix) == 0) {
    const auto dot = hf.find('.', prefix.size());
    const std::string layer = hf.substr(prefix.size(), dot - prefix.size());
    const std::string rest = hf.substr(dot + 1);
    for (const auto& [from, to] : layer_parts)
      if (rest == from) return "blk." + layer + "." + to;
  }
  throw LmError("gguf: no GGUF name for tensor " + hf);
}

// The group a GGUF tensor belongs to, for progress lines: "blk.3", "token_embd", ...
std::string group_of(const std::string& gguf) {
  if (gguf.compare(0, 4, "blk.") == 0) return gguf.substr(0, gguf.find('.', 4));
  return gguf.substr(0, gguf.find('.'));
}

struct PlannedTensor {
  std::string hf_name, name;
  const TensorView* view = nullptr;
  GgmlType type = GgmlType::F32;
  std::vector<std::uint64_t> ne;
  std::uint64_t offset = 0, bytes = 0;
};

// Writes the tensor's data in `type`, a block of rows at a time so the 0.6B embedding
// (151936 x 1024) never needs a full float copy.
void write_tensor_data(std::ofstream& out, const PlannedTensor& p, const std::string& out_path) {
  const TensorView& t = *p.view;
  const std::int64_t cols = t.shape.empty() ? 1 : t.shape.back();
  const std::int64_t rows = cols == 0 ? 0 : t.numel() / cols;
  const std::size_t esize = element_size(t.dtype);
  const std::int64_t chunk = std::max<std::int64_t>(1, (std::int64_t{1} << 20) / std::max<std::int64_t>(cols, 1));
  std::vector<float> f;
  std::vector<std::uint8_t> buf;
  for (std::int64_t r0 = 0; r0 < rows; r0 += chunk) {
    const std::int64_t n = std::min(chunk, rows - r0);
    // A view of rows [r0, r0 + n): (n, cols).
    TensorView part = t;
    part.shape = {n, cols};
    part.data = t.data + static_cast<std::size_t>(r0 * cols) * esize;
    part.bytes = static_cast<std::size_t>(n * cols) * esize;
    buf.clear();
    if (p.type == GgmlType::Q8_0) {
      // The runtime's own quantiser, so the blocks llama.cpp reads are the runtime's bytes.
      const PackedMatrix m = PackedMatrix::from_tensor(part, WeightFormat::Q8, WeightLayout::Rows);
      const std::size_t row_bytes = static_cast<std::size_t>(cols / kQ8Block) * kQ8BlockBytes;
      buf.resize(static_cast<std::size_t>(n) * row_bytes);
      for (std::int64_t r = 0; r < n; ++r) m.q8_row_blocks(r, buf.data() + static_cast<std::size_t>(r) * row_bytes);
    } else if (p.type == GgmlType::BF16 && t.dtype == DType::BF16) {
      buf.assign(part.data, part.data + part.bytes);
    } else if (p.type == GgmlType::F16 && t.dtype == DType::F16) {
      buf.assign(part.data, part.data + part.bytes);
    } else {
      f.resize(static_cast<std::size_t>(n * cols));
      to_float(part, f.data());
      if (p.type == GgmlType::F32) {
        buf.resize(f.size() * 4);
        std::memcpy(buf.data(), f.data(), buf.size());
      } else {
        buf.resize(f.size() * 2);
        for (std::size_t i = 0; i < f.size(); ++i) {
          const std::uint16_t h = p.type == GgmlType::F16 ? float_to_f16(f[i]) : float_to_bf16(f[i]);
          std::memcpy(buf.data() + 2 * i, &h, 2);
        }
      }
    }
    out.write(reinterpret_cast<const char*>(buf.data()), static_cast<std::streamsize>(buf.size()));
  }
  if (!out) throw LmError(out_path + ": write failed at tensor " + p.name);
}

}  // namespace

// ------------------------------------------------------------------ names and sizes

const char* to_string(GgufFileType type) {
  switch (type) {
    case GgufFileType::F32: return "f32";
    case GgufFileType::F16: return "f16";
    case GgufFileType::BF16: return "bf16";
    case GgufFileType::Q8_0: return "q8_0";
  }
  return "?";
}

GgufFileType gguf_file_type_from_string(const std::string& name) {
  const std::string s = bla::common::lower_ascii(name);
  if (s == "f32" || s == "fp32") return GgufFileType::F32;
  if (s == "f16" || s == "fp16") return GgufFileType::F16;
  if (s == "bf16") return GgufFileType::BF16;
  if (s == "q8_0" || s == "q8") return GgufFileType::Q8_0;
  throw LmError("gguf: unknown tensor type \"" + name + "\" (f32, f16, bf16, q8_0)");
}

const char* to_string(GgmlType type) {
  switch (type) {
    case GgmlType::F32: return "F32";
    case GgmlType::F16: return "F16";
    case GgmlType::Q8_0: return "Q8_0";
    case GgmlType::BF16: return "BF16";
  }
  return "?";
}

std::uint64_t ggml_row_bytes(std::uint32_t type, std::uint64_t ne0) {
  // A corrupt header can give any ne0: a row of more than 2^64 bytes is an error, not a wrap.
  const auto times = [&](std::uint64_t bytes_per_element) {
    std::uint64_t bytes = 0;
    if (__builtin_mul_overflow(ne0, bytes_per_element, &bytes))
      throw LmError("gguf: row of " + std::to_string(ne0) + " elements has more than 2^64 bytes");
    return bytes;
  };
  switch (static_cast<GgmlType>(type)) {
    case GgmlType::F32: return times(4);
    case GgmlType::F16:
    case GgmlType::BF16: return times(2);
    case GgmlType::Q8_0:
      if (ne0 % 32 != 0)
        throw LmError("gguf: Q8_0 row of " + std::to_string(ne0) + " elements is not a multiple of 32");
      return ne0 / 32 * kQ8BlockBytes;
  }
  throw LmError("gguf: ggml type " + std::to_string(type) + " is not supported by this reader");
}

// ------------------------------------------------------------------ values

std::uint64_t GgufValue::as_uint(const std::string& key) const {
  if (const auto* u = std::get_if<std::uint64_t>(&scalar)) return *u;
  if (const auto* i = std::get_if<std::int64_t>(&scalar); i && *i >= 0) return static_cast<std::uint64_t>(*i);
  throw LmError("gguf: key " + key + " is not an unsigned integer");
}
std::int64_t GgufValue::as_int(const std::string& key) const {
  if (const auto* i = std::get_if<std::int64_t>(&scalar)) return *i;
  if (const auto* u = std::get_if<std::uint64_t>(&scalar)) return static_cast<std::int64_t>(*u);
  throw LmError("gguf: key " + key + " is not an integer");
}
double GgufValue::as_float(const std::string& key) const {
  if (const auto* d = std::get_if<double>(&scalar)) return *d;
  throw LmError("gguf: key " + key + " is not a float");
}
bool GgufValue::as_bool(const std::string& key) const {
  if (const auto* b = std::get_if<bool>(&scalar)) return *b;
  throw LmError("gguf: key " + key + " is not a bool");
}
const std::string& GgufValue::as_string(const std::string& key) const {
  if (type == kString)
    if (const auto* s = std::get_if<std::string>(&scalar)) return *s;
  throw LmError("gguf: key " + key + " is not a string");
}

const GgufValue& GgufInfo::at(const std::string& key) const {
  const auto it = metadata.find(key);
  if (it == metadata.end()) throw LmError(path + ": missing metadata key " + key);
  return it->second;
}
const GgufTensorInfo* GgufInfo::find_tensor(const std::string& name) const {
  for (const auto& t : tensors)
    if (t.name == name) return &t;
  return nullptr;
}
const GgufTensorInfo& GgufInfo::tensor(const std::string& name) const {
  const auto* t = find_tensor(name);
  if (!t) throw LmError(path + ": missing tensor " + name);
  return *t;
}

// ------------------------------------------------------------------ reader

namespace {

class Reader {
 public:
  Reader(const std::string& path) : path_(path), in_(path, std::ios::binary) {
    if (!in_) throw LmError(path + ": cannot open");
    in_.seekg(0, std::ios::end);
    size_ = static_cast<std::uint64_t>(in_.tellg());
    in_.seekg(0);
  }
  template <class T>
  T get(const char* what) {
    T v;
    if (!in_.read(reinterpret_cast<char*>(&v), sizeof(T)))
      throw LmError(path_ + ": truncated at byte " + std::to_string(pos_) + " reading " + what);
    pos_ += sizeof(T);
    return v;
  }
  std::string str(const char* what) {
    const auto n = get<std::uint64_t>(what);
    if (n > size_ - pos_)
      throw LmError(path_ + ": string of " + std::to_string(n) + " bytes at byte " + std::to_string(pos_) +
                    " runs past the end of the file (" + what + ")");
    std::string s(static_cast<std::size_t>(n), '\0');
    in_.read(s.data(), static_cast<std::streamsize>(n));
    pos_ += n;
    return s;
  }
  std::uint64_t pos() const { return pos_; }
  std::uint64_t size() const { return size_; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  std::ifstream in_;
  std::uint64_t size_ = 0, pos_ = 0;
};

// Reads one scalar of `type` into v.scalar (or into the array vectors when `into_array`).
void read_scalar(Reader& r, std::uint32_t type, GgufValue& v, bool into_array, const std::string& key) {
  auto set_u = [&](std::uint64_t x) {
    if (into_array) v.ints.push_back(static_cast<std::int64_t>(x));
    else v.scalar = x;
  };
  auto set_i = [&](std::int64_t x) {
    if (into_array) v.ints.push_back(x);
    else v.scalar = x;
  };
  auto set_f = [&](double x) {
    if (into_array) v.floats.push_back(x);
    else v.scalar = x;
  };
  const char* what = key.c_str();
  switch (type) {
    case kU8: set_u(r.get<std::uint8_t>(what)); break;
    case kI8: set_i(r.get<std::int8_t>(what)); break;
    case kU16: set_u(r.get<std::uint16_t>(what)); break;
    case kI16: set_i(r.get<std::int16_t>(what)); break;
    case kU32: set_u(r.get<std::uint32_t>(what)); break;
    case kI32: set_i(r.get<std::int32_t>(what)); break;
    case kU64: set_u(r.get<std::uint64_t>(what)); break;
    case kI64: set_i(r.get<std::int64_t>(what)); break;
    case kF32: set_f(r.get<float>(what)); break;
    case kF64: set_f(r.get<double>(what)); break;
    case kBool: {
      const bool b = r.get<std::uint8_t>(what) != 0;
      if (into_array) v.ints.push_back(b);
      else v.scalar = b;
      break;
    }
    case kString: {
      std::string s = r.str(what);
      if (into_array) v.strings.push_back(std::move(s));
      else v.scalar = std::move(s);
      break;
    }
    default:
      throw LmError(r.path() + ": key " + key + " has unknown value type " + std::to_string(type));
  }
}

}  // namespace

GgufInfo read_gguf_info(const std::string& path) {
  Reader r(path);
  GgufInfo info;
  info.path = path;
  info.file_size = r.size();
  if (r.get<std::uint32_t>("magic") != kGgufMagic) throw LmError(path + ": not a GGUF file (bad magic)");
  info.version = r.get<std::uint32_t>("version");
  if (info.version != 2 && info.version != 3)
    throw LmError(path + ": GGUF version " + std::to_string(info.version) + " not supported (2, 3)");
  const auto n_tensors = r.get<std::uint64_t>("tensor count");
  const auto n_kv = r.get<std::uint64_t>("metadata count");
  // Every entry takes at least 8 bytes: counts beyond the file size are corruption.
  if (n_tensors > r.size() / 8 || n_kv > r.size() / 8)
    throw LmError(path + ": tensor/metadata counts (" + std::to_string(n_tensors) + ", " +
                  std::to_string(n_kv) + ") do not fit the file");
  for (std::uint64_t i = 0; i < n_kv; ++i) {
    std::string key = r.str("metadata key");
    GgufValue v;
    v.type = r.get<std::uint32_t>(key.c_str());
    if (v.type == kArray) {
      v.array_type = r.get<std::uint32_t>(key.c_str());
      const auto n = r.get<std::uint64_t>(key.c_str());
      if (v.array_type == kArray) throw LmError(path + ": key " + key + ": nested arrays are not supported");
      if (n > r.size() - r.pos()) throw LmError(path + ": key " + key + ": array of " + std::to_string(n) +
                                                " elements does not fit the file");
      for (std::uint64_t k = 0; k < n; ++k) read_scalar(r, v.array_type, v, true, key);
    } else {
      read_scalar(r, v.type, v, false, key);
    }
    if (info.metadata.count(key)) throw LmError(path + ": duplicate metadata key " + key);
    info.metadata_order.push_back(key);
    info.metadata.emplace(std::move(key), std::move(v));
  }
  if (const auto it = info.metadata.find("general.alignment"); it != info.metadata.end()) {
    try {
      info.alignment = it->second.as_uint("general.alignment");
    } catch (const LmError& e) {
      throw LmError(path + ": " + e.what());  // the accessor knows the key, not the file
    }
    if (info.alignment == 0 || (info.alignment & (info.alignment - 1)) != 0)
      throw LmError(path + ": general.alignment " + std::to_string(info.alignment) + " is not a power of two");
  }
  for (std::uint64_t i = 0; i < n_tensors; ++i) {
    GgufTensorInfo t;
    t.name = r.str("tensor name");
    const auto n_dims = r.get<std::uint32_t>(t.name.c_str());
    if (n_dims == 0 || n_dims > 4)
      throw LmError(path + ": tensor " + t.name + " has " + std::to_string(n_dims) + " dims (1..4)");
    for (std::uint32_t d = 0; d < n_dims; ++d) t.ne.push_back(r.get<std::uint64_t>(t.name.c_str()));
    t.type = r.get<std::uint32_t>(t.name.c_str());
    t.offset = r.get<std::uint64_t>(t.name.c_str());
    try {
      t.bytes = ggml_row_bytes(t.type, t.ne[0]);
    } catch (const LmError& e) {
      throw LmError(path + ": tensor " + t.name + ": " + e.what());
    }
    for (std::size_t d = 1; d < t.ne.size(); ++d)
      if (__builtin_mul_overflow(t.bytes, t.ne[d], &t.bytes))
        throw LmError(path + ": tensor " + t.name + ": ne[" + std::to_string(d) + "] = " + std::to_string(t.ne[d]) +
                      " makes the tensor larger than 2^64 bytes");
    if (t.offset % info.alignment != 0)
      throw LmError(path + ": tensor " + t.name + " offset " + std::to_string(t.offset) + " is not aligned to " +
                    std::to_string(info.alignment));
    info.tensors.push_back(std::move(t));
  }
  info.data_offset = align_up(r.pos(), info.alignment);
  // Tensors must lie inside the file and not overlap (checked in offset order).
  std::vector<const GgufTensorInfo*> by_offset;
  for (const auto& t : info.tensors) by_offset.push_back(&t);
  std::sort(by_offset.begin(), by_offset.end(), [](auto* a, auto* b) { return a->offset < b->offset; });
  // Compared as sizes left, not as sums: offset + bytes of a corrupt entry can pass 2^64.
  const std::uint64_t data_bytes = info.file_size > info.data_offset ? info.file_size - info.data_offset : 0;
  std::uint64_t end = 0;
  for (const auto* t : by_offset) {
    if (t->offset < end) throw LmError(path + ": tensor " + t->name + " overlaps the tensor before it");
    if (t->offset > data_bytes || t->bytes > data_bytes - t->offset)
      throw LmError(path + ": tensor " + t->name + " (offset " + std::to_string(t->offset) + ", " +
                    std::to_string(t->bytes) + " bytes) ends past the end of the file (" +
                    std::to_string(info.file_size) + " bytes, data from byte " + std::to_string(info.data_offset) + ")");
    end = t->offset + t->bytes;
  }
  return info;
}

std::vector<std::uint8_t> read_gguf_tensor_data(const GgufInfo& info, const std::string& name) {
  const auto& t = info.tensor(name);
  std::ifstream in(info.path, std::ios::binary);
  if (!in) throw LmError(info.path + ": cannot open");
  std::vector<std::uint8_t> bytes(static_cast<std::size_t>(t.bytes));
  in.seekg(static_cast<std::streamoff>(info.data_offset + t.offset));
  if (!in.read(reinterpret_cast<char*>(bytes.data()), static_cast<std::streamsize>(bytes.size())))
    throw LmError(info.path + ": tensor " + name + ": data truncated");
  return bytes;
}

// ------------------------------------------------------------------ export

GgufExportSummary export_gguf(const std::string& model_dir, const std::string& tokenizer_json,
                              const std::string& out_path, const GgufExportOptions& options) {
  const std::string config_path = (fs::path(model_dir) / "config.json").string();
  const Qwen3Config config = load_qwen3_config(config_path);
  const ModelWeights weights = ModelWeights::open(model_dir);
  check_weights(config, weights);
  if (!fs::exists(tokenizer_json)) throw LmError(tokenizer_json + ": tokenizer file not found (needed for the GGUF vocabulary)");
  const TokenizerTables tok = read_tokenizer_tables(tokenizer_json, config.vocab_size);

  // ---- tensors: HF order (embed, layers, norm, head), each with its GGUF name and type.
  std::vector<PlannedTensor> plan;
  std::uint64_t data_bytes = 0;
  for (const auto& [hf, shape] : expected_tensor_shapes(config)) {
    PlannedTensor p;
    p.hf_name = hf;
    p.name = gguf_name(hf);
    p.view = &weights.require(hf, shape);
    const bool is_norm = shape.size() == 1;
    p.type = is_norm ? GgmlType::F32 : matrix_type(options.type);
    for (auto it = shape.rbegin(); it != shape.rend(); ++it) p.ne.push_back(static_cast<std::uint64_t>(*it));
    if (p.type == GgmlType::Q8_0 && p.ne[0] % kQ8Block != 0)
      throw LmError(p.view->file + ": tensor " + hf + ": row of " + std::to_string(p.ne[0]) +
                    " is not a multiple of 32, cannot store as Q8_0");
    p.bytes = ggml_row_bytes(static_cast<std::uint32_t>(p.type), p.ne[0]);
    for (std::size_t d = 1; d < p.ne.size(); ++d) p.bytes *= p.ne[d];
    p.offset = data_bytes;
    data_bytes = align_up(data_bytes + p.bytes, kAlignment);
    plan.push_back(std::move(p));
  }

  // ---- metadata
  std::string name = options.name;
  if (name.empty()) name = fs::path(model_dir).lexically_normal().filename().string();
  if (name.empty() || name == ".") name = fs::absolute(model_dir).lexically_normal().parent_path().filename().string();
  KvWriter kv;
  kv.str("general.architecture", "qwen3");
  kv.str("general.name", name);
  kv.u32("general.alignment", static_cast<std::uint32_t>(kAlignment));
  kv.u32("general.file_type", llama_ftype(options.type));
  if (options.type == GgufFileType::Q8_0) kv.u32("general.quantization_version", 2);
  kv.u32("qwen3.context_length", static_cast<std::uint32_t>(config.max_position_embeddings));
  kv.u32("qwen3.embedding_length", static_cast<std::uint32_t>(config.hidden_size));
  kv.u32("qwen3.block_count", static_cast<std::uint32_t>(config.num_hidden_layers));
  kv.u32("qwen3.feed_forward_length", static_cast<std::uint32_t>(config.intermediate_size));
  kv.u32("qwen3.attention.head_count", static_cast<std::uint32_t>(config.num_attention_heads));
  kv.u32("qwen3.attention.head_count_kv", static_cast<std::uint32_t>(config.num_key_value_heads));
  kv.f32("qwen3.attention.layer_norm_rms_epsilon", static_cast<float>(config.rms_norm_eps));
  // Without these llama.cpp takes hidden/heads (64) as the head size: Qwen3's is explicit.
  kv.u32("qwen3.attention.key_length", static_cast<std::uint32_t>(config.head_dim));
  kv.u32("qwen3.attention.value_length", static_cast<std::uint32_t>(config.head_dim));
  kv.f32("qwen3.rope.freq_base", static_cast<float>(config.rope_theta));
  kv.str("tokenizer.ggml.model", "gpt2");
  kv.str("tokenizer.ggml.pre", "qwen2");
  kv.strings("tokenizer.ggml.tokens", tok.tokens);
  kv.i32s("tokenizer.ggml.token_type", tok.types);
  kv.strings("tokenizer.ggml.merges", tok.merges);
  const std::int64_t eos = config.eos_token_ids.empty() ? -1 : config.eos_token_ids.front();
  std::int64_t pad = -1;
  if (auto it = tok.added_ids.find("<|endoftext|>"); it != tok.added_ids.end()) pad = it->second;
  else pad = config.bos_token_id >= 0 ? config.bos_token_id : eos;
  if (config.bos_token_id >= 0) kv.u32("tokenizer.ggml.bos_token_id", static_cast<std::uint32_t>(config.bos_token_id));
  if (eos >= 0) kv.u32("tokenizer.ggml.eos_token_id", static_cast<std::uint32_t>(eos));
  if (pad >= 0) kv.u32("tokenizer.ggml.padding_token_id", static_cast<std::uint32_t>(pad));
  kv.boolean("tokenizer.ggml.add_bos_token", false);  // Qwen3 adds no BOS (tokenizer.h)

  // ---- header + tensor infos
  KvWriter head;
  head.put(kGgufMagic);
  head.put(kGgufVersion);
  head.put(static_cast<std::uint64_t>(plan.size()));
  head.put(static_cast<std::uint64_t>(kv.count()));
  std::string header = head.bytes() + kv.bytes();
  KvWriter infos;
  for (const auto& p : plan) {
    infos.put_string(p.name);
    infos.put(static_cast<std::uint32_t>(p.ne.size()));
    for (auto d : p.ne) infos.put(d);
    infos.put(static_cast<std::uint32_t>(p.type));
    infos.put(p.offset);
  }
  header += infos.bytes();
  header.resize(static_cast<std::size_t>(align_up(header.size(), kAlignment)), '\0');

  const std::string tmp = out_path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw LmError(out_path + ": cannot create " + tmp);
    out.write(header.data(), static_cast<std::streamsize>(header.size()));
    std::uint64_t written = 0;
    std::string group;
    int group_tensors = 0;
    std::uint64_t group_bytes = 0;
    auto flush_group = [&]() {
      if (options.progress && group_tensors > 0) options.progress(group, group_tensors, group_bytes);
      group_tensors = 0;
      group_bytes = 0;
    };
    static const char zeros[kAlignment] = {};
    for (const auto& p : plan) {
      if (group_of(p.name) != group) {
        flush_group();
        group = group_of(p.name);
      }
      if (written < p.offset) out.write(zeros, static_cast<std::streamsize>(p.offset - written));
      try {
        write_tensor_data(out, p, out_path);
      } catch (const LmError&) {
        out.close();
        std::remove(tmp.c_str());
        throw;
      }
      written = p.offset + p.bytes;
      ++group_tensors;
      group_bytes += p.bytes;
    }
    flush_group();
    if (written < data_bytes) out.write(zeros, static_cast<std::streamsize>(data_bytes - written));
    out.flush();
    if (!out) {
      std::remove(tmp.c_str());
      throw LmError(out_path + ": write failed");
    }
  }
  std::error_code ec;
  fs::rename(tmp, out_path, ec);
  if (ec) {
    std::remove(tmp.c_str());
    throw LmError(out_path + ": cannot rename " + tmp + ": " + ec.message());
  }

  GgufExportSummary s;
  s.path = out_path;
  s.file_bytes = header.size() + data_bytes;
  s.tensor_bytes = 0;
  for (const auto& p : plan) s.tensor_bytes += p.bytes;
  s.tensors = static_cast<int>(plan.size());
  s.metadata_keys = kv.count();
  s.vocab_tokens = static_cast<std::int64_t>(tok.tokens.size());
  s.padded_tokens = tok.padded;
  return s;
}

}  // namespace bla::lm
