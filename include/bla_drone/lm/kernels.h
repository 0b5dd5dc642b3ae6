// The numeric kernels of the transformer runtime: linear layers whose weights are held in
// fp32, bf16 or 8-bit with per-group scales, run on the common thread pool.
//
// Shapes follow the Hugging Face convention: a linear weight is [out, in] (rows = outputs),
// activations are row-major [n, in], results [n, out].
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "bla_drone/common/thread_pool.h"
#include "bla_drone/io/safetensors.h"  // TensorView
#include "bla_drone/lm/error.h"

namespace bla::lm {

using bla::common::ThreadPool;

// How the runtime stores a weight matrix.
//   F32: as is.  BF16: upper 16 bits of fp32, rounded to nearest even.
//   Q8:  the layout of GGML's Q8_0: each row is cut into blocks of kQ8Block consecutive
//        input columns; a block stores an fp16 scale d = max|w| / 127 and 32 int8 values
//        q = round(w / d), w ~ d * q. Identical blocks go into GGUF as Q8_0 unchanged.
enum class WeightFormat { F32, BF16, Q8 };
constexpr int kQ8Block = 32;

// Where a matrix's values lie in memory (F32 is always row-major):
//   Rows:   row after row (for Q8 GGML's block_q8_0 rows).
//   Panels: 16 rows at a time (kPanelRows), so that one 64-byte load holds a few columns of
//           all 16 rows and feeds a 16-row product for every token of a batch: a pass over a
//           few to a few dozen tokens then costs about one read of the weights.
//           Q8: per block of 32 columns the 16 rows' quants interleaved 4 columns at a time,
//           stored + 128 as unsigned bytes, and apart from them the 16 fp16 scales (read by
//           AVX-512 VNNI). BF16: the 16 rows interleaved 2 columns at a time (read by
//           AVX-512 BF16; needs an even column count). Rows are padded to a multiple of 16.
//   Auto:   Panels where the kernels run on AVX-512 without AMX tiles at the time the matrix
//           is made (kernel_isa() == "avx512-vnni"; for BF16 also the CPU's AVX-512 BF16
//           and an even column count), Rows otherwise (AMX tiles and the AVX2 kernels read
//           rows). Products work on either layout with every instruction set; a layout the
//           current one does not read is unpacked per block of rows, which is slower but
//           gives the same results as the other layout there.
enum class WeightLayout { Auto, Rows, Panels };
constexpr int kPanelRows = 16;

const char* to_string(WeightFormat format);  // "f32", "bf16", "q8"
// Accepts "f32"/"fp32", "bf16", "q8"/"int8"/"q8_0" (case-insensitive); throws LmError.
WeightFormat weight_format_from_string(const std::string& name);

// One linear layer's weight [rows = out, cols = in], owned, 64-byte aligned, in `format`.
// Q8 needs cols % kQ8Block == 0 (every Qwen3 width is; from_* throws LmError otherwise).
class PackedMatrix {
 public:
  PackedMatrix();
  ~PackedMatrix();
  PackedMatrix(PackedMatrix&&) noexcept;
  PackedMatrix& operator=(PackedMatrix&&) noexcept;

  // Converts a 2-D F32/F16/BF16 tensor; throws LmError naming the tensor and file if it is
  // not 2-D or has another dtype. `layout` matters for Q8 and BF16.
  static PackedMatrix from_tensor(const io::TensorView& tensor, WeightFormat format,
                                  WeightLayout layout = WeightLayout::Auto);
  // `values` is [rows, cols] row-major. `layout` matters for Q8 and BF16.
  static PackedMatrix from_float(const float* values, std::int64_t rows, std::int64_t cols,
                                 WeightFormat format, WeightLayout layout = WeightLayout::Auto);

  std::int64_t rows() const;
  std::int64_t cols() const;
  WeightFormat format() const;
  WeightLayout layout() const;    // Rows or Panels (always Rows for F32)
  std::size_t bytes() const;  // storage size (what one pass over the weights reads)

  // Row r as float (dequantized): out[cols]. Used for embedding lookups.
  void row_to_float(std::int64_t r, float* out) const;
  // Q8 only: row r's blocks (cols / kQ8Block of them), each 2 bytes of fp16 scale then
  // 32 int8 — the exact GGML block_q8_0 bytes, whatever the layout — into out[cols / 32 *
  // 34]. For export. Throws LmError for another format or a row outside [0, rows).
  void q8_row_blocks(std::int64_t r, std::uint8_t* out) const;
  // BF16 only: raw_bf16(), F32 only: raw_f32(), both [rows, cols] row-major; nullptr when
  // the matrix has another format (or BF16 panels: row_to_float reads any layout).
  const std::uint16_t* raw_bf16() const;
  const float* raw_f32() const;

  struct Impl;
  const Impl* impl() const { return impl_.get(); }  // for the kernels

 private:
  std::unique_ptr<Impl> impl_;
};

// y[n, w.rows()] = x[n, w.cols()] * w^T.  n == 1 is the decode case (bandwidth-bound
// matrix-vector product: threads split the rows), n > 1 the batched prefill (matrix
// product, weights read once per block of rows). For Q8 the activations are quantized to
// 8 bits per kQ8Block group as GGML does (dx = max|x| / 127, kept in fp32); the result then
// differs from the product with the dequantized weights by at most
// sum over blocks of dx / 2 * sum |w|. For BF16 panels on AVX-512 BF16 the fp32
// activations are split into two bf16 parts, so the result differs from the fp32 product
// with the weights by at most 2^-16 * sum |w x| (plus fp32 rounding). Each output is
// computed the same way whatever the thread count (results are reproducible run to run);
// on Q8 panels a token's outputs are also the same whatever the batch it comes in. x and y
// must not overlap.
void matmul(const PackedMatrix& w, const float* x, std::int64_t n, float* y, ThreadPool& pool);

// Only the listed output rows: y[n, rows.size()], column j = row rows[j] of w. Used for
// logits restricted to an allowed token set. Row ids are checked (LmError when outside).
void matmul_rows(const PackedMatrix& w, const std::vector<std::int32_t>& rows, const float* x,
                 std::int64_t n, float* y, ThreadPool& pool);

// Reads `bytes` bytes at `data` once with the pool's threads (256-bit loads, split like the
// decode products) and returns a checksum of them, so the reads cannot be optimised away.
// For the bench: the time one pass over the weights takes at the memory's read rate.
std::uint64_t read_once(const void* data, std::size_t bytes, ThreadPool& pool);

// The instruction set the kernels run with (chosen at run time; the build targets AVX2):
//   "avx512-amx": AVX-512 VNNI and AMX tiles with int8 and bf16 products, which Linux lets
//      this process use (asked for once). Products of 2 or more tokens in q8 and bf16 then
//      run on the tile unit, 16 weight rows x 16 tokens a tile, so a small batch (a one-pass
//      decision) costs about one read of the weights; one token stays on the zmm kernels.
//      bf16 activations are split into three bf16 parts there, so results keep fp32
//      accuracy.
//   "avx512-vnni": AVX-512 F/BW/DQ/VL and VNNI (and BF16 where the CPU has it): the zmm
//      kernels, which read Q8 and BF16 panels (see WeightLayout).   "avx2": otherwise.
// The environment variable BLA_KERNEL_ISA=avx2 / avx512 or set_kernel_isa("avx2" /
// "avx512" / "amx") forces a level (tests cover each the CPU has); set_kernel_isa("auto")
// restores the best. Not to be called while a product runs.
const char* kernel_isa();
void set_kernel_isa(const std::string& name);

}  // namespace bla::lm
