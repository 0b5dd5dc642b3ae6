#include "bla_drone/io/safetensors.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <sstream>
#include <tuple>

#include "bla_drone/common/files.h"
#include "bla_drone/common/strings.h"

namespace bla::io {

namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {

[[noreturn]] void fail(const std::string& msg) { throw IoError(msg); }

std::uint32_t float_bits(float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, 4);
  return u;
}

float bits_float(std::uint32_t u) {
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

// The header is little-endian on disk; assemble byte by byte so the code does not depend
// on the host's byte order.
std::uint64_t read_le64(const std::uint8_t* p) {
  std::uint64_t v = 0;
  for (int i = 7; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

std::string errno_text() { return std::strerror(errno); }

}  // namespace

// ------------------------------------------------------------------ dtypes

const char* to_string(DType dtype) {
  switch (dtype) {
    case DType::F32: return "F32";
    case DType::F16: return "F16";
    case DType::BF16: return "BF16";
    case DType::I8: return "I8";
    case DType::U8: return "U8";
    case DType::I32: return "I32";
    case DType::I64: return "I64";
  }
  return "?";
}

std::size_t element_size(DType dtype) {
  switch (dtype) {
    case DType::F32: return 4;
    case DType::F16: return 2;
    case DType::BF16: return 2;
    case DType::I8: return 1;
    case DType::U8: return 1;
    case DType::I32: return 4;
    case DType::I64: return 8;
  }
  return 0;
}

DType dtype_from_string(const std::string& name, const std::string& where) {
  static const std::pair<const char*, DType> kTable[] = {
      {"F32", DType::F32}, {"F16", DType::F16}, {"BF16", DType::BF16}, {"I8", DType::I8},
      {"U8", DType::U8},   {"I32", DType::I32}, {"I64", DType::I64}};
  for (const auto& [s, d] : kTable) {
    if (name == s) return d;
  }
  fail(where + ": unsupported dtype \"" + name + "\" (supported: F32, F16, BF16, I8, U8, I32, I64)");
}

std::string shape_to_string(const std::vector<std::int64_t>& shape) {
  std::string s = "[";
  for (std::size_t i = 0; i < shape.size(); ++i) {
    if (i) s += ", ";
    s += std::to_string(shape[i]);
  }
  return s + "]";
}

std::int64_t shape_numel(const std::vector<std::int64_t>& shape, const std::string& where) {
  std::int64_t n = 1;
  for (std::int64_t d : shape) {
    if (d < 0) fail(where + ": negative dimension in shape " + shape_to_string(shape));
    if (d != 0 && n > std::numeric_limits<std::int64_t>::max() / d) {
      fail(where + ": shape " + shape_to_string(shape) + " has too many elements");
    }
    n *= d;
  }
  return n;
}

// ------------------------------------------------------------------ scalar conversions

float f16_to_float(std::uint16_t h) {
  const std::uint32_t sign = static_cast<std::uint32_t>(h & 0x8000u) << 16;
  const std::uint32_t exp = (h >> 10) & 0x1fu;
  const std::uint32_t mant = h & 0x3ffu;
  if (exp == 0) {
    // Zero or subnormal: mant * 2^-24, exact in float32.
    const float mag = std::ldexp(static_cast<float>(mant), -24);
    return sign ? -mag : mag;
  }
  if (exp == 31) {
    // Inf or NaN; the NaN payload moves to the top of the float mantissa.
    return bits_float(sign | 0x7f800000u | (mant << 13));
  }
  // Rebias the exponent: 15 -> 127.
  return bits_float(sign | ((exp + 112u) << 23) | (mant << 13));
}

std::uint16_t float_to_f16(float f) {
  const std::uint32_t x = float_bits(f);
  const std::uint16_t sign = static_cast<std::uint16_t>((x >> 16) & 0x8000u);
  const std::uint32_t ax = x & 0x7fffffffu;
  if (ax > 0x7f800000u) {
    // NaN: keep it quiet and keep the top payload bits.
    return static_cast<std::uint16_t>(sign | 0x7e00u | ((ax >> 13) & 0x3ffu));
  }
  // 65520 (0x477ff000) is the midpoint between the largest half (65504) and 2^16; ties go to
  // even, which here is the overflow, so it and everything above (inf included) is inf.
  if (ax >= 0x477ff000u) return static_cast<std::uint16_t>(sign | 0x7c00u);
  if (ax >= 0x38800000u) {
    // Normal half (|f| >= 2^-14): round the 13 dropped mantissa bits to nearest even; a
    // carry into the exponent is the correct result.
    const std::uint32_t r = ax + 0xfffu + ((ax >> 13) & 1u);
    return static_cast<std::uint16_t>(sign | ((r >> 13) - 0x1c000u));
  }
  // Subnormal half: f * 2^24 is exact in float; round it to an integer (nearest even under
  // the default rounding mode). 1024 is the smallest normal, encoded the same way.
  const float scaled = bits_float(ax) * 16777216.0f;
  return static_cast<std::uint16_t>(sign | static_cast<std::uint16_t>(std::nearbyint(scaled)));
}

float bf16_to_float(std::uint16_t b) { return bits_float(static_cast<std::uint32_t>(b) << 16); }

std::uint16_t float_to_bf16(float f) {
  const std::uint32_t x = float_bits(f);
  if ((x & 0x7fffffffu) > 0x7f800000u) {
    // Truncating could clear every remaining payload bit and turn NaN into inf.
    return static_cast<std::uint16_t>((x >> 16) | 0x0040u);
  }
  return static_cast<std::uint16_t>((x + 0x7fffu + ((x >> 16) & 1u)) >> 16);
}

// ------------------------------------------------------------------ views

// Shapes were checked for overflow when the file was opened, so a plain product suffices
// here (this is called on hot paths; no message string is built).
std::int64_t TensorView::numel() const {
  std::int64_t n = 1;
  for (std::int64_t d : shape) n *= d;
  return n;
}

void to_float(const TensorView& t, float* out) {
  const std::size_t n = t.bytes / element_size(t.dtype);
  const std::uint8_t* p = t.data;
  switch (t.dtype) {
    case DType::F32: std::memcpy(out, p, n * 4); return;
    case DType::F16:
      for (std::size_t i = 0; i < n; ++i) {
        std::uint16_t h;
        std::memcpy(&h, p + 2 * i, 2);
        out[i] = f16_to_float(h);
      }
      return;
    case DType::BF16:
      for (std::size_t i = 0; i < n; ++i) {
        std::uint16_t h;
        std::memcpy(&h, p + 2 * i, 2);
        out[i] = bf16_to_float(h);
      }
      return;
    case DType::I8:
      for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<float>(static_cast<std::int8_t>(p[i]));
      return;
    case DType::U8:
      for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<float>(p[i]);
      return;
    case DType::I32:
      for (std::size_t i = 0; i < n; ++i) {
        std::int32_t v;
        std::memcpy(&v, p + 4 * i, 4);
        out[i] = static_cast<float>(v);
      }
      return;
    case DType::I64:
      for (std::size_t i = 0; i < n; ++i) {
        std::int64_t v;
        std::memcpy(&v, p + 8 * i, 8);
        out[i] = static_cast<float>(v);
      }
      return;
  }
}

std::vector<float> to_float(const TensorView& t) {
  std::vector<float> out(t.bytes / element_size(t.dtype));
  to_float(t, out.data());
  return out;
}

// ------------------------------------------------------------------ SafetensorsFile

SafetensorsFile::SafetensorsFile(SafetensorsFile&& o) noexcept
    : path_(std::move(o.path_)),
      map_(o.map_),
      map_bytes_(o.map_bytes_),
      data_offset_(o.data_offset_),
      tensors_(std::move(o.tensors_)),
      metadata_(std::move(o.metadata_)) {
  o.map_ = nullptr;
  o.map_bytes_ = 0;
}

SafetensorsFile& SafetensorsFile::operator=(SafetensorsFile&& o) noexcept {
  if (this != &o) {
    unmap();
    path_ = std::move(o.path_);
    map_ = o.map_;
    map_bytes_ = o.map_bytes_;
    data_offset_ = o.data_offset_;
    tensors_ = std::move(o.tensors_);
    metadata_ = std::move(o.metadata_);
    o.map_ = nullptr;
    o.map_bytes_ = 0;
  }
  return *this;
}

SafetensorsFile::~SafetensorsFile() { unmap(); }

void SafetensorsFile::unmap() noexcept {
  if (map_) munmap(map_, map_bytes_);
  map_ = nullptr;
  map_bytes_ = 0;
}

SafetensorsFile SafetensorsFile::open(const std::string& path) {
  SafetensorsFile f;
  f.path_ = path;
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) fail(path + ": cannot open: " + errno_text());
  struct stat st {};
  if (fstat(fd, &st) != 0) {
    const std::string e = errno_text();
    ::close(fd);
    fail(path + ": cannot stat: " + e);
  }
  const std::size_t file_bytes = static_cast<std::size_t>(st.st_size);
  if (file_bytes < 8) {
    ::close(fd);
    fail(path + ": truncated at offset " + std::to_string(file_bytes) +
         ": the 8-byte header length needs a file of at least 8 bytes");
  }
  void* m = mmap(nullptr, file_bytes, PROT_READ, MAP_PRIVATE, fd, 0);
  const std::string map_err = errno_text();
  ::close(fd);  // the mapping keeps the file alive
  if (m == MAP_FAILED) fail(path + ": cannot mmap: " + map_err);
  f.map_ = m;  // from here on the destructor unmaps, also when validation throws
  f.map_bytes_ = file_bytes;
  const auto* base = static_cast<const std::uint8_t*>(m);

  const std::uint64_t header_len = read_le64(base);
  if (header_len > file_bytes - 8) {
    fail(path + ": truncated: header length " + std::to_string(header_len) +
         " at offset 0 runs past the end of the file (header would end at offset " +
         std::to_string(header_len + 8) + ", file has " + std::to_string(file_bytes) + " bytes)");
  }
  f.data_offset_ = 8 + static_cast<std::size_t>(header_len);
  const std::size_t data_bytes = file_bytes - f.data_offset_;

  const std::string_view header_text(reinterpret_cast<const char*>(base + 8), f.data_offset_ - 8);
  if (const std::size_t deep = bla::common::json_nesting_beyond(header_text); deep != std::string_view::npos)
    fail(path + ": JSON header nested more than " + std::to_string(bla::common::kMaxJsonNesting) +
         " levels deep at offset " + std::to_string(8 + deep));
  json header;
  try {
    header = json::parse(header_text.begin(), header_text.end());
  } catch (const json::exception& e) {
    fail(path + ": malformed JSON header (bytes 8.." + std::to_string(f.data_offset_) + "): " + e.what());
  }
  if (!header.is_object()) fail(path + ": JSON header is not an object");

  // (begin, end, name) of every tensor, to find overlaps once all are read.
  std::vector<std::tuple<std::uint64_t, std::uint64_t, std::string>> ranges;
  for (auto it = header.begin(); it != header.end(); ++it) {
    const std::string& name = it.key();
    const json& v = it.value();
    if (name == "__metadata__") {
      if (!v.is_object()) fail(path + ": __metadata__ is not an object");
      for (auto m2 = v.begin(); m2 != v.end(); ++m2) {
        if (!m2->is_string()) fail(path + ": __metadata__." + m2.key() + " is not a string");
        f.metadata_[m2.key()] = m2->get<std::string>();
      }
      continue;
    }
    const std::string where = path + ": tensor " + name;
    if (!v.is_object()) fail(where + ": entry is not an object");
    if (!v.contains("dtype") || !v["dtype"].is_string()) fail(where + ": missing or non-string \"dtype\"");
    if (!v.contains("shape") || !v["shape"].is_array()) fail(where + ": missing or non-array \"shape\"");
    if (!v.contains("data_offsets") || !v["data_offsets"].is_array() || v["data_offsets"].size() != 2) {
      fail(where + ": \"data_offsets\" must be an array [begin, end]");
    }
    TensorView t;
    t.name = name;
    t.file = path;
    t.dtype = dtype_from_string(v["dtype"].get<std::string>(), where);
    for (const json& d : v["shape"]) {
      if (!d.is_number_integer() || d.get<std::int64_t>() < 0) {
        fail(where + ": shape " + v["shape"].dump() + " must hold non-negative integers");
      }
      t.shape.push_back(d.get<std::int64_t>());
    }
    const json& off = v["data_offsets"];
    if (!off[0].is_number_unsigned() || !off[1].is_number_unsigned()) {
      fail(where + ": data_offsets " + off.dump() + " must be non-negative integers");
    }
    const std::uint64_t b = off[0].get<std::uint64_t>();
    const std::uint64_t e = off[1].get<std::uint64_t>();
    const std::string off_text = "data_offsets [" + std::to_string(b) + ", " + std::to_string(e) + "]";
    if (e < b) fail(where + ": " + off_text + " end before begin");
    if (e > data_bytes) {
      // Most often a truncated download: say where the data would have had to reach.
      fail(where + ": " + off_text + " exceed the " + std::to_string(data_bytes) +
           " data bytes (file truncated? the tensor would end at file offset " +
           std::to_string(f.data_offset_ + e) + ", the file ends at " + std::to_string(file_bytes) + ")");
    }
    const std::int64_t numel = shape_numel(t.shape, where);
    // numel fits int64, numel x element size may not: [2^62] of F32 would wrap to 0 bytes.
    std::uint64_t want = 0;
    if (__builtin_mul_overflow(static_cast<std::uint64_t>(numel), element_size(t.dtype), &want))
      fail(where + ": shape " + shape_to_string(t.shape) + " of " + to_string(t.dtype) + " has more than 2^64 bytes");
    if (e - b != want) {
      fail(where + ": " + off_text + " hold " + std::to_string(e - b) + " bytes but shape " +
           shape_to_string(t.shape) + " of " + to_string(t.dtype) + " needs " + std::to_string(want));
    }
    t.data = base + f.data_offset_ + b;
    t.bytes = static_cast<std::size_t>(e - b);
    ranges.emplace_back(b, e, name);
    f.tensors_.emplace(name, std::move(t));
  }
  std::sort(ranges.begin(), ranges.end());
  for (std::size_t i = 1; i < ranges.size(); ++i) {
    const auto& [pb, pe, pn] = ranges[i - 1];
    const auto& [cb, ce, cn] = ranges[i];
    // Empty tensors occupy no bytes and cannot overlap anything.
    if (cb < pe && ce > cb && pe > pb) {
      fail(path + ": tensor " + cn + ": data_offsets [" + std::to_string(cb) + ", " + std::to_string(ce) +
           "] overlap tensor " + pn + " [" + std::to_string(pb) + ", " + std::to_string(pe) + "]");
    }
  }
  return f;
}

std::vector<std::string> SafetensorsFile::names() const {
  std::vector<std::string> out;
  out.reserve(tensors_.size());
  for (const auto& kv : tensors_) out.push_back(kv.first);
  return out;
}

const TensorView* SafetensorsFile::find(const std::string& name) const {
  auto it = tensors_.find(name);
  return it == tensors_.end() ? nullptr : &it->second;
}

const TensorView& SafetensorsFile::at(const std::string& name) const {
  const TensorView* t = find(name);
  if (!t) fail(path_ + ": missing tensor " + name);
  return *t;
}

// ------------------------------------------------------------------ ModelWeights

ModelWeights ModelWeights::open(const std::string& path) {
  ModelWeights w;
  std::error_code ec;
  std::string index_path;
  std::string single_path;
  if (fs::is_directory(path, ec)) {
    const fs::path idx = fs::path(path) / "model.safetensors.index.json";
    const fs::path one = fs::path(path) / "model.safetensors";
    if (fs::exists(idx, ec)) {
      index_path = idx.string();
    } else if (fs::exists(one, ec)) {
      single_path = one.string();
    } else {
      fail(path + ": no model.safetensors or model.safetensors.index.json in this folder");
    }
  } else if (path.size() >= 5 && path.compare(path.size() - 5, 5, ".json") == 0) {
    index_path = path;
  } else {
    single_path = path;
  }

  if (!single_path.empty()) {
    w.source_ = single_path;
    w.files_.push_back(std::make_unique<SafetensorsFile>(SafetensorsFile::open(single_path)));
    for (const std::string& n : w.files_[0]->names()) w.index_[n] = w.files_[0]->find(n);
    w.metadata_ = w.files_[0]->metadata();
    return w;
  }

  w.source_ = index_path;
  const std::string index_text = bla::common::read_file<IoError>(index_path);
  if (const std::size_t deep = bla::common::json_nesting_beyond(index_text); deep != std::string::npos)
    fail(index_path + ": JSON nested more than " + std::to_string(bla::common::kMaxJsonNesting) +
         " levels deep at byte " + std::to_string(deep));
  json idx;
  try {
    idx = json::parse(index_text);
  } catch (const json::exception& e) {
    fail(index_path + ": malformed JSON: " + e.what());
  }
  if (!idx.is_object() || !idx.contains("weight_map") || !idx["weight_map"].is_object()) {
    fail(index_path + ": field weight_map missing or not an object");
  }
  const fs::path dir = fs::path(index_path).parent_path();
  std::map<std::string, SafetensorsFile*> shards;  // shard file name -> opened file
  for (auto it = idx["weight_map"].begin(); it != idx["weight_map"].end(); ++it) {
    if (!it->is_string()) fail(index_path + ": weight_map." + it.key() + " is not a string");
    const std::string shard = it->get<std::string>();
    auto s = shards.find(shard);
    if (s == shards.end()) {
      // A shard that cannot be opened raises its own IoError, which names the shard file.
      w.files_.push_back(std::make_unique<SafetensorsFile>(SafetensorsFile::open((dir / shard).string())));
      s = shards.emplace(shard, w.files_.back().get()).first;
    }
    const TensorView* t = s->second->find(it.key());
    if (!t) {
      fail(index_path + ": tensor " + it.key() + " is mapped to shard " + shard +
           ", which does not contain it");
    }
    w.index_[it.key()] = t;
  }
  if (!w.files_.empty()) w.metadata_ = w.files_[0]->metadata();
  if (idx.contains("metadata") && idx["metadata"].is_object()) {
    for (auto it = idx["metadata"].begin(); it != idx["metadata"].end(); ++it) {
      w.metadata_[it.key()] = it->is_string() ? it->get<std::string>() : it->dump();
    }
  }
  return w;
}

std::vector<std::string> ModelWeights::names() const {
  std::vector<std::string> out;
  out.reserve(index_.size());
  for (const auto& kv : index_) out.push_back(kv.first);
  return out;
}

const TensorView* ModelWeights::find(const std::string& name) const {
  auto it = index_.find(name);
  return it == index_.end() ? nullptr : it->second;
}

const TensorView& ModelWeights::at(const std::string& name) const {
  const TensorView* t = find(name);
  if (!t) fail(source_ + ": missing tensor " + name);
  return *t;
}

const TensorView& ModelWeights::require(const std::string& name,
                                        const std::vector<std::int64_t>& expected_shape) const {
  const TensorView& t = at(name);
  if (t.shape != expected_shape) {
    fail(t.file + ": tensor " + name + " has shape " + shape_to_string(t.shape) + ", expected " +
         shape_to_string(expected_shape));
  }
  return t;
}

// ------------------------------------------------------------------ writer

TensorData TensorData::from_float(std::string name, DType dtype, std::vector<std::int64_t> shape,
                                  const float* values, std::size_t count) {
  const std::string where = "tensor " + name;
  const std::int64_t n = shape_numel(shape, where);
  if (static_cast<std::size_t>(n) != count) {
    fail(where + ": " + std::to_string(count) + " values for shape " + shape_to_string(shape));
  }
  TensorData t;
  t.dtype = dtype;
  t.bytes.resize(count * element_size(dtype));
  switch (dtype) {
    case DType::F32:
      if (count) std::memcpy(t.bytes.data(), values, count * 4);
      break;
    case DType::F16:
      for (std::size_t i = 0; i < count; ++i) {
        const std::uint16_t h = float_to_f16(values[i]);
        std::memcpy(t.bytes.data() + 2 * i, &h, 2);
      }
      break;
    case DType::BF16:
      for (std::size_t i = 0; i < count; ++i) {
        const std::uint16_t h = float_to_bf16(values[i]);
        std::memcpy(t.bytes.data() + 2 * i, &h, 2);
      }
      break;
    default:
      fail(where + ": cannot convert floats to " + std::string(to_string(dtype)) +
           " (use from_bytes for integer tensors)");
  }
  t.name = std::move(name);
  t.shape = std::move(shape);
  return t;
}

TensorData TensorData::from_float(std::string name, DType dtype, std::vector<std::int64_t> shape,
                                  const std::vector<float>& values) {
  return from_float(std::move(name), dtype, std::move(shape), values.data(), values.size());
}

TensorData TensorData::from_bytes(std::string name, DType dtype, std::vector<std::int64_t> shape,
                                  std::vector<std::uint8_t> bytes) {
  TensorData t;
  t.name = std::move(name);
  t.dtype = dtype;
  t.shape = std::move(shape);
  t.bytes = std::move(bytes);
  return t;
}

void write_safetensors(const std::string& path, const std::vector<TensorData>& tensors,
                       const std::map<std::string, std::string>& metadata) {
  // Sorted order makes the file a function of the contents, not of the caller's order.
  std::vector<const TensorData*> order;
  order.reserve(tensors.size());
  for (const TensorData& t : tensors) order.push_back(&t);
  std::sort(order.begin(), order.end(),
            [](const TensorData* a, const TensorData* b) { return a->name < b->name; });

  json header = json::object();
  if (!metadata.empty()) {
    json m = json::object();
    for (const auto& [k, v] : metadata) m[k] = v;
    header["__metadata__"] = m;
  }
  std::uint64_t offset = 0;
  for (std::size_t i = 0; i < order.size(); ++i) {
    const TensorData& t = *order[i];
    const std::string where = path + ": tensor " + t.name;
    if (t.name.empty() || t.name == "__metadata__") fail(where + ": reserved or empty name");
    if (i && order[i - 1]->name == t.name) fail(where + ": duplicate tensor name");
    const std::uint64_t want = static_cast<std::uint64_t>(shape_numel(t.shape, where)) * element_size(t.dtype);
    if (t.bytes.size() != want) {
      fail(where + ": " + std::to_string(t.bytes.size()) + " bytes but shape " + shape_to_string(t.shape) +
           " of " + to_string(t.dtype) + " needs " + std::to_string(want));
    }
    header[t.name] = {{"dtype", to_string(t.dtype)},
                      {"shape", t.shape},
                      {"data_offsets", {offset, offset + want}}};
    offset += want;
  }
  std::string text = header.dump();  // compact; nlohmann sorts object keys
  // Pad with spaces (valid JSON whitespace) so the data starts 8-byte aligned.
  text.append((8 - text.size() % 8) % 8, ' ');

  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) fail(path + ": cannot create " + tmp);
    std::uint8_t len[8];
    std::uint64_t n = text.size();
    for (int i = 0; i < 8; ++i) len[i] = static_cast<std::uint8_t>(n >> (8 * i));
    out.write(reinterpret_cast<const char*>(len), 8);
    out.write(text.data(), static_cast<std::streamsize>(text.size()));
    for (const TensorData* t : order) {
      out.write(reinterpret_cast<const char*>(t->bytes.data()), static_cast<std::streamsize>(t->bytes.size()));
    }
    out.flush();
    if (!out) {
      std::remove(tmp.c_str());
      fail(path + ": write failed");
    }
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    std::remove(tmp.c_str());
    fail(path + ": cannot rename " + tmp + ": " + ec.message());
  }
}

std::vector<std::string> write_sharded_safetensors(const std::string& dir,
                                                   const std::vector<TensorData>& tensors,
                                                   std::size_t max_shard_bytes,
                                                   const std::map<std::string, std::string>& metadata) {
  std::vector<const TensorData*> order;
  for (const TensorData& t : tensors) order.push_back(&t);
  std::sort(order.begin(), order.end(),
            [](const TensorData* a, const TensorData* b) { return a->name < b->name; });
  std::vector<std::vector<TensorData>> groups;
  std::size_t group_bytes = 0;
  std::uint64_t total = 0;
  for (const TensorData* t : order) {
    if (groups.empty() || (group_bytes + t->bytes.size() > max_shard_bytes && group_bytes > 0)) {
      groups.emplace_back();
      group_bytes = 0;
    }
    groups.back().push_back(*t);
    group_bytes += t->bytes.size();
    total += t->bytes.size();
  }
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) fail(dir + ": cannot create folder: " + ec.message());
  std::vector<std::string> names;
  json weight_map = json::object();
  for (std::size_t i = 0; i < groups.size(); ++i) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "model-%05zu-of-%05zu.safetensors", i + 1, groups.size());
    names.emplace_back(buf);
    write_safetensors((fs::path(dir) / buf).string(), groups[i], metadata);
    for (const TensorData& t : groups[i]) weight_map[t.name] = buf;
  }
  const json index = {{"metadata", {{"total_size", total}}}, {"weight_map", weight_map}};
  const std::string index_path = (fs::path(dir) / "model.safetensors.index.json").string();
  std::ofstream out(index_path, std::ios::trunc);
  out << index.dump(2) << "\n";
  if (!out) fail(index_path + ": write failed");
  return names;
}

}  // namespace bla::io
