// Thread pool, packed weight storage and the linear-layer kernels (see kernels.h).
#include "bla_drone/lm/kernels.h"

#include <algorithm>
#include <atomic>
#include <cctype>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdlib>
#include <cpuid.h>
#include <cstring>
#include <exception>
#include <immintrin.h>
#include <mutex>
#include <sys/mman.h>
#include <sys/syscall.h>
#include <unistd.h>
#include <thread>
#include <utility>

namespace bla::lm {

// The weight-file types of bla::io, used throughout this file.
using io::DType;
using io::TensorView;
using io::bf16_to_float;
using io::element_size;
using io::f16_to_float;
using io::float_to_bf16;
using io::float_to_f16;
using io::shape_to_string;
using io::to_float;

// ------------------------------------------------------------------ formats

const char* to_string(WeightFormat format) {
  switch (format) {
    case WeightFormat::F32: return "f32";
    case WeightFormat::BF16: return "bf16";
    case WeightFormat::Q8: return "q8";
  }
  return "?";
}

WeightFormat weight_format_from_string(const std::string& name) {
  std::string s;
  for (char c : name) s.push_back(static_cast<char>(std::tolower(static_cast<unsigned char>(c))));
  if (s == "f32" || s == "fp32") return WeightFormat::F32;
  if (s == "bf16") return WeightFormat::BF16;
  if (s == "q8" || s == "int8" || s == "q8_0") return WeightFormat::Q8;
  throw LmError("unknown weight format \"" + name + "\" (expected f32, bf16 or q8)");
}

// ------------------------------------------------------------------ packed matrix

namespace {

constexpr std::size_t kQ8BlockBytes = 2 + kQ8Block;  // fp16 scale + 32 int8

struct AlignedFree {
  void operator()(std::uint8_t* p) const { std::free(p); }
};

// 64-byte aligned, with one spare cache line so vector loads that run a little past the
// last row stay inside the allocation; the spare line is zeroed, the rest is written by the
// caller. Large matrices are 2 MB aligned and asked to be backed by transparent huge pages:
// on this VM first-touch page faults run at about 0.1 GB/s with 4 KB pages and twice that
// with huge pages, which dominates model loading; fewer TLB misses also help the decode
// pass.
std::unique_ptr<std::uint8_t[], AlignedFree> aligned_bytes(std::size_t bytes) {
  constexpr std::size_t kHuge = std::size_t{2} << 20;
  const bool huge = bytes >= 2 * kHuge;
  const std::size_t align = huge ? kHuge : 64;
  const std::size_t size = (bytes + 64 + align - 1) / align * align;
  auto* p = static_cast<std::uint8_t*>(std::aligned_alloc(align, size));
  if (!p) throw LmError("PackedMatrix: cannot allocate " + std::to_string(bytes) + " bytes");
#ifdef MADV_HUGEPAGE
  if (huge) madvise(p, size, MADV_HUGEPAGE);  // a hint: failure just means small pages
#endif
  std::memset(p + bytes, 0, size - bytes);
  return std::unique_ptr<std::uint8_t[], AlignedFree>(p);
}

// GGML's quantize_row_q8_0 reference: d = amax / 127, id = 1 / d (0 when d is 0),
// q = roundf(w * id) (halves away from zero); the block keeps d as fp16. Vectorized with the
// same float operations: roundf is trunc(v) plus sign(v) when |v - trunc(v)| >= 0.5, and
// v - trunc(v) is exact, so the bytes equal the scalar reference's.
void quantize_q8_block(const float* w, std::uint8_t* block) {
  const __m256 sign_mask = _mm256_set1_ps(-0.0f);
  __m256 v[4];
  __m256 m = _mm256_setzero_ps();
  for (int k = 0; k < 4; ++k) {
    v[k] = _mm256_loadu_ps(w + 8 * k);
    m = _mm256_max_ps(m, _mm256_andnot_ps(sign_mask, v[k]));
  }
  __m128 m4 = _mm_max_ps(_mm256_castps256_ps128(m), _mm256_extractf128_ps(m, 1));
  m4 = _mm_max_ps(m4, _mm_movehl_ps(m4, m4));
  m4 = _mm_max_ss(m4, _mm_movehdup_ps(m4));
  const float amax = _mm_cvtss_f32(m4);
  const float d = amax / 127.0f;
  const float id = d != 0.0f ? 1.0f / d : 0.0f;
  const std::uint16_t h = float_to_f16(d);
  std::memcpy(block, &h, 2);
  const __m256 vid = _mm256_set1_ps(id);
  const __m256 half = _mm256_set1_ps(0.5f);
  const __m256 one = _mm256_set1_ps(1.0f);
  __m256i q[4];
  for (int k = 0; k < 4; ++k) {
    const __m256 x = _mm256_mul_ps(v[k], vid);
    const __m256 t = _mm256_round_ps(x, _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC);
    const __m256 frac = _mm256_andnot_ps(sign_mask, _mm256_sub_ps(x, t));
    const __m256 up = _mm256_and_ps(_mm256_cmp_ps(frac, half, _CMP_GE_OQ),
                                    _mm256_or_ps(one, _mm256_and_ps(sign_mask, x)));
    q[k] = _mm256_cvttps_epi32(_mm256_add_ps(t, up));
  }
  const __m256i packed = _mm256_permutevar8x32_epi32(
      _mm256_packs_epi16(_mm256_packs_epi32(q[0], q[1]), _mm256_packs_epi32(q[2], q[3])),
      _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7));
  _mm256_storeu_si256(reinterpret_cast<__m256i*>(block + 2), packed);
}

// ---- Q8 panels (see WeightLayout): panel p holds rows [16p, 16p + 16) as
//   [nb blocks][8 groups of 4 columns][16 rows][4 bytes]  quants + 128 (unsigned), then
//   [nb blocks][16 rows]                                   fp16 scales,
// so a block's quants are 8 whole 64-byte lines and one panel is nb * 16 * 34 bytes.
constexpr std::size_t kPanelBlockQuants = kPanelRows * kQ8Block;  // 512 bytes
constexpr std::size_t kPanelBlockBytes = kPanelRows * kQ8BlockBytes;  // 544 bytes

inline std::size_t panel_bytes(std::int64_t nb) { return static_cast<std::size_t>(nb) * kPanelBlockBytes; }

// Writes GGML block bytes (fp16 scale, 32 int8) as row r's block b of a panel matrix.
void panel_put_block(std::uint8_t* data, std::int64_t nb, std::int64_t r, std::int64_t b,
                     const std::uint8_t* block) {
  std::uint8_t* panel = data + static_cast<std::size_t>(r / kPanelRows) * panel_bytes(nb);
  const std::size_t lane = static_cast<std::size_t>(r % kPanelRows);
  std::uint8_t* quants = panel + static_cast<std::size_t>(b) * kPanelBlockQuants + 4 * lane;
  for (int g = 0; g < kQ8Block / 4; ++g)
    for (int i = 0; i < 4; ++i) quants[64 * g + i] = static_cast<std::uint8_t>(block[2 + 4 * g + i] ^ 0x80u);
  std::memcpy(panel + static_cast<std::size_t>(nb) * kPanelBlockQuants + (static_cast<std::size_t>(b) * kPanelRows + lane) * 2,
              block, 2);
}

// The inverse: row r's block b as GGML block bytes.
void panel_get_block(const std::uint8_t* data, std::int64_t nb, std::int64_t r, std::int64_t b,
                     std::uint8_t* block) {
  const std::uint8_t* panel = data + static_cast<std::size_t>(r / kPanelRows) * panel_bytes(nb);
  const std::size_t lane = static_cast<std::size_t>(r % kPanelRows);
  const std::uint8_t* quants = panel + static_cast<std::size_t>(b) * kPanelBlockQuants + 4 * lane;
  for (int g = 0; g < kQ8Block / 4; ++g)
    for (int i = 0; i < 4; ++i) block[2 + 4 * g + i] = static_cast<std::uint8_t>(quants[64 * g + i] ^ 0x80u);
  std::memcpy(block,
              panel + static_cast<std::size_t>(nb) * kPanelBlockQuants + (static_cast<std::size_t>(b) * kPanelRows + lane) * 2,
              2);
}

// Row r of a Q8 panel matrix as GGML block bytes (nb blocks of 34 bytes).
void panel_get_row(const std::uint8_t* data, std::int64_t nb, std::int64_t r, std::uint8_t* row) {
  for (std::int64_t b = 0; b < nb; ++b) panel_get_block(data, nb, r, b, row + b * kQ8BlockBytes);
}

// An empty panel row: zero scale, quants 0 (stored as 128).
void panel_clear_row(std::uint8_t* data, std::int64_t nb, std::int64_t r) {
  std::uint8_t zero[kQ8BlockBytes] = {};
  for (std::int64_t b = 0; b < nb; ++b) panel_put_block(data, nb, r, b, zero);
}

// ---- BF16 panels: panel p holds rows [16p, 16p + 16) as [cols / 2 column pairs][16 rows]
// [2 bf16], one 64-byte line per column pair; a panel is 32 * cols bytes.
inline std::size_t bf16_panel_bytes(std::int64_t cols) { return static_cast<std::size_t>(cols) * 2 * kPanelRows; }
inline std::size_t bf16_panel_offset(std::int64_t cols, std::int64_t r, std::int64_t c) {
  return static_cast<std::size_t>(r / kPanelRows) * bf16_panel_bytes(cols) + static_cast<std::size_t>(c / 2) * 64 +
         static_cast<std::size_t>(r % kPanelRows) * 4 + static_cast<std::size_t>(c % 2) * 2;
}
// Row r of a bf16 panel matrix as a row-major row of cols bf16 values (bytes).
void bf16_panel_get_row(const std::uint8_t* data, std::int64_t cols, std::int64_t r, std::uint8_t* row) {
  for (std::int64_t c = 0; c < cols; ++c) std::memcpy(row + 2 * c, data + bf16_panel_offset(cols, r, c), 2);
}

// Whether WeightLayout::Auto means panels now, per format (defined with the instruction-set
// choice below).
bool q8_panels_preferred();
bool bf16_panels_preferred();
bool bf16_panels_runnable();  // the CPU has AVX-512 BF16

}  // namespace

struct PackedMatrix::Impl {
  std::int64_t rows = 0;
  std::int64_t cols = 0;
  WeightFormat format = WeightFormat::F32;
  bool panels = false;  // Q8 or BF16 in WeightLayout::Panels (row() is then meaningless)
  std::size_t bytes = 0;
  std::size_t row_bytes = 0;
  std::unique_ptr<std::uint8_t[], AlignedFree> data;

  std::int64_t blocks() const { return cols / kQ8Block; }

  const std::uint8_t* row(std::int64_t r) const {
    return data.get() + static_cast<std::size_t>(r) * row_bytes;
  }
  std::uint8_t* row(std::int64_t r) { return data.get() + static_cast<std::size_t>(r) * row_bytes; }

  // Stores rows [r0, r0 + count) from float values [count, cols].
  void store_rows(std::int64_t r0, std::int64_t count, const float* values) {
    for (std::int64_t i = 0; i < count; ++i) {
      const float* v = values + i * cols;
      std::uint8_t* dst = row(r0 + i);
      switch (format) {
        case WeightFormat::F32: std::memcpy(dst, v, static_cast<std::size_t>(cols) * 4); break;
        case WeightFormat::BF16:
          for (std::int64_t c = 0; c < cols; ++c) {
            const std::uint16_t b = float_to_bf16(v[c]);
            std::memcpy(panels ? data.get() + bf16_panel_offset(cols, r0 + i, c) : dst + 2 * c, &b, 2);
          }
          break;
        case WeightFormat::Q8:
          if (panels) {
            std::uint8_t block[kQ8BlockBytes];
            for (std::int64_t b = 0; b < blocks(); ++b) {
              quantize_q8_block(v + b * kQ8Block, block);
              panel_put_block(data.get(), blocks(), r0 + i, b, block);
            }
          } else {
            for (std::int64_t b = 0; b < blocks(); ++b)
              quantize_q8_block(v + b * kQ8Block, dst + b * kQ8BlockBytes);
          }
          break;
      }
    }
  }

  // Row r's blocks as GGML bytes (Q8).
  void q8_row(std::int64_t r, std::uint8_t* out) const {
    if (!panels) {
      std::memcpy(out, row(r), row_bytes);
      return;
    }
    panel_get_row(data.get(), blocks(), r, out);
  }

  static std::unique_ptr<Impl> make(std::int64_t rows, std::int64_t cols, WeightFormat format,
                                    WeightLayout layout, const std::string& what) {
    if (rows <= 0 || cols <= 0)
      throw LmError(what + ": weight shape [" + std::to_string(rows) + ", " +
                    std::to_string(cols) + "] has an empty dimension");
    if (format == WeightFormat::Q8 && cols % kQ8Block != 0)
      throw LmError(what + ": q8 needs the column count (" + std::to_string(cols) +
                    ") to be a multiple of " + std::to_string(kQ8Block));
    auto impl = std::make_unique<Impl>();
    impl->rows = rows;
    impl->cols = cols;
    impl->format = format;
    switch (format) {
      case WeightFormat::F32: impl->row_bytes = static_cast<std::size_t>(cols) * 4; break;
      case WeightFormat::BF16: impl->row_bytes = static_cast<std::size_t>(cols) * 2; break;
      case WeightFormat::Q8:
        impl->row_bytes = static_cast<std::size_t>(cols / kQ8Block) * kQ8BlockBytes;
        break;
    }
    if (format == WeightFormat::BF16 && layout == WeightLayout::Panels && cols % 2 != 0)
      throw LmError(what + ": bf16 panels need an even column count (" + std::to_string(cols) + ")");
    switch (format) {
      case WeightFormat::F32: break;
      case WeightFormat::BF16:
        impl->panels = layout == WeightLayout::Panels ||
                       (layout == WeightLayout::Auto && cols % 2 == 0 && bf16_panels_preferred());
        break;
      case WeightFormat::Q8:
        impl->panels = layout == WeightLayout::Panels || (layout == WeightLayout::Auto && q8_panels_preferred());
        break;
    }
    const std::int64_t stored_rows =
        impl->panels ? (rows + kPanelRows - 1) / kPanelRows * kPanelRows : rows;
    impl->bytes = impl->row_bytes * static_cast<std::size_t>(stored_rows);
    impl->data = aligned_bytes(impl->bytes);
    // Padding rows: zero (a Q8 quant of zero is stored as 128).
    if (impl->panels && format == WeightFormat::BF16 && stored_rows > rows) {
      const std::size_t last = bf16_panel_bytes(cols);  // the padding rows' values lie in the last panel
      std::memset(impl->data.get() + impl->bytes - last, 0, last);
    }
    if (impl->panels && format == WeightFormat::Q8)
      for (std::int64_t r = rows; r < stored_rows; ++r) panel_clear_row(impl->data.get(), impl->blocks(), r);
    return impl;
  }
};

PackedMatrix::PackedMatrix() = default;
PackedMatrix::~PackedMatrix() = default;
PackedMatrix::PackedMatrix(PackedMatrix&&) noexcept = default;
PackedMatrix& PackedMatrix::operator=(PackedMatrix&&) noexcept = default;

PackedMatrix PackedMatrix::from_float(const float* values, std::int64_t rows, std::int64_t cols,
                                      WeightFormat format, WeightLayout layout) {
  PackedMatrix m;
  m.impl_ = Impl::make(rows, cols, format, layout, "PackedMatrix::from_float");
  m.impl_->store_rows(0, rows, values);
  return m;
}

PackedMatrix PackedMatrix::from_tensor(const TensorView& tensor, WeightFormat format, WeightLayout layout) {
  const std::string what = tensor.file + ": tensor " + tensor.name;
  if (tensor.shape.size() != 2)
    throw LmError(what + " has shape " + shape_to_string(tensor.shape) +
                  ", a linear weight must be 2-D");
  if (tensor.dtype != DType::F32 && tensor.dtype != DType::F16 && tensor.dtype != DType::BF16)
    throw LmError(what + " has dtype " + std::string(to_string(tensor.dtype)) +
                  ", expected F32, F16 or BF16");
  const std::int64_t rows = tensor.shape[0];
  const std::int64_t cols = tensor.shape[1];
  PackedMatrix m;
  m.impl_ = Impl::make(rows, cols, format, layout, what);
  if (tensor.bytes != static_cast<std::size_t>(rows * cols) * element_size(tensor.dtype))
    throw LmError(what + ": " + std::to_string(tensor.bytes) + " bytes do not match shape " +
                  shape_to_string(tensor.shape));
  // Convert in slices of rows so a 150k-row embedding never needs a full fp32 copy.
  const std::int64_t slice = std::max<std::int64_t>(1, (std::int64_t{1} << 20) / cols);
  std::vector<float> buf(static_cast<std::size_t>(std::min(slice, rows) * cols));
  const std::size_t esize = element_size(tensor.dtype);
  for (std::int64_t r0 = 0; r0 < rows; r0 += slice) {
    const std::int64_t count = std::min(slice, rows - r0);
    TensorView part;
    part.name = tensor.name;
    part.dtype = tensor.dtype;
    part.shape = {count, cols};
    part.data = tensor.data + static_cast<std::size_t>(r0 * cols) * esize;
    part.bytes = static_cast<std::size_t>(count * cols) * esize;
    part.file = tensor.file;
    to_float(part, buf.data());
    m.impl_->store_rows(r0, count, buf.data());
  }
  return m;
}

std::int64_t PackedMatrix::rows() const { return impl_ ? impl_->rows : 0; }
std::int64_t PackedMatrix::cols() const { return impl_ ? impl_->cols : 0; }
WeightFormat PackedMatrix::format() const { return impl_ ? impl_->format : WeightFormat::F32; }
WeightLayout PackedMatrix::layout() const { return impl_ && impl_->panels ? WeightLayout::Panels : WeightLayout::Rows; }
std::size_t PackedMatrix::bytes() const { return impl_ ? impl_->bytes : 0; }

void PackedMatrix::row_to_float(std::int64_t r, float* out) const {
  if (!impl_ || r < 0 || r >= impl_->rows)
    throw LmError("PackedMatrix::row_to_float: row " + std::to_string(r) + " outside [0, " +
                  std::to_string(rows()) + ")");
  const std::int64_t cols = impl_->cols;
  const std::uint8_t* src = impl_->panels ? nullptr : impl_->row(r);
  switch (impl_->format) {
    case WeightFormat::F32: std::memcpy(out, src, static_cast<std::size_t>(cols) * 4); break;
    case WeightFormat::BF16:
      for (std::int64_t c = 0; c < cols; ++c) {
        std::uint16_t b;
        std::memcpy(&b, impl_->panels ? impl_->data.get() + bf16_panel_offset(cols, r, c) : src + 2 * c, 2);
        out[c] = bf16_to_float(b);
      }
      break;
    case WeightFormat::Q8:
      for (std::int64_t b = 0; b < cols / kQ8Block; ++b) {
        std::uint8_t unpacked[kQ8BlockBytes];
        if (impl_->panels) panel_get_block(impl_->data.get(), impl_->blocks(), r, b, unpacked);
        const std::uint8_t* blk = impl_->panels ? unpacked : src + b * kQ8BlockBytes;
        std::uint16_t h;
        std::memcpy(&h, blk, 2);
        const float d = f16_to_float(h);
        for (int i = 0; i < kQ8Block; ++i)
          out[b * kQ8Block + i] = d * static_cast<float>(static_cast<std::int8_t>(blk[2 + i]));
      }
      break;
  }
}

void PackedMatrix::q8_row_blocks(std::int64_t r, std::uint8_t* out) const {
  if (!impl_ || impl_->format != WeightFormat::Q8)
    throw LmError(std::string("PackedMatrix::q8_row_blocks: the matrix is ") + to_string(format()) + ", not q8");
  if (r < 0 || r >= impl_->rows)
    throw LmError("PackedMatrix::q8_row_blocks: row " + std::to_string(r) + " outside [0, " +
                  std::to_string(rows()) + ")");
  impl_->q8_row(r, out);
}

const std::uint16_t* PackedMatrix::raw_bf16() const {
  if (!impl_ || impl_->format != WeightFormat::BF16 || impl_->panels) return nullptr;
  return reinterpret_cast<const std::uint16_t*>(impl_->data.get());
}

const float* PackedMatrix::raw_f32() const {
  if (!impl_ || impl_->format != WeightFormat::F32) return nullptr;
  return reinterpret_cast<const float*>(impl_->data.get());
}

// ------------------------------------------------------------------ products

namespace {

// The kernels below use AVX2 + FMA + F16C, which the build targets (x86-64-v3); an AVX-512
// VNNI set further down is chosen at run time where the CPU has it.
//
// For a given instruction set and token count, every output element (weight row r, token
// t) is accumulated by the same instruction sequence whatever tile it falls in, so results
// do not depend on the thread count, on tile boundaries, or on whether it came from matmul
// or matmul_rows.

// Activations quantized like GGML's q8_0 rows: per 32 values a float scale dx = max|x| / 127
// and 32 int8 q = round(x / dx); |q| is kept too for the AVX2 tile's maddubs sign trick
// (quantize_acts with_abs; the AVX-512 and AMX kernels do not read it).
struct QuantizedActs {
  std::int64_t nb = 0;              // blocks per row
  std::vector<float> scale;         // [n, nb]
  std::vector<std::int8_t> values;  // [n, cols]
  std::vector<std::uint8_t> absv;   // [n, cols], |values|
  // AVX-512 layout (see q8_tile_512): token pairs interleaved per block.
  std::vector<std::int8_t> pairx;   // [ceil(n / 2), nb, 64]
  std::vector<float> pairdx;        // [ceil(n / 2), nb, 16]
  std::vector<float> corr;          // [n, nb]: -128 * dx * sum of the block's q
  // AVX-512 decode layout (n == 1, see q8_decode_512), per block 8 lanes:
  std::vector<std::int32_t> bias;   // [nb, 8]: -128 * (sum of each lane's 4 values of q)
  std::vector<float> dx8;           // [nb, 8]: dx repeated
  // AMX layouts (see the AMX section), tokens in tiles of 16, missing tokens zero:
  std::vector<std::int32_t> amx_q;  // q8: [tiles, nb, 8, 16], 4 int8 of K per token
  std::vector<float> amx_dx;        // q8: [tiles, nb, 16], dx per token
  std::vector<std::uint16_t> amx_x; // bf16: [3 (hi, mid, lo), tiles, cols / 32, 16, 16, 2]
  // Q8 panels (see q8_panel_512): [n, nb], -128 * the sum of each block's q.
  std::vector<std::int32_t> panel_bias;
  // BF16 panels (see build_bf16_parts): [groups, kBf16Parts, cols / 2, bf16_group] bf16
  // pairs, x = hi + lo + (rest).
  std::vector<std::uint32_t> bf16_parts;
  std::int64_t bf16_group = 0;
};

void quantize_acts(const float* x, std::int64_t n, std::int64_t cols, bool with_abs, QuantizedActs& out) {
  const std::int64_t nb = cols / kQ8Block;
  out.nb = nb;
  out.scale.resize(static_cast<std::size_t>(n * nb));
  out.values.resize(static_cast<std::size_t>(n * cols));
  if (with_abs) out.absv.resize(static_cast<std::size_t>(n * cols));
  const __m256 sign_mask = _mm256_set1_ps(-0.0f);
  const __m256i perm = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
  for (std::int64_t i = 0; i < n * nb; ++i) {
    const float* v = x + i * kQ8Block;  // rows are contiguous, cols % 32 == 0
    const __m256 v0 = _mm256_loadu_ps(v), v1 = _mm256_loadu_ps(v + 8);
    const __m256 v2 = _mm256_loadu_ps(v + 16), v3 = _mm256_loadu_ps(v + 24);
    __m256 m = _mm256_max_ps(_mm256_andnot_ps(sign_mask, v0), _mm256_andnot_ps(sign_mask, v1));
    m = _mm256_max_ps(m, _mm256_max_ps(_mm256_andnot_ps(sign_mask, v2),
                                       _mm256_andnot_ps(sign_mask, v3)));
    __m128 m4 = _mm_max_ps(_mm256_castps256_ps128(m), _mm256_extractf128_ps(m, 1));
    m4 = _mm_max_ps(m4, _mm_movehl_ps(m4, m4));
    m4 = _mm_max_ss(m4, _mm_movehdup_ps(m4));
    const float amax = _mm_cvtss_f32(m4);
    const float d = amax / 127.0f;
    const float id = d != 0.0f ? 1.0f / d : 0.0f;
    out.scale[static_cast<std::size_t>(i)] = d;
    const __m256 s = _mm256_set1_ps(id);
    constexpr int kRound = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;
    const __m256i i0 = _mm256_cvtps_epi32(_mm256_round_ps(_mm256_mul_ps(v0, s), kRound));
    const __m256i i1 = _mm256_cvtps_epi32(_mm256_round_ps(_mm256_mul_ps(v1, s), kRound));
    const __m256i i2 = _mm256_cvtps_epi32(_mm256_round_ps(_mm256_mul_ps(v2, s), kRound));
    const __m256i i3 = _mm256_cvtps_epi32(_mm256_round_ps(_mm256_mul_ps(v3, s), kRound));
    // packs interleaves the 128-bit lanes; the permute restores column order.
    const __m256i p = _mm256_permutevar8x32_epi32(
        _mm256_packs_epi16(_mm256_packs_epi32(i0, i1), _mm256_packs_epi32(i2, i3)), perm);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out.values.data() + i * kQ8Block), p);
    if (with_abs)
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(out.absv.data() + i * kQ8Block), _mm256_abs_epi8(p));
  }
}

inline float hsum(__m256 v) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}

inline float load_f16(const std::uint8_t* p) {
  std::uint16_t h;
  std::memcpy(&h, p, 2);
  return _cvtsh_ss(h);
}

// The weight as the kernels see it: base pointer and byte stride between rows (or, for
// panels, the first panel).
struct WeightRef {
  const std::uint8_t* base = nullptr;
  std::size_t row_bytes = 0;
  std::int64_t rows = 0;
  std::int64_t cols = 0;
  WeightFormat format = WeightFormat::F32;
  bool panels = false;
  const std::uint8_t* row(std::int64_t r) const {  // not for panels
    return base + static_cast<std::size_t>(r) * row_bytes;
  }
  std::size_t panel_size() const {
    return format == WeightFormat::Q8 ? panel_bytes(cols / kQ8Block) : bf16_panel_bytes(cols);
  }
  const std::uint8_t* panel(std::int64_t p) const { return base + static_cast<std::size_t>(p) * panel_size(); }
  // Row r in row layout (row_bytes bytes; for Q8 the GGML blocks) into dst.
  void copy_row(std::int64_t r, std::uint8_t* dst) const {
    if (!panels) {
      std::memcpy(dst, row(r), row_bytes);
      return;
    }
    if (format == WeightFormat::BF16) {
      bf16_panel_get_row(base, cols, r, dst);
      return;
    }
    panel_get_row(base, cols / kQ8Block, r, dst);
  }
  // Row r of this matrix as row `lane` of the panel at dst (same format, same layout).
  void put_in_panel(std::int64_t r, std::uint8_t* dst, std::int64_t lane) const {
    if (format == WeightFormat::BF16) {
      for (std::int64_t c = 0; c < cols; ++c)
        std::memcpy(dst + bf16_panel_offset(cols, lane, c), base + bf16_panel_offset(cols, r, c), 2);
      return;
    }
    const std::int64_t nb = cols / kQ8Block;
    std::uint8_t block[kQ8BlockBytes];
    for (std::int64_t b = 0; b < nb; ++b) {
      panel_get_block(base, nb, r, b, block);
      panel_put_block(dst, nb, lane, b, block);
    }
  }
  void clear_in_panel(std::uint8_t* dst, std::int64_t lane) const {
    if (format == WeightFormat::BF16) {
      for (std::int64_t c = 0; c < cols; ++c) std::memset(dst + bf16_panel_offset(cols, lane, c), 0, 2);
      return;
    }
    panel_clear_row(dst, cols / kQ8Block, lane);
  }
};

// A tile's operands: R weight rows, T activation rows; y[t * ldy + r] (y already offset to
// the tile's first output column and token).
struct TileArgs {
  const std::uint8_t* const* w;  // R row pointers
  std::int64_t cols;
  const float* x;                 // f32/bf16: first token's row, stride cols
  const QuantizedActs* q;         // q8
  std::int64_t t0;                // q8: first token index
  float* y;
  std::int64_t ldy;
  int nt;                         // tokens in this tile (<= the kernel's T)
};

// Q8 x Q8 tile. Per 32-column block: s = sign(w, x) (w with x's sign), maddubs(|x|, s) adds
// pairs of int8 products into int16 (no saturation: 2 * 127 * 127 < 32767), madd with ones
// adds pairs into int32, and the float sum gets the two scales.
template <int R, int T>
void q8_tile(const TileArgs& a) {
  const std::int64_t nb = a.cols / kQ8Block;
  const std::int8_t* xq[T];
  const std::uint8_t* xa[T];
  const float* xd[T];
  for (int t = 0; t < T; ++t) {
    xq[t] = a.q->values.data() + (a.t0 + t) * a.cols;
    xa[t] = a.q->absv.data() + (a.t0 + t) * a.cols;
    xd[t] = a.q->scale.data() + (a.t0 + t) * nb;
  }
  __m256 acc[R][T];
  for (int r = 0; r < R; ++r)
    for (int t = 0; t < T; ++t) acc[r][t] = _mm256_setzero_ps();
  const __m256i ones = _mm256_set1_epi16(1);
  for (std::int64_t b = 0; b < nb; ++b) {
    for (int r = 0; r < R; ++r) {
      const std::uint8_t* blk = a.w[r] + b * kQ8BlockBytes;
      if (T == 1) _mm_prefetch(reinterpret_cast<const char*>(blk) + 16 * kQ8BlockBytes, _MM_HINT_T0);
      const __m256i wv = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(blk + 2));
      const float dw = load_f16(blk);
      for (int t = 0; t < T; ++t) {
        const __m256i xv = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(xq[t] + b * kQ8Block));
        const __m256i av = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(xa[t] + b * kQ8Block));
        const __m256i p = _mm256_madd_epi16(_mm256_maddubs_epi16(av, _mm256_sign_epi8(wv, xv)), ones);
        acc[r][t] = _mm256_fmadd_ps(_mm256_cvtepi32_ps(p), _mm256_set1_ps(dw * xd[t][b]), acc[r][t]);
      }
    }
  }
  for (int r = 0; r < R; ++r)
    for (int t = 0; t < T; ++t) a.y[t * a.ldy + r] = hsum(acc[r][t]);
}

inline __m256 load8_f32(const std::uint8_t* row, std::int64_t c) {
  return _mm256_loadu_ps(reinterpret_cast<const float*>(row) + c);
}
// bf16 -> fp32 is a 16-bit left shift of the zero-extended value.
inline __m256 load8_bf16(const std::uint8_t* row, std::int64_t c) {
  const __m128i h = _mm_loadu_si128(reinterpret_cast<const __m128i*>(row + 2 * c));
  return _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_cvtepu16_epi32(h), 16));
}
inline float load1_f32(const std::uint8_t* row, std::int64_t c) {
  float v;
  std::memcpy(&v, row + 4 * c, 4);
  return v;
}
inline float load1_bf16(const std::uint8_t* row, std::int64_t c) {
  std::uint16_t v;
  std::memcpy(&v, row + 2 * c, 2);
  return bf16_to_float(v);
}

// Float tile: per 8 columns, widen R weight vectors once and FMA each into T accumulators.
template <int R, int T, bool kBf16>
void float_tile(const TileArgs& a) {
  __m256 acc[R][T];
  for (int r = 0; r < R; ++r)
    for (int t = 0; t < T; ++t) acc[r][t] = _mm256_setzero_ps();
  const std::int64_t cols = a.cols;
  const std::int64_t c8 = cols / 8 * 8;
  for (std::int64_t c = 0; c < c8; c += 8) {
    __m256 wv[R];
    for (int r = 0; r < R; ++r) {
      if (T == 1)
        // (R rows down, the next tile's row r, as in q8_decode_512: bf16 10 -> 13 GB/s)
        _mm_prefetch(reinterpret_cast<const char*>(a.w[r]) + (kBf16 ? 2 : 4) * (c + R * cols), _MM_HINT_T0);
      wv[r] = kBf16 ? load8_bf16(a.w[r], c) : load8_f32(a.w[r], c);
    }
    for (int t = 0; t < T; ++t) {
      const __m256 xv = _mm256_loadu_ps(a.x + t * cols + c);
      for (int r = 0; r < R; ++r) acc[r][t] = _mm256_fmadd_ps(wv[r], xv, acc[r][t]);
    }
  }
  for (int r = 0; r < R; ++r)
    for (int t = 0; t < T; ++t) {
      float s = hsum(acc[r][t]);
      for (std::int64_t c = c8; c < cols; ++c)
        s += (kBf16 ? load1_bf16(a.w[r], c) : load1_f32(a.w[r], c)) * a.x[t * cols + c];
      a.y[t * a.ldy + r] = s;
    }
}

using TileFn = void (*)(const TileArgs&);

void widen_bf16(const std::uint8_t* row, std::int64_t cols, float* out) {
  std::int64_t c = 0;
  for (; c + 8 <= cols; c += 8) _mm256_storeu_ps(out + c, load8_bf16(row, c));
  for (; c < cols; ++c) out[c] = load1_bf16(row, c);
}

// Tile sizes: rows x tokens. Decode uses kDecodeRows x 1.
constexpr int kQ8Rows = 2, kQ8Tokens = 4;
constexpr int kFRows = 4, kFTokens = 3;
constexpr int kDecodeRows = 4;

template <int R, int T>
TileFn pick_tile(WeightFormat f) {
  switch (f) {
    case WeightFormat::F32: return &float_tile<R, T, false>;
    case WeightFormat::BF16: return &float_tile<R, T, true>;
    case WeightFormat::Q8: return &q8_tile<R, T>;
  }
  return nullptr;
}

template <int R>
TileFn pick_tokens(WeightFormat f, int tokens) {
  switch (tokens) {
    case 1: return pick_tile<R, 1>(f);
    case 2: return pick_tile<R, 2>(f);
    case 3: return pick_tile<R, 3>(f);
    default: return pick_tile<R, 4>(f);
  }
}

TileFn tile_fn(WeightFormat f, int rows, int tokens) {
  switch (rows) {
    case 1: return pick_tokens<1>(f, tokens);
    case 2: return pick_tokens<2>(f, tokens);
    case 3: return pick_tokens<3>(f, tokens);
    default: return pick_tokens<4>(f, tokens);
  }
}

// ---- AVX-512 VNNI path (run-time dispatch; the build itself targets AVX2).
//
// vpdpbusd multiplies unsigned by signed bytes and adds groups of 4 into int32 without
// saturation. The weights are made unsigned (q + 128, an xor of the sign bit) and the
// activations stay signed, so sum (q + 128) x = sum q x + 128 sum x: the second term is
// taken off once per (row, token) at the end as -128 * sum_b dw_b dx_b sum_b(x)
// (QuantizedActs::corr holds -128 dx_b sum_b(x)).
//
// A zmm holds the same weight block twice (a 256-bit broadcast) against one block of two
// tokens (pair layout: 32 bytes of token 2p then 32 of token 2p + 1), so each instruction
// does 64 multiply-adds and the scale vector is dw times [dx_2p x8, dx_2p+1 x8].
// GCC 12's AVX-512 intrinsics start from _mm512_undefined_*(), which -Wmaybe-uninitialized
// reports once inlined; the warning is a known false positive for this section only.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#define BLA_AVX512 __attribute__((target("avx512f,avx512bw,avx512dq,avx512vl,avx512vnni")))

BLA_AVX512 void build_pair_layout(QuantizedActs& q, std::int64_t n, std::int64_t cols) {
  const std::int64_t nb = cols / kQ8Block;
  const std::int64_t pairs = (n + 1) / 2;
  q.pairx.assign(static_cast<std::size_t>(pairs * nb * 64), 0);
  q.pairdx.assign(static_cast<std::size_t>(pairs * nb * 16), 0.0f);
  q.corr.resize(static_cast<std::size_t>(n * nb));
  for (std::int64_t t = 0; t < n; ++t) {
    const std::int64_t p = t / 2, half = t % 2;
    for (std::int64_t b = 0; b < nb; ++b) {
      const std::int8_t* src = q.values.data() + t * cols + b * kQ8Block;
      std::memcpy(q.pairx.data() + (p * nb + b) * 64 + half * 32, src, 32);
      const float dx = q.scale[static_cast<std::size_t>(t * nb + b)];
      float* dv = q.pairdx.data() + (p * nb + b) * 16 + half * 8;
      for (int i = 0; i < 8; ++i) dv[i] = dx;
      int sum = 0;
      for (int i = 0; i < kQ8Block; ++i) sum += src[i];
      q.corr[static_cast<std::size_t>(t * nb + b)] = -128.0f * dx * static_cast<float>(sum);
    }
  }
}

template <int R, int P>
BLA_AVX512 void q8_tile_512(const TileArgs& a) {
  const std::int64_t nb = a.cols / kQ8Block;
  const QuantizedActs& q = *a.q;
  const std::int64_t p0 = a.t0 / 2;
  const std::int8_t* xp = q.pairx.data() + p0 * nb * 64;
  const float* dp = q.pairdx.data() + p0 * nb * 16;
  thread_local std::vector<float> dw_buf;
  if (dw_buf.size() < static_cast<std::size_t>(R * nb)) dw_buf.resize(static_cast<std::size_t>(R * nb));
  float* dwf = dw_buf.data();
  __m512 acc[R][P];
  for (int r = 0; r < R; ++r)
    for (int p = 0; p < P; ++p) acc[r][p] = _mm512_setzero_ps();
  const __m512i flip = _mm512_set1_epi8(static_cast<char>(0x80));
  for (std::int64_t b = 0; b < nb; ++b) {
    __m512i wu[R];
    __m512 dwv[R];
    for (int r = 0; r < R; ++r) {
      const std::uint8_t* blk = a.w[r] + b * kQ8BlockBytes;
      if (P == 1) _mm_prefetch(reinterpret_cast<const char*>(blk) + 16 * kQ8BlockBytes, _MM_HINT_T0);
      wu[r] = _mm512_xor_si512(
          _mm512_broadcast_i64x4(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(blk + 2))), flip);
      const float dw = load_f16(blk);
      dwf[r * nb + b] = dw;
      dwv[r] = _mm512_set1_ps(dw);
    }
    for (int p = 0; p < P; ++p) {
      const __m512i xv = _mm512_loadu_si512(xp + (p * nb + b) * 64);
      const __m512 dxv = _mm512_loadu_ps(dp + (p * nb + b) * 16);
      for (int r = 0; r < R; ++r) {
        const __m512i d = _mm512_dpbusd_epi32(_mm512_setzero_si512(), wu[r], xv);
        acc[r][p] = _mm512_fmadd_ps(_mm512_cvtepi32_ps(d), _mm512_mul_ps(dwv[r], dxv), acc[r][p]);
      }
    }
  }
  for (int r = 0; r < R; ++r)
    for (int p = 0; p < P; ++p)
      for (int h = 0; h < 2; ++h) {
        const std::int64_t t = 2 * p + h;
        if (t >= a.nt) break;
        const __m256 v = h == 0 ? _mm512_castps512_ps256(acc[r][p]) : _mm512_extractf32x8_ps(acc[r][p], 1);
        const float* cx = q.corr.data() + (a.t0 + t) * nb;
        const float* dr = dwf + r * nb;
        __m512 c = _mm512_setzero_ps();
        std::int64_t b = 0;
        for (; b + 16 <= nb; b += 16) c = _mm512_fmadd_ps(_mm512_loadu_ps(dr + b), _mm512_loadu_ps(cx + b), c);
        float corr = _mm512_reduce_add_ps(c);
        for (; b < nb; ++b) corr += dr[b] * cx[b];
        a.y[t * a.ldy + r] = hsum(v) + corr;
      }
}


BLA_AVX512 void build_decode_layout(QuantizedActs& q, std::int64_t cols) {
  const std::int64_t nb = cols / kQ8Block;
  q.bias.resize(static_cast<std::size_t>(nb * 8));
  q.dx8.resize(static_cast<std::size_t>(nb * 8));
  for (std::int64_t b = 0; b < nb; ++b) {
    const std::int8_t* v = q.values.data() + b * kQ8Block;
    for (int i = 0; i < 8; ++i) {
      q.bias[static_cast<std::size_t>(b * 8 + i)] = -128 * (v[4 * i] + v[4 * i + 1] + v[4 * i + 2] + v[4 * i + 3]);
      q.dx8[static_cast<std::size_t>(b * 8 + i)] = q.scale[static_cast<std::size_t>(b)];
    }
  }
}

// Decode (one token): a zmm covers two consecutive blocks of a row (their quants sit 34
// bytes apart). The dot starts from `bias` so the + 128 of the unsigned weights cancels
// inside the int32 lanes; the scale vector is [dw_b x8, dw_b+1 x8] * [dx_b x8, dx_b+1 x8].
// (Gathering 16 strided scales at a time and converting them in one go measured about 50%
// slower here than these scalar loads.)
template <int R>
BLA_AVX512 void q8_decode_512(const TileArgs& a) {
  const std::int64_t nb = a.cols / kQ8Block;
  const QuantizedActs& q = *a.q;
  const std::int8_t* xq = q.values.data();
  const std::int32_t* bias = q.bias.data();
  const float* dx8 = q.dx8.data();
  __m512 acc[R];
  for (int r = 0; r < R; ++r) acc[r] = _mm512_setzero_ps();
  const __m512i flip = _mm512_set1_epi8(static_cast<char>(0x80));
  const __m512i spread = _mm512_setr_epi32(0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1);
  std::int64_t b = 0;
  for (; b + 2 <= nb; b += 2) {
    const __m512i xv = _mm512_loadu_si512(xq + b * kQ8Block);
    const __m512i bv = _mm512_loadu_si512(bias + b * 8);
    const __m512 dxv = _mm512_loadu_ps(dx8 + b * 8);
    for (int r = 0; r < R; ++r) {
      const std::uint8_t* blk = a.w[r] + b * kQ8BlockBytes;
      // Prefetch the same blocks 4 rows down (the next tile's row r): with only the hardware
      // prefetcher and one row ahead a decode step streamed about 7 GB/s from DRAM here,
      // with this 13 GB/s against a 15-17 GB/s plain read (read_once).
      _mm_prefetch(reinterpret_cast<const char*>(blk) + 4 * nb * kQ8BlockBytes, _MM_HINT_T0);
      const __m512i wv = _mm512_xor_si512(
          _mm512_inserti64x4(_mm512_castsi256_si512(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(blk + 2))),
                             _mm256_loadu_si256(reinterpret_cast<const __m256i*>(blk + 2 + kQ8BlockBytes)), 1),
          flip);
      std::uint16_t h0, h1;
      std::memcpy(&h0, blk, 2);
      std::memcpy(&h1, blk + kQ8BlockBytes, 2);
      const __m128 dw2 = _mm_cvtph_ps(_mm_cvtsi32_si128(static_cast<int>(h0 | (static_cast<std::uint32_t>(h1) << 16))));
      const __m512 dwv = _mm512_permutexvar_ps(spread, _mm512_castps128_ps512(dw2));
      const __m512i d = _mm512_dpbusd_epi32(bv, wv, xv);
      acc[r] = _mm512_fmadd_ps(_mm512_cvtepi32_ps(d), _mm512_mul_ps(dwv, dxv), acc[r]);
    }
  }
  float tail[R] = {};
  if (b < nb) {  // an odd last block: the same with ymm
    const __m256i xv = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(xq + b * kQ8Block));
    const __m256i bv = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(bias + b * 8));
    const __m256 dxv = _mm256_loadu_ps(dx8 + b * 8);
    for (int r = 0; r < R; ++r) {
      const std::uint8_t* blk = a.w[r] + b * kQ8BlockBytes;
      const __m256i wv = _mm256_xor_si256(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(blk + 2)),
                                          _mm256_set1_epi8(static_cast<char>(0x80)));
      const __m256i d = _mm256_dpbusd_epi32(bv, wv, xv);
      tail[r] = hsum(_mm256_mul_ps(_mm256_cvtepi32_ps(d), _mm256_mul_ps(_mm256_set1_ps(load_f16(blk)), dxv)));
    }
  }
  for (int r = 0; r < R; ++r) a.y[r] = _mm512_reduce_add_ps(acc[r]) + tail[r];
}

TileFn tile_fn_dec512(WeightFormat, int rows, int) {
  switch (rows) {
    case 1: return &q8_decode_512<1>;
    case 2: return &q8_decode_512<2>;
    case 3: return &q8_decode_512<3>;
    default: return &q8_decode_512<4>;
  }
}

template <int R>
TileFn pick_pairs_512(int tokens) {
  switch ((tokens + 1) / 2) {
    case 1: return &q8_tile_512<R, 1>;
    case 2: return &q8_tile_512<R, 2>;
    case 3: return &q8_tile_512<R, 3>;
    default: return &q8_tile_512<R, 4>;
  }
}

TileFn tile_fn_512(WeightFormat, int rows, int tokens) {
  switch (rows) {
    case 1: return pick_pairs_512<1>(tokens);
    case 2: return pick_pairs_512<2>(tokens);
    case 3: return pick_pairs_512<3>(tokens);
    default: return pick_pairs_512<4>(tokens);
  }
}


// Float tile with zmm registers: 4 rows x 6 tokens = 24 accumulators, 16 columns per step;
// the last partial step uses masked loads. (bf16 weights reach it converted, see compute.)
template <int R, int T>
BLA_AVX512 void f32_tile_512(const TileArgs& a) {
  __m512 acc[R][T];
  for (int r = 0; r < R; ++r)
    for (int t = 0; t < T; ++t) acc[r][t] = _mm512_setzero_ps();
  const std::int64_t cols = a.cols;
  const float* wr[R];
  for (int r = 0; r < R; ++r) wr[r] = reinterpret_cast<const float*>(a.w[r]);
  std::int64_t c = 0;
  for (; c + 16 <= cols; c += 16) {
    __m512 wv[R];
    for (int r = 0; r < R; ++r) wv[r] = _mm512_loadu_ps(wr[r] + c);
    for (int t = 0; t < T; ++t) {
      const __m512 xv = _mm512_loadu_ps(a.x + t * cols + c);
      for (int r = 0; r < R; ++r) acc[r][t] = _mm512_fmadd_ps(wv[r], xv, acc[r][t]);
    }
  }
  if (c < cols) {
    const __mmask16 m = static_cast<__mmask16>((1u << (cols - c)) - 1u);
    __m512 wv[R];
    for (int r = 0; r < R; ++r) wv[r] = _mm512_maskz_loadu_ps(m, wr[r] + c);
    for (int t = 0; t < T; ++t) {
      const __m512 xv = _mm512_maskz_loadu_ps(m, a.x + t * cols + c);
      for (int r = 0; r < R; ++r) acc[r][t] = _mm512_fmadd_ps(wv[r], xv, acc[r][t]);
    }
  }
  for (int r = 0; r < R; ++r)
    for (int t = 0; t < T; ++t) a.y[t * a.ldy + r] = _mm512_reduce_add_ps(acc[r][t]);
}

template <int R>
TileFn pick_f512_tokens(int tokens) {
  switch (tokens) {
    case 1: return &f32_tile_512<R, 1>;
    case 2: return &f32_tile_512<R, 2>;
    case 3: return &f32_tile_512<R, 3>;
    case 4: return &f32_tile_512<R, 4>;
    case 5: return &f32_tile_512<R, 5>;
    default: return &f32_tile_512<R, 6>;
  }
}

TileFn tile_fn_f512(WeightFormat, int rows, int tokens) {
  switch (rows) {
    case 1: return pick_f512_tokens<1>(tokens);
    case 2: return pick_f512_tokens<2>(tokens);
    case 3: return pick_f512_tokens<3>(tokens);
    default: return pick_f512_tokens<4>(tokens);
  }
}

// ---- Q8 panels on AVX-512 VNNI (see WeightLayout).
//
// A block's 8 quant lines are loaded once per panel and token group; per token, each line
// meets a broadcast of the token's 4 activation bytes of that column group in one vpdpbusd
// (16 rows x 4 multiply-adds into each row's int32 lane), so 8 instructions give the 16
// rows' exact block sums, started from -128 * sum(x) to cancel the + 128 of the stored
// quants. One fma then adds sum * dw * dx into the token's 16-row float accumulator. Per
// 512 multiply-adds that is 8 vpdpbusd and 3 float operations, where the row-layout tile
// above needs 8 vpdpbusd and 24 float operations, and a token's result does not depend on
// how many tokens share the pass (a decode step and a batch give the same numbers).

// Per token and block: -128 * (sum of the block's 32 quantized activations).
BLA_AVX512 void build_panel_acts(QuantizedActs& q, std::int64_t n, std::int64_t cols) {
  const std::int64_t nb = cols / kQ8Block;
  q.panel_bias.resize(static_cast<std::size_t>(n * nb));
  for (std::int64_t i = 0; i < n * nb; ++i) {
    const std::int8_t* v = q.values.data() + i * kQ8Block;  // rows are contiguous
    int sum = 0;
    for (int k = 0; k < kQ8Block; ++k) sum += v[k];
    q.panel_bias[static_cast<std::size_t>(i)] = -128 * sum;
  }
}

// sum + the 16 dword dot products of w's unsigned bytes with the 4 signed bytes at x,
// broadcast: vpdpbusd with an embedded {1to16} memory operand. GCC 12 emits a separate
// vpbroadcastd for _mm512_dpbusd_epi32(sum, w, _mm512_set1_epi32(...)), which costs a
// vector slot of its own: here the whole panel product ran about 1.7x slower that way.
BLA_AVX512 inline __m512i dpbusd_broadcast(__m512i sum, __m512i w, const std::int8_t* x) {
  asm("vpdpbusd %2%{1to16%}, %1, %0" : "+v"(sum) : "v"(w), "m"(*reinterpret_cast<const std::int32_t*>(x)));
  return sum;
}

constexpr int kPanelPrefetch = 64;  // blocks (of 512 quant bytes) ahead

// Tokens [t0, t0 + T) against one panel: y[t * ldy + r] for the panel's first `rows` rows.
template <int T>
BLA_AVX512 void q8_panel_512(const std::uint8_t* panel, std::int64_t nb, const QuantizedActs& q, std::int64_t cols,
                             std::int64_t t0, float* y, std::int64_t ldy, int rows) {
  const std::uint8_t* quants = panel;
  const std::uint8_t* scales = panel + static_cast<std::size_t>(nb) * kPanelBlockQuants;
  const std::int8_t* x = q.values.data() + t0 * cols;
  const std::int32_t* bias = q.panel_bias.data() + t0 * nb;
  const float* dx = q.scale.data() + t0 * nb;
  __m512 acc[T];
#pragma GCC unroll 16
  for (int t = 0; t < T; ++t) acc[t] = _mm512_setzero_ps();
  for (std::int64_t b = 0; b < nb; ++b) {
    const std::uint8_t* line = quants + static_cast<std::size_t>(b) * kPanelBlockQuants;
    // The panel streams from memory in the first token group: ask for the 8 lines of the
    // block kPanelPrefetch blocks on, into L2 (the hardware prefetcher alone left the loads
    // waiting; in alternating runs of 12 and 17 tokens, 32 KB ahead into L2 beat 2-16 KB
    // into L1 or L2 by 10-30 %). Past the panel's end it fetches the next panel's lines.
#pragma GCC unroll 8
    for (int g = 0; g < 8; ++g)
      _mm_prefetch(reinterpret_cast<const char*>(line) + kPanelPrefetch * kPanelBlockQuants + 64 * g, _MM_HINT_T2);
    __m512i w[8];
    for (int g = 0; g < 8; ++g) w[g] = _mm512_loadu_si512(line + 64 * g);
    const __m512 dw =
        _mm512_cvtph_ps(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(scales + b * 2 * kPanelRows)));
    // (Unrolled so the accumulators stay in registers and the tokens' dependency chains
    // interleave.)
#pragma GCC unroll 16
    for (int t = 0; t < T; ++t) {
      const std::int8_t* xb = x + t * cols + b * kQ8Block;
      __m512i sum = _mm512_set1_epi32(bias[t * nb + b]);
#pragma GCC unroll 8
      for (int g = 0; g < 8; ++g) sum = dpbusd_broadcast(sum, w[g], xb + 4 * g);
      acc[t] = _mm512_fmadd_ps(_mm512_cvtepi32_ps(sum), _mm512_mul_ps(dw, _mm512_set1_ps(dx[t * nb + b])), acc[t]);
    }
  }
  const __mmask16 keep = static_cast<__mmask16>(rows >= 16 ? 0xffffu : (1u << rows) - 1u);
#pragma GCC unroll 16
  for (int t = 0; t < T; ++t) _mm512_mask_storeu_ps(y + t * ldy, keep, acc[t]);
}

using PanelFn = void (*)(const std::uint8_t*, std::int64_t, const QuantizedActs&, std::int64_t, std::int64_t, float*,
                         std::int64_t, int);

// Tokens per panel pass: 8 quant lines, the scales and this many accumulators stay in the
// 32 zmm registers.
constexpr int kPanelTokens = 12;

// The kernel for 1 <= tokens <= kPanelTokens.
template <int... Ts>
PanelFn q8_panel_for(int tokens, std::integer_sequence<int, Ts...>) {
  static constexpr PanelFn kernels[] = {&q8_panel_512<Ts + 1>...};
  return kernels[tokens - 1];
}
PanelFn pick_q8_panel(int tokens) { return q8_panel_for(tokens, std::make_integer_sequence<int, kPanelTokens>{}); }

// ---- BF16 panels on AVX-512 BF16 (see WeightLayout).
//
// vdpbf16ps adds the two products of a bf16 pair into each fp32 lane: a panel line (one
// column pair of 16 rows) against a broadcast of a token's pair is 32 multiply-adds in one
// instruction, accumulated straight into fp32, one accumulator per token and part. The
// activations are fp32, so each is split into kBf16Parts bf16 parts, x = hi + lo + r with
// hi = bf16(x), lo = bf16(x - hi): |r| <= 2^-16 |x| (bf16 keeps 8 significant bits), so a
// product differs from the fp32 one by at most 2^-16 sum |w x| plus fp32 rounding (the
// weights are exact). A third part would make that 2^-24 at 1.5x the instructions; the
// weights themselves are rounded to 2^-8.
#define BLA_AVX512_BF16 __attribute__((target("avx512f,avx512bw,avx512dq,avx512vl,avx512vnni,avx512bf16")))
constexpr int kBf16Parts = 2;
constexpr int kBf16PanelTokens = 12;    // 2 x 12 accumulators + the line stay in registers
constexpr int kBf16PanelPrefetch = 512;  // lines (of one column pair) ahead: 32 KB

// Tokens per pass over a panel for a batch of n (as even as can be).
std::int64_t panel_group(std::int64_t n, std::int64_t most) {
  const std::int64_t groups = (n + most - 1) / most;
  return (n + groups - 1) / groups;
}

// Layout [token group][part][column pair][token in group] of bf16 pairs (one dword each):
// a pass reads its tokens' pairs as one sequential stream (a run per token, or a run per
// column pair across the whole batch, ran at half speed and less at 3072 columns or 256
// tokens).
BLA_AVX512_BF16 void build_bf16_parts(const float* x, std::int64_t n, std::int64_t cols, QuantizedActs& q) {
  const std::int64_t pairs = cols / 2;
  const std::int64_t group = panel_group(n, kBf16PanelTokens), groups = (n + group - 1) / group;
  q.bf16_group = group;
  q.bf16_parts.assign(static_cast<std::size_t>(groups * kBf16Parts * pairs * group), 0u);
  for (std::int64_t t = 0; t < n; ++t) {
    std::uint32_t* out = q.bf16_parts.data() + (t / group) * kBf16Parts * pairs * group + t % group;
    for (std::int64_t c = 0; c < cols; c += 16) {
      const __mmask16 m = static_cast<__mmask16>(cols - c >= 16 ? 0xffffu : (1u << (cols - c)) - 1u);
      __m512 v = _mm512_maskz_loadu_ps(m, x + t * cols + c);
      for (int part = 0; part < kBf16Parts; ++part) {
        const __m256i h = reinterpret_cast<__m256i>(_mm512_cvtneps_pbh(v));  // round to nearest even
        alignas(32) std::uint32_t dw[8];
        _mm256_store_si256(reinterpret_cast<__m256i*>(dw), h);
        std::uint32_t* dst = out + (part * pairs + c / 2) * group;
        for (std::int64_t k = 0; k < std::min<std::int64_t>(8, (cols - c) / 2); ++k) dst[k * group] = dw[k];
        v = _mm512_sub_ps(v, _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(h), 16)));
      }
    }
  }
}

// acc + the 16 lanes' pair products of w with the bf16 pair at x, broadcast (embedded
// {1to16}, as dpbusd_broadcast).
BLA_AVX512_BF16 inline __m512 dpbf16_broadcast(__m512 acc, __m512 w, const std::uint32_t* x) {
  asm("vdpbf16ps %2%{1to16%}, %1, %0" : "+v"(acc) : "v"(w), "m"(*reinterpret_cast<const std::int32_t*>(x)));
  return acc;
}

// Tokens [t0, t0 + T) against one bf16 panel. A few tokens alone would leave each
// accumulator's add chain waiting on the last one: then S accumulator sets take turns over
// the column pairs and are added at the end.
template <int T>
BLA_AVX512_BF16 void bf16_panel_512(const std::uint8_t* panel, std::int64_t, const QuantizedActs& q, std::int64_t cols,
                                    std::int64_t t0, float* y, std::int64_t ldy, int rows) {
  constexpr int P = kBf16Parts;
  constexpr int S = T * P >= 8 ? 1 : 8 / (T * P);
  // t0 starts a token group (see build_bf16_parts): pair c of token t0 + t, part p, is
  // x[(p * pairs + c) * group + t].
  const std::int64_t pairs = cols / 2, n = q.bf16_group;
  const std::size_t part_stride = static_cast<std::size_t>(pairs * n);
  const std::uint32_t* x = q.bf16_parts.data() + (t0 / n) * kBf16Parts * part_stride;
  __m512 acc[S][P][T];
  for (int k = 0; k < S; ++k)
    for (int p = 0; p < P; ++p)
#pragma GCC unroll 16
      for (int t = 0; t < T; ++t) acc[k][p][t] = _mm512_setzero_ps();
  std::int64_t c = 0;
  for (; c + S <= pairs; c += S) {
#pragma GCC unroll 8
    for (int k = 0; k < S; ++k) {
      const std::uint8_t* line = panel + static_cast<std::size_t>(c + k) * 64;
      _mm_prefetch(reinterpret_cast<const char*>(line) + kBf16PanelPrefetch * 64, _MM_HINT_T2);
      const __m512 w = _mm512_load_ps(reinterpret_cast<const float*>(line));
      for (int p = 0; p < P; ++p)
#pragma GCC unroll 16
        for (int t = 0; t < T; ++t)
          acc[k][p][t] = dpbf16_broadcast(acc[k][p][t], w, x + p * part_stride + (c + k) * n + t);
    }
  }
  for (; c < pairs; ++c) {
    const __m512 w = _mm512_load_ps(reinterpret_cast<const float*>(panel + static_cast<std::size_t>(c) * 64));
    for (int p = 0; p < P; ++p)
      for (int t = 0; t < T; ++t) acc[0][p][t] = dpbf16_broadcast(acc[0][p][t], w, x + p * part_stride + c * n + t);
  }
  const __mmask16 keep = static_cast<__mmask16>(rows >= 16 ? 0xffffu : (1u << rows) - 1u);
#pragma GCC unroll 16
  for (int t = 0; t < T; ++t) {
    __m512 sum = acc[0][0][t];
    for (int k = 0; k < S; ++k)
      for (int p = 0; p < P; ++p)
        if (k + p > 0) sum = _mm512_add_ps(sum, acc[k][p][t]);
    _mm512_mask_storeu_ps(y + t * ldy, keep, sum);
  }
}

// The kernel for 1 <= tokens <= kBf16PanelTokens.
template <int... Ts>
PanelFn bf16_panel_for(int tokens, std::integer_sequence<int, Ts...>) {
  static constexpr PanelFn kernels[] = {&bf16_panel_512<Ts + 1>...};
  return kernels[tokens - 1];
}
PanelFn pick_bf16_panel(int tokens) {
  return bf16_panel_for(tokens, std::make_integer_sequence<int, kBf16PanelTokens>{});
}

// ---- AMX path (tile registers, Sapphire Rapids and later; chosen at run time once the
// kernel has granted this process the tile state, see amx_usable).
//
// A tile product C[16 x 16] += A[16 x K] B[K x 16] takes the tile unit about 16 cycles:
// 16 weight rows by 16 tokens, 8192 (int8, K = 32) or 16384 (bf16, K = 32 pairs of 2)
// multiply-adds, where a zmm instruction does 64 or 16. So a product of a few to a few dozen
// tokens costs about what reading the weights costs, which is the point of a one-pass
// decision. A is loaded straight from the weight rows (16 rows row_bytes apart; the GGML
// blocks need no repacking), B is the activations in the layout the tile unit wants (each
// 64-byte row of B holds, for 16 tokens, 4 consecutive int8 or 2 consecutive bf16 along K),
// built once per call on the calling thread.
//   q8: one block (K = 32) per product with TDPBSSD (int8 x int8 into int32, exact), so each
//       block's integer dot equals the other paths'; per block the 16 x 16 sums are then
//       converted and added with the scales dw * dx in zmm registers (tokens along lanes).
//   bf16: TDPBF16PS multiplies bf16 pairs and adds into fp32 tiles. The activations are
//       split x = hi + mid + lo, each the bf16 rounding of what is left (the subtractions
//       are exact in fp32), so |x - (hi + mid + lo)| <= 2^-27 |x| and the result is the
//       fp32 product to within float rounding, not a product with bf16 activations.
// Rows that do not fill a tile of 16 (the end of a matrix, or matmul_rows' listed rows) are
// copied into a zero-padded scratch tile first, so loads never run past the weights.
#define BLA_AMX \
  __attribute__((target("avx512f,avx512bw,avx512dq,avx512vl,avx512vnni,amx-tile,amx-int8,amx-bf16")))

constexpr int kAmxTile = 16;  // weight rows and tokens per tile

// The tile configuration LDTILECFG reads (palette 1): bytes per row and rows of tmm0..7.
struct alignas(64) AmxConfig {
  std::uint8_t palette = 1;
  std::uint8_t start_row = 0;
  std::uint8_t reserved[14] = {};
  std::uint16_t colsb[16] = {};
  std::uint8_t rows[16] = {};
};

// q8: tmm0/1 C (16 x 16 int32), tmm2/4 A (16 rows x 32 int8), tmm3/5 B (8 rows x 64 bytes).
// bf16: tmm0/1 C (16 x 16 fp32), tmm2/6 A (16 rows x 32 bf16), tmm3/4/5 B (16 x 64 bytes).
AmxConfig amx_config(WeightFormat f) {
  AmxConfig c;
  auto set = [&](int t, int rows, int colsb) {
    c.rows[t] = static_cast<std::uint8_t>(rows);
    c.colsb[t] = static_cast<std::uint16_t>(colsb);
  };
  set(0, 16, 64);
  set(1, 16, 64);
  if (f == WeightFormat::Q8) {
    set(2, 16, 32);
    set(4, 16, 32);
    set(3, 8, 64);
    set(5, 8, 64);
  } else {
    set(2, 16, 64);
    set(3, 16, 64);
    set(4, 16, 64);
    set(5, 16, 64);
    set(6, 16, 64);
  }
  return c;
}

// GCC's tile intrinsics are asm statements without a memory clobber: this keeps the compiler
// from moving loads of a buffer a tile store just wrote above that store.
inline void compiler_barrier() { __asm__ __volatile__("" ::: "memory"); }

// Activations of a q8 product in the AMX layout (see QuantizedActs), from quantize_acts'
// values and scales: a block's 8 dwords of one token go to 8 B rows 64 bytes apart.
BLA_AMX void build_amx_q8(QuantizedActs& q, std::int64_t n, std::int64_t cols) {
  const std::int64_t nb = cols / kQ8Block;
  const std::int64_t tiles = (n + kAmxTile - 1) / kAmxTile;
  q.amx_q.assign(static_cast<std::size_t>(tiles * nb * 8 * kAmxTile), 0);
  q.amx_dx.assign(static_cast<std::size_t>(tiles * nb * kAmxTile), 0.0f);
  const __m256i b_rows = _mm256_setr_epi32(0, 16, 32, 48, 64, 80, 96, 112);  // in dwords
  for (std::int64_t t = 0; t < n; ++t) {
    const std::int64_t tile = t / kAmxTile, lane = t % kAmxTile;
    for (std::int64_t b = 0; b < nb; ++b) {
      const __m256i v = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(q.values.data() + t * cols + b * kQ8Block));
      _mm256_i32scatter_epi32(q.amx_q.data() + (tile * nb + b) * 8 * kAmxTile + lane, b_rows, v, 4);
      q.amx_dx[static_cast<std::size_t>((tile * nb + b) * kAmxTile + lane)] =
          q.scale[static_cast<std::size_t>(t * nb + b)];
    }
  }
}

// Activations of a bf16 product (cols % 32 == 0) split into hi + mid + lo in the AMX layout,
// 16 columns at a time: each part is the round-to-nearest-even bf16 of what the parts before
// left (finite activations), and the 16 columns' 8 bf16 pairs go to 8 B rows 64 bytes apart.
BLA_AMX void build_amx_bf16(const float* x, std::int64_t n, std::int64_t cols, QuantizedActs& q) {
  const std::int64_t chunks = cols / 32;
  const std::int64_t tiles = (n + kAmxTile - 1) / kAmxTile;
  const std::size_t part = static_cast<std::size_t>(tiles * chunks * 512);  // one of hi, mid, lo
  q.amx_x.assign(3 * part, 0);
  const __m256i b_rows = _mm256_setr_epi32(0, 16, 32, 48, 64, 80, 96, 112);  // in dwords
  const __m512i round = _mm512_set1_epi32(0x7fff), one = _mm512_set1_epi32(1);
  for (std::int64_t t = 0; t < n; ++t) {
    const std::int64_t tile = t / kAmxTile, lane = t % kAmxTile;
    for (std::int64_t c = 0; c < cols; c += 16) {
      // chunk c / 32, B row (c % 32) / 2 onwards, this token's pair in each row
      std::uint16_t* at = q.amx_x.data() + (tile * chunks + c / 32) * 512 + (c % 32) / 2 * 32 + lane * 2;
      __m512 rest = _mm512_loadu_ps(x + t * cols + c);
      for (int s = 0; s < 3; ++s) {
        const __m512i bits = _mm512_castps_si512(rest);
        const __m512i h = _mm512_srli_epi32(
            _mm512_add_epi32(_mm512_add_epi32(bits, round), _mm512_and_si512(_mm512_srli_epi32(bits, 16), one)), 16);
        _mm256_i32scatter_epi32(at + s * part, b_rows, _mm512_cvtepi32_epi16(h), 4);
        rest = _mm512_sub_ps(rest, _mm512_castsi512_ps(_mm512_slli_epi32(h, 16)));
      }
    }
  }
}

// acc[r] (tokens along lanes) += C row r (int32) * dw[r] * dx, for one q8 block.
BLA_AMX inline void q8_amx_scale(const std::int32_t* c, const float* dx, const float* dw, __m512* acc) {
  const __m512 dxv = _mm512_loadu_ps(dx);
  for (int r = 0; r < kAmxTile; ++r)
    acc[r] = _mm512_fmadd_ps(_mm512_cvtepi32_ps(_mm512_load_si512(c + kAmxTile * r)),
                             _mm512_mul_ps(dxv, _mm512_set1_ps(dw[r])), acc[r]);
}

// Tile registers are not renamed: a tile load cannot start before the product that reads
// the previous contents of its register is done, so a load that misses the caches stalls
// the tile unit for the whole memory latency. So while one 16-row tile runs, the next
// (`next`, its bytes contiguous, or null) is prefetched into L2, `lines` cache lines per step.
inline void prefetch_lines(const std::uint8_t* next, std::int64_t step, std::int64_t lines) {
  if (!next) return;
  for (std::int64_t i = step * lines; i < (step + 1) * lines; ++i)
    _mm_prefetch(reinterpret_cast<const char*>(next) + 64 * i, _MM_HINT_T1);
}

// The 16 lines of bf16 chunk k (64 bytes of each row) into L1, a couple of chunks ahead of
// the tile loads: their latency is otherwise exposed (see prefetch_lines).
inline void prefetch_chunk(const std::uint8_t* w, std::int64_t stride, std::int64_t k, std::int64_t chunks) {
  if (k >= chunks) return;
  for (int r = 0; r < kAmxTile; ++r) _mm_prefetch(reinterpret_cast<const char*>(w + r * stride + k * 64), _MM_HINT_T0);
}

// q8: 16 weight rows (row r at w + r * stride) by one tile of 16 tokens: out[r * 16 + t].
// aq / dx: the token tile's blocks in the AMX layout; dw: [nb, 16] the rows' block scales.
BLA_AMX void q8_amx_tile(const std::uint8_t* w, std::int64_t stride, std::int64_t nb, const std::int32_t* aq,
                         const float* dx, const float* dw, const std::uint8_t* next, float* out) {
  const std::int64_t lines = (kAmxTile * stride / 64 + nb / 2) / std::max<std::int64_t>(1, nb / 2) + 1;
  alignas(64) std::int32_t c[2][kAmxTile * kAmxTile];
  __m512 acc[kAmxTile];
  for (int r = 0; r < kAmxTile; ++r) acc[r] = _mm512_setzero_ps();
  // Two blocks per round in different tiles, so the tile unit works on one while the
  // vector units scale the other.
  std::int64_t b = 0;
  for (; b + 2 <= nb; b += 2) {
    prefetch_lines(next, b / 2, lines);
    _tile_loadd(2, w + b * kQ8BlockBytes + 2, stride);
    _tile_loadd(3, aq + b * 8 * kAmxTile, 64);
    _tile_zero(0);
    _tile_dpbssd(0, 2, 3);
    _tile_loadd(4, w + (b + 1) * kQ8BlockBytes + 2, stride);
    _tile_loadd(5, aq + (b + 1) * 8 * kAmxTile, 64);
    _tile_zero(1);
    _tile_dpbssd(1, 4, 5);
    _tile_stored(0, c[0], 64);
    _tile_stored(1, c[1], 64);
    compiler_barrier();
    q8_amx_scale(c[0], dx + b * kAmxTile, dw + b * kAmxTile, acc);
    q8_amx_scale(c[1], dx + (b + 1) * kAmxTile, dw + (b + 1) * kAmxTile, acc);
    compiler_barrier();
  }
  if (b < nb) {
    _tile_loadd(2, w + b * kQ8BlockBytes + 2, stride);
    _tile_loadd(3, aq + b * 8 * kAmxTile, 64);
    _tile_zero(0);
    _tile_dpbssd(0, 2, 3);
    _tile_stored(0, c[0], 64);
    compiler_barrier();
    q8_amx_scale(c[0], dx + b * kAmxTile, dw + b * kAmxTile, acc);
  }
  for (int r = 0; r < kAmxTile; ++r) _mm512_storeu_ps(out + kAmxTile * r, acc[r]);
}

// bf16: 16 weight rows by one tile of 16 tokens, K in chunks of 32; hi / mid / lo are the
// token tile's split activations: out[r * 16 + t]. The same sequence of products into one
// accumulator as each tile of bf16_amx_tile2, so a row's result does not depend on whether
// its tile ran alone or in a pair (that is, on the thread split).
BLA_AMX void bf16_amx_tile(const std::uint8_t* w, std::int64_t stride, std::int64_t chunks, const std::uint16_t* hi,
                           const std::uint16_t* mid, const std::uint16_t* lo, const std::uint8_t* next, float* out) {
  const std::int64_t lines = kAmxTile * stride / 64 / chunks + 1;
  _tile_zero(0);
  for (std::int64_t k = 0; k < chunks; ++k) {
    prefetch_lines(next, k, lines);
    prefetch_chunk(w, stride, k + 2, chunks);
    _tile_loadd(2, w + k * 64, stride);
    _tile_loadd(3, hi + k * 512, 64);
    _tile_dpbf16ps(0, 2, 3);
    _tile_loadd(4, mid + k * 512, 64);
    _tile_dpbf16ps(0, 2, 4);
    _tile_loadd(5, lo + k * 512, 64);
    _tile_dpbf16ps(0, 2, 5);
  }
  _tile_stored(0, out, 64);
  compiler_barrier();
}

// Two bf16 tiles of 16 rows (wa, wb) against the same token tile: each chunk's three B
// tiles are loaded once for both, which halves the B traffic (B comes from L2: a token
// tile's split activations are 3 KB per chunk). Each row tile has one accumulator here
// (hi, mid and lo all add into it).
BLA_AMX void bf16_amx_tile2(const std::uint8_t* wa, const std::uint8_t* wb, std::int64_t stride, std::int64_t chunks,
                            const std::uint16_t* hi, const std::uint16_t* mid, const std::uint16_t* lo,
                            const std::uint8_t* next, float* outa, float* outb) {
  const std::int64_t lines = 2 * kAmxTile * stride / 64 / chunks + 1;
  _tile_zero(0);
  _tile_zero(1);
  for (std::int64_t k = 0; k < chunks; ++k) {
    prefetch_lines(next, k, lines);
    prefetch_chunk(wa, stride, k + 2, chunks);
    prefetch_chunk(wb, stride, k + 2, chunks);
    _tile_loadd(2, wa + k * 64, stride);
    _tile_loadd(6, wb + k * 64, stride);
    _tile_loadd(3, hi + k * 512, 64);
    _tile_dpbf16ps(0, 2, 3);
    _tile_dpbf16ps(1, 6, 3);
    _tile_loadd(4, mid + k * 512, 64);
    _tile_dpbf16ps(0, 2, 4);
    _tile_dpbf16ps(1, 6, 4);
    _tile_loadd(5, lo + k * 512, 64);
    _tile_dpbf16ps(0, 2, 5);
    _tile_dpbf16ps(1, 6, 5);
  }
  _tile_stored(0, outa, 64);
  _tile_stored(1, outb, 64);
  compiler_barrier();
}

// Output columns [j0, j1) of an AMX product (j0 a multiple of 16; column j is weight row
// ids[j], or j when ids is null). Rows go in blocks of about 128 KB that stay in L2 while
// every token tile runs over them, so weights come from memory once.
BLA_AMX void compute_amx(const WeightRef& w, const std::int32_t* ids, const QuantizedActs& q, std::int64_t n,
                         float* y, std::int64_t ldy, std::int64_t j0, std::int64_t j1) {
  const bool q8 = w.format == WeightFormat::Q8;
  const AmxConfig config = amx_config(w.format);
  // Per call, not once per thread: other code on this thread (oneDNN in LibTorch) may have
  // loaded its own configuration since.
  _tile_loadconfig(&config);
  const std::int64_t nb = w.cols / kQ8Block;  // q8 blocks, or bf16 chunks of 32 columns
  const std::int64_t tiles = (n + kAmxTile - 1) / kAmxTile;
  // (at least two tiles: bf16 runs them in pairs)
  const std::int64_t rb_rows =
      std::max<std::int64_t>(2 * kAmxTile, (std::int64_t{128} * 1024 / static_cast<std::int64_t>(w.row_bytes)) /
                                               kAmxTile * kAmxTile);
  // Per row block: each 16-row tile's first row and stride, copies of the tiles whose rows
  // are not 16 consecutive matrix rows ([tiles in block, 16, row_bytes] + a spare line), and
  // q8 block scales as float ([tiles in block, nb, 16]).
  // (Referenced once: in a shared library each thread_local access may cost a call.)
  thread_local std::vector<const std::uint8_t*> base_tls;
  thread_local std::vector<std::uint8_t> copies_tls;
  thread_local std::vector<float> dw_tls;
  std::vector<const std::uint8_t*>& base = base_tls;
  std::vector<std::uint8_t>& copies = copies_tls;
  std::vector<float>& dw = dw_tls;
  alignas(64) float out[kAmxTile * kAmxTile];
  alignas(64) float out2[kAmxTile * kAmxTile];
  const std::size_t tile_bytes = kAmxTile * w.row_bytes;
  for (std::int64_t rb = j0; rb < j1; rb += rb_rows) {
    const std::int64_t re = std::min(j1, rb + rb_rows);
    const std::int64_t nt = (re - rb + kAmxTile - 1) / kAmxTile;
    base.resize(static_cast<std::size_t>(nt));
    for (std::int64_t i = 0; i < nt; ++i) {
      const std::int64_t j = rb + i * kAmxTile;
      if (!ids && !w.panels && j + kAmxTile <= w.rows) {
        base[static_cast<std::size_t>(i)] = w.row(j);
        continue;
      }
      if (copies.size() < static_cast<std::size_t>(nt) * tile_bytes + 64)
        copies.resize(static_cast<std::size_t>(nt) * tile_bytes + 64);
      std::uint8_t* dst = copies.data() + static_cast<std::size_t>(i) * tile_bytes;
      std::memset(dst, 0, tile_bytes);
      for (std::int64_t r = 0; r < kAmxTile && j + r < re; ++r)
        w.copy_row(ids ? ids[j + r] : j + r, dst + static_cast<std::size_t>(r) * w.row_bytes);
      base[static_cast<std::size_t>(i)] = dst;
    }
    if (q8) {
      dw.resize(static_cast<std::size_t>(nt * nb * kAmxTile));
      for (std::int64_t i = 0; i < nt; ++i)
        for (int r = 0; r < kAmxTile; ++r) {
          const std::uint8_t* row = base[static_cast<std::size_t>(i)] + static_cast<std::size_t>(r) * w.row_bytes;
          for (std::int64_t b = 0; b < nb; ++b)
            dw[static_cast<std::size_t>((i * nb + b) * kAmxTile + r)] = load_f16(row + b * kQ8BlockBytes);
        }
    }
    for (std::int64_t tt = 0; tt < tiles; ++tt) {
      const std::int64_t tokens = std::min<std::int64_t>(kAmxTile, n - tt * kAmxTile);
      auto store = [&](const float* o, std::int64_t j) {
        const std::int64_t rows = std::min<std::int64_t>(kAmxTile, re - j);
        for (std::int64_t t = 0; t < tokens; ++t)
          for (std::int64_t r = 0; r < rows; ++r) y[(tt * kAmxTile + t) * ldy + j + r] = o[r * kAmxTile + t];
      };
      for (std::int64_t i = 0; i < nt; ++i) {
        const std::uint8_t* wt = base[static_cast<std::size_t>(i)];
        const auto stride = static_cast<std::int64_t>(w.row_bytes);
        const std::int64_t j = rb + i * kAmxTile;
        // The first pass over a row block reads it from memory: prefetch the next tile
        // (across the block's end too); later passes find the block in L2.
        const std::uint8_t* next = nullptr;
        const bool rows_in_place = !ids && !w.panels;
        if (tt == 0 && rows_in_place && j + 2 * kAmxTile <= std::min(j1, w.rows)) next = w.row(j + kAmxTile);
        if (!q8 && i + 1 < nt) {
          if (tt == 0 && rows_in_place && j + 3 * kAmxTile <= std::min(j1, w.rows)) next = w.row(j + 2 * kAmxTile);
          else next = nullptr;
          const std::size_t part = static_cast<std::size_t>(tiles * nb * 512);
          const std::uint16_t* hi = q.amx_x.data() + static_cast<std::size_t>(tt * nb * 512);
          bf16_amx_tile2(wt, base[static_cast<std::size_t>(i + 1)], stride, nb, hi, hi + part, hi + 2 * part, next, out,
                         out2);
          store(out, j);
          store(out2, j + kAmxTile);
          ++i;
          continue;
        }
        if (q8) {
          q8_amx_tile(wt, stride, nb, q.amx_q.data() + tt * nb * 8 * kAmxTile, q.amx_dx.data() + tt * nb * kAmxTile,
                      dw.data() + i * nb * kAmxTile, next, out);
        } else {
          const std::size_t part = static_cast<std::size_t>(tiles * nb * 512);
          const std::uint16_t* hi = q.amx_x.data() + static_cast<std::size_t>(tt * nb * 512);
          bf16_amx_tile(wt, stride, nb, hi, hi + part, hi + 2 * part, next, out);
        }
        store(out, j);
      }
    }
  }
}

#pragma GCC diagnostic pop

// ---- instruction-set choice

// Ordered: each level has the instructions of the ones before it.
enum class Isa { Avx2, Avx512, Amx };

bool cpu_has_avx512() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
         __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512vl") &&
         __builtin_cpu_supports("avx512vnni");
}

// AMX tiles with int8 and bf16 products, and the kernel's permission to use them: Linux
// leaves the 8 KB of tile state off until a process asks (arch_prctl ARCH_REQ_XCOMP_PERM for
// XFEATURE_XTILEDATA), and a tile instruction without it kills the process. Asked once.
bool amx_usable() {
  static const bool usable = [] {
    if (!cpu_has_avx512()) return false;
    unsigned a = 0, b = 0, c = 0, d = 0;
    if (!__get_cpuid_count(7, 0, &a, &b, &c, &d)) return false;
    const bool tile = (d >> 24) & 1u, int8 = (d >> 25) & 1u, bf16 = (d >> 22) & 1u;
    if (!tile || !int8 || !bf16) return false;
    constexpr long kReqXcompPerm = 0x1023, kXtileData = 18;
    return syscall(SYS_arch_prctl, kReqXcompPerm, kXtileData) == 0;
  }();
  return usable;
}

Isa best_isa() { return amx_usable() ? Isa::Amx : cpu_has_avx512() ? Isa::Avx512 : Isa::Avx2; }

Isa initial_isa() {
  const char* env = std::getenv("BLA_KERNEL_ISA");
  const std::string e = env ? env : "";
  if (e == "avx2") return Isa::Avx2;
  if ((e == "avx512" || e == "avx512-vnni") && cpu_has_avx512()) return Isa::Avx512;
  return best_isa();
}

std::atomic<int>& isa_state() {
  static std::atomic<int> isa{static_cast<int>(initial_isa())};
  return isa;
}

Isa current_isa() { return static_cast<Isa>(isa_state().load(std::memory_order_relaxed)); }

bool bf16_panels_runnable() {
  static const bool has = [] {
    __builtin_cpu_init();
    return cpu_has_avx512() && __builtin_cpu_supports("avx512bf16");
  }();
  return has;
}
bool q8_panels_preferred() { return current_isa() == Isa::Avx512; }
bool bf16_panels_preferred() { return current_isa() == Isa::Avx512 && bf16_panels_runnable(); }

// How a product is cut: R rows x T tokens per tile and the kernel for a (possibly partial)
// tile.
struct Plan {
  int R = 4;
  int T = 1;
  TileFn (*pick)(WeightFormat, int, int) = nullptr;
  bool pairs = false;   // q8 AVX-512 token-pair layout
  bool decode = false;  // q8 AVX-512 decode layout
  bool amx = false;     // AMX tiles of 16 rows x 16 tokens (compute_amx)
  bool panel = false;   // q8 / bf16 panels on AVX-512 VNNI / BF16 (compute_panels), R = 16
};

Plan make_plan(WeightFormat f, bool panels, std::int64_t n, std::int64_t cols) {
  Plan p;
  if (panels && current_isa() == Isa::Avx512 && (f == WeightFormat::Q8 || bf16_panels_runnable())) {
    p.R = kPanelRows;
    p.panel = true;
    return p;
  }
  // A batch of any size on AMX (q8, or bf16 with whole chunks of 32 columns): even 2 tokens
  // cost about one read of the weights there. One token stays on the zmm decode kernels,
  // which already run at the memory's pace.
  if (current_isa() == Isa::Amx && n > 1 &&
      (f == WeightFormat::Q8 || (f == WeightFormat::BF16 && cols % 32 == 0))) {
    p.R = kAmxTile;
    p.T = kAmxTile;
    p.amx = true;
    return p;
  }
  if (f == WeightFormat::Q8 && current_isa() >= Isa::Avx512 && n == 1) {
    p.R = 4;
    p.T = 1;
    p.pick = &tile_fn_dec512;
    p.decode = true;
    return p;
  }
  if (f == WeightFormat::Q8 && current_isa() >= Isa::Avx512) {
    p.R = 4;
    p.T = n == 1 ? 2 : 8;
    p.pick = &tile_fn_512;
    p.pairs = true;
    return p;
  }
  if (f != WeightFormat::Q8 && n > 1 && current_isa() >= Isa::Avx512) {
    p.R = 4;
    p.T = 6;
    p.pick = &tile_fn_f512;
    return p;
  }
  p.R = n == 1 ? kDecodeRows : (f == WeightFormat::Q8 ? kQ8Rows : kFRows);
  p.T = f == WeightFormat::Q8 ? kQ8Tokens : kFTokens;
  p.pick = &tile_fn;
  return p;
}

WeightRef weight_ref(const PackedMatrix& w, const char* where) {
  WeightRef ref;
  ref.rows = w.rows();
  ref.cols = w.cols();
  ref.format = w.format();
  if (ref.rows <= 0) throw LmError(std::string(where) + ": empty weight matrix");
  switch (ref.format) {
    case WeightFormat::F32:
      ref.base = reinterpret_cast<const std::uint8_t*>(w.raw_f32());
      ref.row_bytes = static_cast<std::size_t>(ref.cols) * 4;
      break;
    case WeightFormat::BF16:
      ref.base = w.impl()->data.get();
      ref.row_bytes = static_cast<std::size_t>(ref.cols) * 2;
      ref.panels = w.impl()->panels;
      break;
    case WeightFormat::Q8:
      ref.base = w.impl()->data.get();
      ref.row_bytes = static_cast<std::size_t>(ref.cols / kQ8Block) * kQ8BlockBytes;
      ref.panels = w.impl()->panels;
      break;
  }
  return ref;
}

// Output columns [j0, j1) (j0 a multiple of 16) of a product with a panel matrix; column j
// is weight row ids[j], or j when ids is null (listed rows are first copied into panels of
// their own). Panels go in blocks of about 256 KB that stay in L2 while every token group
// runs over them (a group's activations stay in L1), so the weights come from memory once
// and a large batch does not stream all its activations past every panel.
void compute_panels(const WeightRef& w, const std::int32_t* ids, const QuantizedActs& q, std::int64_t n, float* y,
                    std::int64_t ldy, std::int64_t j0, std::int64_t j1) {
  const bool q8 = w.format == WeightFormat::Q8;
  const std::int64_t nb = w.cols / kQ8Block;
  const std::int64_t group = panel_group(n, q8 ? kPanelTokens : kBf16PanelTokens);  // tokens per pass
  auto pick = [&](std::int64_t tokens) {
    return q8 ? pick_q8_panel(static_cast<int>(tokens)) : pick_bf16_panel(static_cast<int>(tokens));
  };
  const std::size_t panel_size = w.panel_size();
  // (A batch of one or two token groups goes panel by panel: the second group then finds
  // the panel in L1. A one-pass decision's 17 tokens took about 1.4x as long in blocks.)
  const bool few_groups = n <= 2 * group;
  const std::int64_t block_panels =
      few_groups ? 1 : std::max<std::int64_t>(1, static_cast<std::int64_t>((std::size_t{256} << 10) / panel_size));
  thread_local std::vector<std::uint8_t> gathered_tls;
  std::vector<std::uint8_t>& gathered = gathered_tls;
  const PanelFn full = pick(group);
  const std::int64_t p0 = j0 / kPanelRows, p1 = (j1 + kPanelRows - 1) / kPanelRows;
  for (std::int64_t pb = p0; pb < p1; pb += block_panels) {
    const std::int64_t pe = std::min(p1, pb + block_panels);
    auto rows_of = [&](std::int64_t p) { return static_cast<int>(std::min<std::int64_t>(kPanelRows, j1 - p * kPanelRows)); };
    // The listed rows as panels of their own, 64-byte aligned (the bf16 kernel loads lines).
    std::uint8_t* own = nullptr;
    if (ids) {
      const std::size_t need = static_cast<std::size_t>(pe - pb) * panel_size + 64;
      if (gathered.size() < need) gathered.resize(need);
      own = gathered.data() + (64 - reinterpret_cast<std::uintptr_t>(gathered.data()) % 64) % 64;
      for (std::int64_t p = pb; p < pe; ++p) {
        std::uint8_t* dst = own + static_cast<std::size_t>(p - pb) * panel_size;
        for (int r = 0; r < kPanelRows; ++r) {
          if (r < rows_of(p)) w.put_in_panel(ids[p * kPanelRows + r], dst, r);
          else w.clear_in_panel(dst, r);
        }
      }
    }
    for (std::int64_t t = 0; t < n; t += group) {
      const std::int64_t tokens = std::min(group, n - t);
      const PanelFn fn = tokens == group ? full : pick(tokens);
      for (std::int64_t p = pb; p < pe; ++p) {
        const std::uint8_t* panel = ids ? own + static_cast<std::size_t>(p - pb) * panel_size : w.panel(p);
        fn(panel, nb, q, w.cols, t, y + t * ldy + p * kPanelRows, ldy, rows_of(p));
      }
    }
  }
}

// Output columns [j0, j1) for all n tokens; column j is weight row ids[j] (j when ids is
// null). The rows go in blocks of about 256 KB (they stay in L2); for each tile of T tokens
// (its activations stay in L1) every R-row tile of the block is computed, so weights come
// from memory once and from L2 once per token tile.
void compute(const WeightRef& w, const Plan& plan, const std::int32_t* ids, const float* x,
             const QuantizedActs& q, std::int64_t n, float* y, std::int64_t ldy, std::int64_t j0,
             std::int64_t j1) {
  if (plan.amx) {
    compute_amx(w, ids, q, n, y, ldy, j0, j1);
    return;
  }
  if (plan.panel) {
    compute_panels(w, ids, q, n, y, ldy, j0, j1);
    return;
  }
  const int R = plan.R, T = plan.T;
  // bf16 rows of a batched product are widened to fp32 once per row block (into a
  // thread-local buffer) and then run through the fp32 tiles: the widening is exact, and
  // doing it per 8 columns inside a tile would cost as much as the FMAs.
  const bool widen = w.format == WeightFormat::BF16 && n > 1;
  const WeightFormat kf = widen ? WeightFormat::F32 : w.format;
  const std::int64_t row_bytes = widen ? 4 * w.cols : static_cast<std::int64_t>(w.row_bytes);
  const std::int64_t row_block =
      n == 1 ? (j1 - j0) : std::max<std::int64_t>(R, (std::int64_t{256} * 1024 / row_bytes) / R * R);
  thread_local std::vector<float> wide;
  thread_local std::vector<std::uint8_t> unpacked;  // rows of a panel matrix in row layout
  thread_local std::vector<const std::uint8_t*> ptrs;
  const TileFn full = plan.pick(kf, R, T);
  for (std::int64_t rb = j0; rb < j1; rb += row_block) {
    const std::int64_t re = std::min(j1, rb + row_block);
    ptrs.resize(static_cast<std::size_t>(re - rb));
    if (widen && wide.size() < static_cast<std::size_t>((re - rb) * w.cols))
      wide.resize(static_cast<std::size_t>((re - rb) * w.cols));
    if (w.panels && unpacked.size() < static_cast<std::size_t>(re - rb) * w.row_bytes + 64)
      unpacked.resize(static_cast<std::size_t>(re - rb) * w.row_bytes + 64);
    for (std::int64_t j = rb; j < re; ++j) {
      const std::int64_t r = ids ? ids[j] : j;
      const std::uint8_t* src = nullptr;
      if (w.panels) {
        std::uint8_t* dst = unpacked.data() + static_cast<std::size_t>(j - rb) * w.row_bytes;
        w.copy_row(r, dst);
        src = dst;
      } else {
        src = w.row(r);
      }
      if (widen) {
        float* dst = wide.data() + (j - rb) * w.cols;
        widen_bf16(src, w.cols, dst);
        src = reinterpret_cast<const std::uint8_t*>(dst);
      }
      ptrs[static_cast<std::size_t>(j - rb)] = src;
    }
    for (std::int64_t t = 0; t < n; t += T) {
      const int tt = static_cast<int>(std::min<std::int64_t>(T, n - t));
      TileArgs a{nullptr, w.cols, x + t * w.cols, &q, t, nullptr, ldy, tt};
      for (std::int64_t j = rb; j < re; j += R) {
        const int rr = static_cast<int>(std::min<std::int64_t>(R, re - j));
        a.w = ptrs.data() + (j - rb);
        a.y = y + t * ldy + j;
        (rr == R && tt == T ? full : plan.pick(kf, rr, tt))(a);
      }
    }
  }
}

void run(const WeightRef& w, const std::int32_t* ids, std::int64_t out_cols, const float* x,
         std::int64_t n, float* y, ThreadPool& pool) {
  if (n <= 0 || out_cols <= 0) return;
  // Reused between calls on the calling thread (a decode step makes hundreds of calls).
  // (A lambda does not capture a thread_local: the workers must get this thread's copy
  // through a reference.)
  thread_local QuantizedActs q_local;
  QuantizedActs& q = q_local;
  const Plan plan = make_plan(w.format, w.panels, n, w.cols);
  if (w.format == WeightFormat::Q8) {
    // (Only the AVX2 tile, picked by tile_fn, reads |q|.)
    quantize_acts(x, n, w.cols, plan.pick == &tile_fn, q);
    if (plan.panel) build_panel_acts(q, n, w.cols);
    if (plan.pairs) build_pair_layout(q, n, w.cols);
    if (plan.decode) build_decode_layout(q, w.cols);
    if (plan.amx) build_amx_q8(q, n, w.cols);
  } else if (plan.panel) {
    build_bf16_parts(x, n, w.cols, q);
  } else if (plan.amx) {
    build_amx_bf16(x, n, w.cols, q);
  }
  const std::int64_t R = plan.R;
  // Split whole tiles of R rows so the tiles (and so the results) do not depend on the
  // number of threads; each chunk should hold at least ~64 KB of weights x tokens of work.
  const std::int64_t tiles = (out_cols + R - 1) / R;
  // (On AMX a tile's work is about its weight bytes whatever the token count: the tile unit
  // does 16 tokens in the time the weights take to arrive.)
  const std::int64_t tile_work =
      R * static_cast<std::int64_t>(w.row_bytes) * (plan.amx ? 1 : std::min<std::int64_t>(n, 16));
  const std::int64_t grain = std::max<std::int64_t>(1, (std::int64_t{64} * 1024) / tile_work);
  pool.parallel_for(tiles, grain, [&](std::int64_t b, std::int64_t e) {
    compute(w, plan, ids, x, q, n, y, out_cols, b * R, std::min(out_cols, e * R));
  });
}

}  // namespace

const char* kernel_isa() {
  switch (current_isa()) {
    case Isa::Amx: return "avx512-amx";
    case Isa::Avx512: return "avx512-vnni";
    case Isa::Avx2: break;
  }
  return "avx2";
}

void set_kernel_isa(const std::string& name) {
  if (name == "avx2") {
    isa_state().store(static_cast<int>(Isa::Avx2));
  } else if (name == "avx512" || name == "avx512-vnni") {
    if (!cpu_has_avx512()) throw LmError("set_kernel_isa: this CPU has no AVX-512 VNNI");
    isa_state().store(static_cast<int>(Isa::Avx512));
  } else if (name == "amx" || name == "avx512-amx") {
    if (!amx_usable()) throw LmError("set_kernel_isa: AMX (int8 and bf16 tiles) is not available here");
    isa_state().store(static_cast<int>(Isa::Amx));
  } else if (name == "auto") {
    isa_state().store(static_cast<int>(best_isa()));
  } else {
    throw LmError("set_kernel_isa: unknown instruction set \"" + name + "\" (avx2, avx512, amx, auto)");
  }
}

void matmul(const PackedMatrix& w, const float* x, std::int64_t n, float* y, ThreadPool& pool) {
  const WeightRef ref = weight_ref(w, "matmul");
  run(ref, nullptr, ref.rows, x, n, y, pool);
}

void matmul_rows(const PackedMatrix& w, const std::vector<std::int32_t>& rows, const float* x,
                 std::int64_t n, float* y, ThreadPool& pool) {
  const WeightRef ref = weight_ref(w, "matmul_rows");
  for (std::size_t j = 0; j < rows.size(); ++j)
    if (rows[j] < 0 || rows[j] >= ref.rows)
      throw LmError("matmul_rows: row id " + std::to_string(rows[j]) + " (entry " +
                    std::to_string(j) + ") outside [0, " + std::to_string(ref.rows) + ")");
  run(ref, rows.data(), static_cast<std::int64_t>(rows.size()), x, n, y, pool);
}

std::uint64_t read_once(const void* data, std::size_t bytes, ThreadPool& pool) {
  const auto* p = static_cast<const std::uint8_t*>(data);
  constexpr std::int64_t kChunk = 64 * 1024;  // bytes per work item
  const auto chunks = static_cast<std::int64_t>((bytes + kChunk - 1) / kChunk);
  std::atomic<std::uint64_t> sum{0};
  pool.parallel_for(chunks, 1, [&](std::int64_t b, std::int64_t e) {
    const std::size_t begin = static_cast<std::size_t>(b * kChunk);
    const std::size_t end = std::min(bytes, static_cast<std::size_t>(e * kChunk));
    // Four independent accumulators keep several loads in flight per thread.
    __m256i acc[4] = {_mm256_setzero_si256(), _mm256_setzero_si256(), _mm256_setzero_si256(), _mm256_setzero_si256()};
    std::size_t i = begin;
    for (; i + 128 <= end; i += 128)
      for (int k = 0; k < 4; ++k)
        acc[k] = _mm256_xor_si256(acc[k], _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p + i + 32 * k)));
    std::uint64_t s = 0;
    for (; i < end; ++i) s += p[i];
    alignas(32) std::uint64_t lanes[4];
    _mm256_store_si256(reinterpret_cast<__m256i*>(lanes),
                       _mm256_xor_si256(_mm256_xor_si256(acc[0], acc[1]), _mm256_xor_si256(acc[2], acc[3])));
    sum.fetch_add(s ^ lanes[0] ^ lanes[1] ^ lanes[2] ^ lanes[3], std::memory_order_relaxed);
  });
  return sum.load();
}

}  // namespace bla::lm
