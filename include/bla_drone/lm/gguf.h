// GGUF (llama.cpp's model file) export of the runtime's Qwen3 models, and a small reader.
//
// Why: the same weights, quantised the same way, run in llama.cpp, so `bla bench lm` and the
// tests can compare the runtime with it on equal terms.
//
// File layout (GGUF v3, little-endian):
//   "GGUF" u32 version=3  u64 n_tensors  u64 n_kv
//   n_kv x { string key, u32 value_type, value }      string = u64 length + bytes
//   n_tensors x { string name, u32 n_dims, u64 ne[n_dims] (innermost first),
//                 u32 ggml_type, u64 offset (from the start of the data, aligned) }
//   padding to general.alignment, then the tensor data, each tensor aligned.
// A Hugging Face [out, in] weight is ne = [in, out]; 1-D norms are ne = [n].
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <stdexcept>
#include <string>
#include <variant>
#include <vector>

#include "bla_drone/lm/error.h"

namespace bla::lm {

// What the tensors are stored as. Norm weights stay F32 whatever the choice (llama.cpp
// expects them so); token_embd/output and the linear layers take the chosen type.
enum class GgufFileType { F32, F16, BF16, Q8_0 };

const char* to_string(GgufFileType type);  // "f32", "f16", "bf16", "q8_0"
// Accepts f32/fp32, f16/fp16, bf16, q8_0/q8 (case-insensitive); throws LmError.
GgufFileType gguf_file_type_from_string(const std::string& name);

// ggml tensor type ids (ggml.h: GGML_TYPE_*) used here.
enum class GgmlType : std::uint32_t { F32 = 0, F16 = 1, Q8_0 = 8, BF16 = 30 };
const char* to_string(GgmlType type);  // "F32", "F16", "Q8_0", "BF16", or "type<N>"
// Bytes of a row of `ne0` elements (Q8_0: ne0 / 32 blocks of 34 bytes). Throws LmError for a
// type this reader does not know or ne0 not a multiple of the block size.
std::uint64_t ggml_row_bytes(std::uint32_t type, std::uint64_t ne0);

// One metadata value. Arrays hold one element type; the reader keeps the ones it meets in
// these files (strings, integers, floats).
struct GgufValue {
  std::uint32_t type = 0;  // GGUF value type id of the value (9 = array)
  std::uint32_t array_type = 0;  // element type when type == 9
  std::variant<std::uint64_t, std::int64_t, double, bool, std::string> scalar;
  std::vector<std::string> strings;     // array of strings
  std::vector<std::int64_t> ints;       // array of (u)int8..64 (u64 cast)
  std::vector<double> floats;           // array of f32/f64

  // Typed accessors throw LmError naming `key` when the value has another type.
  std::uint64_t as_uint(const std::string& key) const;  // any unsigned or non-negative int
  std::int64_t as_int(const std::string& key) const;    // any integer
  double as_float(const std::string& key) const;        // f32 or f64
  bool as_bool(const std::string& key) const;
  const std::string& as_string(const std::string& key) const;
};

struct GgufTensorInfo {
  std::string name;
  std::vector<std::uint64_t> ne;  // innermost first
  std::uint32_t type = 0;         // GgmlType id
  std::uint64_t offset = 0;       // relative to data_offset
  std::uint64_t bytes = 0;        // computed from ne and type
};

struct GgufInfo {
  std::string path;
  std::uint32_t version = 0;
  std::map<std::string, GgufValue> metadata;
  std::vector<std::string> metadata_order;  // keys in file order
  std::vector<GgufTensorInfo> tensors;      // file order
  std::uint64_t alignment = 32;
  std::uint64_t data_offset = 0;  // absolute file offset of the tensor data section
  std::uint64_t file_size = 0;

  const GgufValue& at(const std::string& key) const;  // throws naming the file and key
  const GgufTensorInfo& tensor(const std::string& name) const;  // throws naming file, tensor
  const GgufTensorInfo* find_tensor(const std::string& name) const;
};

// Reads header, metadata and tensor infos, and checks that every tensor lies inside the
// file, is aligned and does not overlap the next. Does not read the tensor data.
GgufInfo read_gguf_info(const std::string& path);
// The bytes of one tensor (for tests and inspection).
std::vector<std::uint8_t> read_gguf_tensor_data(const GgufInfo& info, const std::string& name);

struct GgufExportOptions {
  GgufFileType type = GgufFileType::F16;
  std::string name;  // general.name; empty: the model folder's name
  // Called once per group of tensors written ("token_embd", "blk.3", "output_norm", ...)
  // with the group, its tensor count and bytes, for progress lines.
  std::function<void(const std::string& group, int tensors, std::uint64_t bytes)> progress;
};

struct GgufExportSummary {
  std::string path;
  std::uint64_t file_bytes = 0;
  std::uint64_t tensor_bytes = 0;
  int tensors = 0;
  int metadata_keys = 0;
  std::int64_t vocab_tokens = 0;  // tokens listed (= config vocab_size, padding included)
  std::int64_t padded_tokens = 0; // of which "[PAD<id>]" fillers
};

// Writes `out_path` (via a temporary file, renamed) from `model_dir` (config.json plus
// model.safetensors or a sharded index) and a Hugging Face tokenizer.json. Throws LmError
// naming the file and the tensor or field at fault (missing tensor, wrong shape, a
// tokenizer that does not fit the config's vocabulary, ...).
GgufExportSummary export_gguf(const std::string& model_dir, const std::string& tokenizer_json,
                              const std::string& out_path, const GgufExportOptions& options = {});

}  // namespace bla::lm
