// safetensors files (the Hugging Face weight format): a memory-mapped reader, a writer for
// the models this project makes itself, and a multi-file view (sharded checkpoints). The
// neutral home of the format: the LM, the encoder and the trainers all read and write it.
//
// Layout: u64 little-endian header length N, N bytes of JSON
//   {"name": {"dtype": "F32", "shape": [4, 8], "data_offsets": [begin, end]}, ...,
//    "__metadata__": {"key": "value"}}
// then the raw tensor bytes; offsets are relative to the first byte after the header.
#pragma once

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "bla_drone/common/error.h"

namespace bla::io {

// Error raised by the safetensors reader and writer. `what()` always names the file, and
// where it applies the tensor, field or byte offset at fault.
class IoError : public bla::Error {
 public:
  using bla::Error::Error;
};

enum class DType { F32, F16, BF16, I8, U8, I32, I64 };

const char* to_string(DType dtype);               // the safetensors spelling: "F32", "BF16", ...
std::size_t element_size(DType dtype);            // bytes per element
// Throws IoError("<where>: unsupported dtype \"X\"") for a string safetensors may hold but
// this runtime does not (F64, BOOL, F8_E4M3, ...).
DType dtype_from_string(const std::string& name, const std::string& where);

// "[3, 4]"; used in every shape message so they read alike.
std::string shape_to_string(const std::vector<std::int64_t>& shape);
// Product of the dims (1 for a scalar []); throws IoError naming `where` on overflow or a
// negative dim.
std::int64_t shape_numel(const std::vector<std::int64_t>& shape, const std::string& where);

// Scalar conversions. F16: IEEE binary16 with subnormals, inf and NaN; rounding is to
// nearest even. BF16: the upper 16 bits of a float32, rounded to nearest even, NaN kept NaN.
float f16_to_float(std::uint16_t h);
std::uint16_t float_to_f16(float f);
float bf16_to_float(std::uint16_t b);
std::uint16_t float_to_bf16(float f);

// A tensor inside a mapped file. `data` points into the mapping (valid while the owning
// SafetensorsFile / ModelWeights lives) and may be unaligned: read it with memcpy or to_float.
struct TensorView {
  std::string name;
  DType dtype = DType::F32;
  std::vector<std::int64_t> shape;
  const std::uint8_t* data = nullptr;
  std::size_t bytes = 0;
  std::string file;  // the file it lives in, for messages

  std::int64_t numel() const;
};

// Element-wise conversion to float32. F32/F16/BF16 are converted exactly as above; integer
// dtypes are cast (their value, no scale). `out` must hold numel() floats.
std::vector<float> to_float(const TensorView& t);
void to_float(const TensorView& t, float* out);

// One safetensors file, mapped read-only for the object's lifetime. Movable, not copyable;
// a move keeps every TensorView's `data` valid (the mapping itself does not move).
class SafetensorsFile {
 public:
  // Maps and validates the whole header (dtypes, shapes, offsets inside the data, sizes
  // matching shape x element size, no overlaps). Throws IoError naming `path`.
  static SafetensorsFile open(const std::string& path);

  SafetensorsFile(SafetensorsFile&& other) noexcept;
  SafetensorsFile& operator=(SafetensorsFile&& other) noexcept;
  SafetensorsFile(const SafetensorsFile&) = delete;
  SafetensorsFile& operator=(const SafetensorsFile&) = delete;
  ~SafetensorsFile();

  const std::string& path() const { return path_; }
  std::vector<std::string> names() const;  // sorted
  std::size_t size() const { return tensors_.size(); }
  const TensorView* find(const std::string& name) const;  // nullptr when absent
  const TensorView& at(const std::string& name) const;    // throws naming file and tensor
  const std::map<std::string, std::string>& metadata() const { return metadata_; }
  std::size_t data_offset() const { return data_offset_; }  // 8 + header length

 private:
  SafetensorsFile() = default;
  void unmap() noexcept;

  std::string path_;
  void* map_ = nullptr;
  std::size_t map_bytes_ = 0;
  std::size_t data_offset_ = 0;
  std::map<std::string, TensorView> tensors_;
  std::map<std::string, std::string> metadata_;
};

// The weights of one model: either a single `model.safetensors` or a sharded checkpoint
// described by `model.safetensors.index.json` ({"weight_map": {tensor: shard file}}).
class ModelWeights {
 public:
  // `path` is a folder (index.json preferred when both exist, as transformers does), a
  // .safetensors file, or an index .json file. Throws IoError naming the file at fault.
  static ModelWeights open(const std::string& path);

  const std::string& source() const { return source_; }
  std::vector<std::string> names() const;  // sorted
  std::size_t size() const { return index_.size(); }
  std::size_t num_files() const { return files_.size(); }
  bool contains(const std::string& name) const { return index_.count(name) != 0; }
  const TensorView* find(const std::string& name) const;
  const TensorView& at(const std::string& name) const;  // "<source>: missing tensor X"
  // at() plus a shape check: "<file>: tensor X has shape [3, 4], expected [4, 4]".
  const TensorView& require(const std::string& name,
                            const std::vector<std::int64_t>& expected_shape) const;
  // Metadata of the first file (the index's "metadata" is folded in for sharded models).
  const std::map<std::string, std::string>& metadata() const { return metadata_; }

 private:
  std::string source_;
  std::vector<std::unique_ptr<SafetensorsFile>> files_;  // pointers: views must not move
  std::map<std::string, const TensorView*> index_;
  std::map<std::string, std::string> metadata_;
};

// A tensor to write. Build it from raw bytes (any dtype) or from floats converted to the
// dtype (F32/F16/BF16 only).
struct TensorData {
  std::string name;
  DType dtype = DType::F32;
  std::vector<std::int64_t> shape;
  std::vector<std::uint8_t> bytes;  // little-endian, row-major, numel * element_size

  static TensorData from_float(std::string name, DType dtype, std::vector<std::int64_t> shape,
                               const float* values, std::size_t count);
  static TensorData from_float(std::string name, DType dtype, std::vector<std::int64_t> shape,
                               const std::vector<float>& values);
  static TensorData from_bytes(std::string name, DType dtype, std::vector<std::int64_t> shape,
                               std::vector<std::uint8_t> bytes);
};

// Writes one file: tensors in sorted-name order, header padded with spaces to a multiple of
// 8 bytes (as the HF writer does, so every tensor starts 8-byte aligned in the file).
// Deterministic: same input, same bytes. Written to a temporary file then renamed.
// Throws IoError naming `path` and the tensor (duplicate name, size != shape, "__metadata__").
void write_safetensors(const std::string& path, const std::vector<TensorData>& tensors,
                       const std::map<std::string, std::string>& metadata = {});

// Splits tensors (sorted by name) into shards of at most `max_shard_bytes` of data each (a
// larger tensor gets a shard of its own), writes DIR/model-0000K-of-0000N.safetensors and
// DIR/model.safetensors.index.json with {"metadata": {"total_size": ...}, "weight_map": ...}.
// Returns the shard file names.
std::vector<std::string> write_sharded_safetensors(
    const std::string& dir, const std::vector<TensorData>& tensors, std::size_t max_shard_bytes,
    const std::map<std::string, std::string>& metadata = {});

}  // namespace bla::io
