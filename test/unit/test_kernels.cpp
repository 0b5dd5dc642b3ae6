// Runtime kernels: packed weights (f32 / bf16 / GGML Q8_0 blocks) and the
// linear-layer products, checked against double-precision naive products.
#include <gtest/gtest.h>

#include "lm_test_util.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cmath>
#include <cstring>
#include <mutex>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/kernels.h"

using namespace bla::io;
using namespace bla::lm;

namespace {

using bla::test::error_of;

std::vector<float> random_values(std::size_t count, std::uint32_t seed, float scale = 1.0f) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> dist(0.0f, scale);
  std::vector<float> v(count);
  for (float& x : v) x = dist(rng);
  return v;
}

// The weights as the kernels see them (dequantized), [rows, cols].
std::vector<float> dequantized(const PackedMatrix& m) {
  std::vector<float> w(static_cast<std::size_t>(m.rows() * m.cols()));
  for (std::int64_t r = 0; r < m.rows(); ++r) m.row_to_float(r, w.data() + r * m.cols());
  return w;
}

struct Reference {
  std::vector<double> y;      // [n, rows] exact product of x and the dequantized weights
  std::vector<double> bound;  // [n, rows] allowed |error| for the format
};

// Double-precision product y = x w^T plus the error each output may carry.
//   f32 / bf16: float accumulation over `cols` terms, in 8 or 16 lanes then a tree; its
//     error is far below the worst case cols * 2^-24 * sum |w x| (1.8e-4 at 3072 columns).
//     We allow 1e-6 * sum |w x|; the largest error seen is under 10% of that (printed).
//   q8: the activations are rounded to int8 with a per-32 scale dx = max|x| / 127, so each
//     x differs by at most dx / 2: |error| <= sum_blocks dx/2 * sum |w| (plus the float
//     rounding allowance above, and 1e-6 * dx * sum |w| for the rounding of the scales).
Reference reference(const std::vector<float>& w, const std::vector<float>& x, std::int64_t rows,
                    std::int64_t cols, std::int64_t n, bool q8, double activation_rel = 0.0) {
  Reference ref;
  ref.y.assign(static_cast<std::size_t>(n * rows), 0.0);
  ref.bound.assign(static_cast<std::size_t>(n * rows), 0.0);
  for (std::int64_t t = 0; t < n; ++t) {
    const float* xt = x.data() + t * cols;
    for (std::int64_t r = 0; r < rows; ++r) {
      const float* wr = w.data() + r * cols;
      double s = 0.0, sabs = 0.0, qerr = 0.0;
      for (std::int64_t b = 0; b < cols; b += 32) {
        double amax = 0.0, wabs = 0.0;
        for (std::int64_t c = b; c < std::min(cols, b + 32); ++c) {
          s += static_cast<double>(wr[c]) * xt[c];
          sabs += std::fabs(static_cast<double>(wr[c]) * xt[c]);
          amax = std::max(amax, std::fabs(static_cast<double>(xt[c])));
          wabs += std::fabs(static_cast<double>(wr[c]));
        }
        qerr += (amax / 127.0) * (0.5 + 1e-6) * wabs;
      }
      ref.y[static_cast<std::size_t>(t * rows + r)] = s;
      ref.bound[static_cast<std::size_t>(t * rows + r)] = (1e-6 + activation_rel) * sabs + 1e-30 + (q8 ? qerr : 0.0);
    }
  }
  return ref;
}

const WeightFormat kFormats[] = {WeightFormat::F32, WeightFormat::BF16, WeightFormat::Q8};

// Every format, Q8 and BF16 in both layouts (the kernels read each with every instruction
// set).
std::vector<std::pair<WeightFormat, WeightLayout>> format_layouts() {
  return {{WeightFormat::F32, WeightLayout::Rows},  {WeightFormat::BF16, WeightLayout::Rows},
          {WeightFormat::Q8, WeightLayout::Rows},   {WeightFormat::Q8, WeightLayout::Panels},
          {WeightFormat::BF16, WeightLayout::Panels}};
}
std::string name_of(WeightFormat fmt, WeightLayout layout) {
  return std::string(to_string(fmt)) + (fmt == WeightFormat::F32 ? "" : layout == WeightLayout::Panels ? " panels" : " rows");
}
// A layout the shape allows (bf16 panels hold column pairs; q8 whole blocks).
bool fits(WeightFormat fmt, WeightLayout layout, std::int64_t cols) {
  if (fmt == WeightFormat::Q8) return cols % 32 == 0;
  return !(fmt == WeightFormat::BF16 && layout == WeightLayout::Panels && cols % 2 != 0);
}
// The relative error the activations may add on top of the format's bound: the AVX-512 BF16
// panel products split fp32 activations into two bf16 parts (x - hi - lo <= 2^-16 |x|).
double activation_rounding(const PackedMatrix& m) {
  return m.format() == WeightFormat::BF16 && m.layout() == WeightLayout::Panels &&
                 std::string(kernel_isa()) == "avx512-vnni"
             ? std::ldexp(1.0, -16)
             : 0.0;
}

// Runs `body` once per kernel instruction set this CPU has (AVX2 always; AVX-512 VNNI and
// AMX tiles where present), restoring the default afterwards.
template <class F>
void for_each_isa(F&& body) {
  std::vector<std::string> isas = {"avx2"};
  set_kernel_isa("auto");
  const std::string best = kernel_isa();
  if (best != "avx2") isas.push_back("avx512");
  if (best == "avx512-amx") isas.push_back("amx");
  for (const std::string& isa : isas) {
    set_kernel_isa(isa);
    SCOPED_TRACE(std::string("isa ") + kernel_isa());
    body();
  }
  set_kernel_isa("auto");
}

}  // namespace


TEST(KernelIsa, Selection) {
  set_kernel_isa("avx2");
  EXPECT_STREQ(kernel_isa(), "avx2");
  set_kernel_isa("auto");
  const std::string isa = kernel_isa();
  EXPECT_TRUE(isa == "avx2" || isa == "avx512-vnni" || isa == "avx512-amx") << isa;
  std::printf("kernel isa: %s\n", isa.c_str());
  if (isa != "avx2") {
    // "avx512" is the zmm kernels without the tile unit, whatever the CPU has beyond.
    set_kernel_isa("avx512");
    EXPECT_STREQ(kernel_isa(), "avx512-vnni");
  }
  if (isa == "avx512-amx") {
    set_kernel_isa("amx");
    EXPECT_STREQ(kernel_isa(), "avx512-amx");
  } else {
    EXPECT_CONTAINS(error_of([] { set_kernel_isa("amx"); }), "AMX");
  }
  set_kernel_isa("auto");
  EXPECT_STREQ(kernel_isa(), isa.c_str());
  EXPECT_CONTAINS(error_of([] { set_kernel_isa("sse9"); }), "sse9");
}


// ------------------------------------------------------------------ formats and packing

TEST(WeightFormat, Names) {
  EXPECT_STREQ(to_string(WeightFormat::F32), "f32");
  EXPECT_STREQ(to_string(WeightFormat::BF16), "bf16");
  EXPECT_STREQ(to_string(WeightFormat::Q8), "q8");
  EXPECT_EQ(weight_format_from_string("FP32"), WeightFormat::F32);
  EXPECT_EQ(weight_format_from_string("f32"), WeightFormat::F32);
  EXPECT_EQ(weight_format_from_string("BF16"), WeightFormat::BF16);
  EXPECT_EQ(weight_format_from_string("int8"), WeightFormat::Q8);
  EXPECT_EQ(weight_format_from_string("Q8_0"), WeightFormat::Q8);
  EXPECT_EQ(weight_format_from_string("q8"), WeightFormat::Q8);
  EXPECT_CONTAINS(error_of([] { weight_format_from_string("q4"); }), "q4");
}

// Block bytes computed by hand from GGML's block_q8_0 definition.
TEST(PackedMatrix, Q8BlocksMatchGgmlLayout) {
  std::vector<float> w(3 * 32, 0.0f);
  // Block 0: max |w| = 127, so d = 1 (fp16 0x3C00) and q = round(w), halves away from zero.
  const float b0[8] = {127.0f, 1.4f, 1.5f, -2.5f, -0.49f, 0.5f, -127.0f, 3.0f};
  for (int i = 0; i < 8; ++i) w[i] = b0[i];
  // Block 1: w = (i - 10) / 10, max 2.1: d = 2.1 / 127 = 0.0165354 = 2^-6 * 1.058268, fp16
  // exponent 9, mantissa round(0.058268 * 1024) = 60 -> 0x243C; q = round(w * 60.476).
  for (int i = 0; i < 32; ++i) w[32 + i] = static_cast<float>(i - 10) / 10.0f;
  // Block 2: all zero -> d = 0, q = 0.
  // The same GGML bytes whatever the layout in memory (a panel holds 16 rows).
  for (WeightLayout layout : {WeightLayout::Rows, WeightLayout::Panels}) {
  SCOPED_TRACE(layout == WeightLayout::Rows ? "rows" : "panels");
  PackedMatrix m = PackedMatrix::from_float(w.data(), 1, 96, WeightFormat::Q8, layout);
  EXPECT_EQ(m.layout(), layout);
  EXPECT_EQ(m.bytes(), (layout == WeightLayout::Rows ? 1u : 16u) * 3u * 34u);
  std::vector<std::uint8_t> p(3 * 34);
  m.q8_row_blocks(0, p.data());
  auto scale_bits = [&](int block) {
    return static_cast<std::uint16_t>(p[34 * block] | (p[34 * block + 1] << 8));
  };
  auto q = [&](int block, int i) { return static_cast<int>(static_cast<std::int8_t>(p[34 * block + 2 + i])); };
  EXPECT_EQ(scale_bits(0), 0x3C00);
  const int q0[8] = {127, 1, 2, -3, 0, 1, -127, 3};
  for (int i = 0; i < 8; ++i) EXPECT_EQ(q(0, i), q0[i]) << i;
  for (int i = 8; i < 32; ++i) EXPECT_EQ(q(0, i), 0) << i;
  EXPECT_EQ(scale_bits(1), 0x243C);
  EXPECT_EQ(q(1, 0), -60);   // -1.0 * 60.476
  EXPECT_EQ(q(1, 5), -30);   // -0.5 * 60.476
  EXPECT_EQ(q(1, 10), 0);
  EXPECT_EQ(q(1, 15), 30);
  EXPECT_EQ(q(1, 25), 91);   // 1.5 * 60.476 = 90.71
  EXPECT_EQ(q(1, 31), 127);
  EXPECT_EQ(scale_bits(2), 0x0000);
  for (int i = 0; i < 32; ++i) EXPECT_EQ(q(2, i), 0);
  EXPECT_CONTAINS(error_of([&] { m.q8_row_blocks(1, p.data()); }), "row 1");
  }
  // Other formats have no Q8 rows.
  PackedMatrix f = PackedMatrix::from_float(w.data(), 1, 96, WeightFormat::F32);
  std::vector<std::uint8_t> none(3 * 34);
  EXPECT_CONTAINS(error_of([&] { f.q8_row_blocks(0, none.data()); }), "f32");
  EXPECT_EQ(f.layout(), WeightLayout::Rows);
  EXPECT_NE(f.raw_f32(), nullptr);
  EXPECT_EQ(f.raw_bf16(), nullptr);
}

// The packing against a plain scalar transcription of GGML's quantize_row_q8_0_ref, on
// random rows with a wide range of magnitudes (and exact halves, where rounding matters).
TEST(PackedMatrix, Q8MatchesScalarGgmlReference) {
  const std::int64_t rows = 64, cols = 256;
  std::vector<float> w = random_values(static_cast<std::size_t>(rows * cols), 3);
  std::mt19937 rng(4);
  for (std::int64_t r = 0; r < rows; ++r) {
    const float scale = std::ldexp(1.0f, static_cast<int>(rng() % 40) - 20);
    for (std::int64_t c = 0; c < cols; ++c) w[r * cols + c] *= scale;
  }
  // Row 0: values on half steps of d = 1 (max 127), so w * id lands exactly on .5.
  for (std::int64_t c = 0; c < cols; ++c) w[c] = static_cast<float>(static_cast<int>(c % 64) - 32) + 0.5f;
  for (std::int64_t c = 0; c < cols; c += 32) w[c] = 127.0f;
  for (WeightLayout layout : {WeightLayout::Rows, WeightLayout::Panels}) {
  PackedMatrix m = PackedMatrix::from_float(w.data(), rows, cols, WeightFormat::Q8, layout);
  std::vector<std::uint8_t> p(static_cast<std::size_t>(cols / 32 * 34));
  for (std::int64_t r = 0; r < rows; ++r) {
    m.q8_row_blocks(r, p.data());
    for (std::int64_t b = 0; b < cols / 32; ++b) {
      const float* v = w.data() + r * cols + b * 32;
      float amax = 0.0f;
      for (int i = 0; i < 32; ++i) amax = std::max(amax, std::fabs(v[i]));
      const float d = amax / 127.0f;
      const float id = d != 0.0f ? 1.0f / d : 0.0f;
      const std::uint16_t h = float_to_f16(d);
      ASSERT_EQ(p[b * 34] | (p[b * 34 + 1] << 8), h) << "row " << r << " block " << b;
      for (int i = 0; i < 32; ++i)
        ASSERT_EQ(static_cast<std::int8_t>(p[b * 34 + 2 + i]), static_cast<std::int8_t>(std::round(v[i] * id)))
            << "row " << r << " block " << b << " i " << i << " w " << v[i];
    }
  }
  }
}

TEST(PackedMatrix, RowToFloatPerFormat) {
  const std::int64_t rows = 21, cols = 96;
  const std::vector<float> w = random_values(static_cast<std::size_t>(rows * cols), 7);
  for (const auto& [fmt, layout] : format_layouts()) {
    PackedMatrix m = PackedMatrix::from_float(w.data(), rows, cols, fmt, layout);
    std::vector<std::uint8_t> blocks(static_cast<std::size_t>(cols / 32 * 34));
    EXPECT_EQ(m.rows(), rows);
    EXPECT_EQ(m.cols(), cols);
    EXPECT_EQ(m.format(), fmt);
    std::vector<float> out(static_cast<std::size_t>(cols));
    for (std::int64_t r = 0; r < rows; ++r) {
      m.row_to_float(r, out.data());
      for (std::int64_t c = 0; c < cols; ++c) {
        const float v = w[static_cast<std::size_t>(r * cols + c)];
        switch (fmt) {
          case WeightFormat::F32: ASSERT_EQ(out[c], v); break;
          case WeightFormat::BF16: ASSERT_EQ(out[c], bf16_to_float(float_to_bf16(v))); break;
          case WeightFormat::Q8: {
            // Exactly d * q from the stored block.
            m.q8_row_blocks(r, blocks.data());
            const std::uint8_t* blk = blocks.data() + (c / 32) * 34;
            const float d = f16_to_float(static_cast<std::uint16_t>(blk[0] | (blk[1] << 8)));
            ASSERT_EQ(out[c], d * static_cast<float>(static_cast<std::int8_t>(blk[2 + c % 32])));
            // And within half a step (plus the fp16 rounding of d, 127 * 2^-11 * d) of w.
            float amax = 0.0f;
            for (int i = 0; i < 32; ++i)
              amax = std::max(amax, std::fabs(w[static_cast<std::size_t>(r * cols + c / 32 * 32 + i)]));
            ASSERT_LE(std::fabs(out[c] - v), amax / 127.0f * 0.57f);
            break;
          }
        }
      }
    }
    EXPECT_THROW(m.row_to_float(rows, out.data()), LmError);
    EXPECT_THROW(m.row_to_float(-1, out.data()), LmError);
  }
  PackedMatrix bf = PackedMatrix::from_float(w.data(), rows, cols, WeightFormat::BF16, WeightLayout::Rows);
  EXPECT_EQ(PackedMatrix::from_float(w.data(), rows, cols, WeightFormat::BF16, WeightLayout::Panels).raw_bf16(), nullptr);
  ASSERT_NE(bf.raw_bf16(), nullptr);
  EXPECT_EQ(bf.raw_bf16()[7], float_to_bf16(w[7]));
  EXPECT_EQ(bf.bytes(), static_cast<std::size_t>(rows * cols * 2));
}

TEST(PackedMatrix, FromTensorConvertsAndRejects) {
  const std::int64_t rows = 3, cols = 64;
  const std::vector<float> w = random_values(static_cast<std::size_t>(rows * cols), 11);
  for (DType dt : {DType::F32, DType::F16, DType::BF16}) {
    TensorData td = TensorData::from_float("model.w", dt, {rows, cols}, w);
    TensorView v;
    v.name = "model.w";
    v.dtype = dt;
    v.shape = {rows, cols};
    v.data = td.bytes.data();
    v.bytes = td.bytes.size();
    v.file = "x.safetensors";
    const std::vector<float> as_float = to_float(v);
    for (WeightFormat fmt : kFormats) {
      PackedMatrix a = PackedMatrix::from_tensor(v, fmt);
      PackedMatrix b = PackedMatrix::from_float(as_float.data(), rows, cols, fmt);
      EXPECT_EQ(dequantized(a), dequantized(b));
    }
  }
  TensorView one_d;
  one_d.name = "model.norm.weight";
  one_d.dtype = DType::F32;
  one_d.shape = {64};
  one_d.data = reinterpret_cast<const std::uint8_t*>(w.data());
  one_d.bytes = 64 * 4;
  one_d.file = "x.safetensors";
  std::string msg = error_of([&] { PackedMatrix::from_tensor(one_d, WeightFormat::F32); });
  EXPECT_CONTAINS(msg, "model.norm.weight");
  EXPECT_CONTAINS(msg, "x.safetensors");
  std::vector<std::uint8_t> i8(rows * cols, 1);
  TensorView ints;
  ints.name = "model.q.weight";
  ints.dtype = DType::I8;
  ints.shape = {rows, cols};
  ints.data = i8.data();
  ints.bytes = i8.size();
  ints.file = "y.safetensors";
  msg = error_of([&] { PackedMatrix::from_tensor(ints, WeightFormat::Q8); });
  EXPECT_CONTAINS(msg, "model.q.weight");
  EXPECT_CONTAINS(msg, "I8");
  // Q8 needs whole blocks of 32 columns.
  TensorView odd;
  odd.name = "model.odd.weight";
  odd.dtype = DType::F32;
  odd.shape = {2, 48};
  odd.data = reinterpret_cast<const std::uint8_t*>(w.data());
  odd.bytes = 2 * 48 * 4;
  odd.file = "z.safetensors";
  msg = error_of([&] { PackedMatrix::from_tensor(odd, WeightFormat::Q8); });
  EXPECT_CONTAINS(msg, "model.odd.weight");
  EXPECT_CONTAINS(msg, "48");
  EXPECT_NO_THROW(PackedMatrix::from_tensor(odd, WeightFormat::BF16));
  EXPECT_THROW(PackedMatrix::from_float(w.data(), 2, 40, WeightFormat::Q8), LmError);
}

// ------------------------------------------------------------------ products

struct Shape {
  std::int64_t rows, cols;
};

// Rows deliberately not multiples of the kernels' tiles; n covers decode, small and big
// prefill batches.
TEST(Matmul, AllFormatsMatchDoubleReference) {
  for_each_isa([&] {
    // Rows are not multiples of the tiles (4 x 1 decode; 2 x 4 / 4 x 8 q8; 4 x 3 / 4 x 6
    // float); 45 and 200 columns (float formats only) exercise the column tails.
    const Shape shapes[] = {{1, 32}, {5, 64}, {37, 96}, {131, 256}, {67, 1024}, {19, 3072},
                            {7, 45}, {9, 200}};
    ThreadPool pool(2);
    std::uint32_t seed = 100;
    const auto layouts = format_layouts();
    std::vector<double> worst(layouts.size(), 0.0);  // as format_layouts()
    for (const Shape& s : shapes) {
      for (std::int64_t n : {1, 2, 7, 64}) {
        const std::vector<float> w = random_values(static_cast<std::size_t>(s.rows * s.cols), seed++, 0.05f);
        const std::vector<float> x = random_values(static_cast<std::size_t>(n * s.cols), seed++);
        for (std::size_t f = 0; f < layouts.size(); ++f) {
          const auto [fmt, layout] = layouts[f];
          if (!fits(fmt, layout, s.cols)) continue;
          PackedMatrix m = PackedMatrix::from_float(w.data(), s.rows, s.cols, fmt, layout);
          const std::vector<float> wd = dequantized(m);
          const Reference ref = reference(wd, x, s.rows, s.cols, n, fmt == WeightFormat::Q8, activation_rounding(m));
          std::vector<float> y(static_cast<std::size_t>(n * s.rows), -1e30f);
          matmul(m, x.data(), n, y.data(), pool);
          for (std::size_t i = 0; i < y.size(); ++i) {
            const double err = std::fabs(y[i] - ref.y[i]);
            ASSERT_LE(err, ref.bound[i]) << name_of(fmt, layout) << " rows " << s.rows << " cols " << s.cols
                                         << " n " << n << " index " << i << " y " << y[i]
                                         << " ref " << ref.y[i];
            worst[f] = std::max(worst[f], err / ref.bound[i]);
          }
        }
      }
    }
    // Errors seen, as a fraction of the allowed bound (printed for the record).
    std::printf("%s: worst error / bound: f32 %.3g  bf16 rows %.3g  q8 rows %.3g  q8 panels %.3g  bf16 panels %.3g\n",
                kernel_isa(), worst[0], worst[1], worst[2], worst[3], worst[4]);
  });
}

// The small batches of a one-pass decision (a few prompt positions plus a candidate tree):
// every token count 1..17 and 31..33 (one and two AMX token tiles of 16, partial ones,
// the zmm tiles' 2 / 4 / 6 / 8 tokens), row counts around the 16-row AMX tile (its
// zero-padded partial copy) and the 4-row zmm tiles, widths of one q8 block, odd block
// counts and bf16 widths that are not whole 32-column chunks.
TEST(Matmul, SmallBatchesMatchDoubleReference) {
  for_each_isa([&] {
    const Shape shapes[] = {{1, 32}, {15, 96}, {16, 64}, {17, 160}, {33, 32}, {50, 1024}, {21, 48}, {18, 200}};
    ThreadPool pool(2);
    std::uint32_t seed = 700;
    const auto layouts = format_layouts();
    std::vector<double> worst(layouts.size(), 0.0);  // as format_layouts()
    std::vector<std::int64_t> counts;
    for (std::int64_t n = 1; n <= 17; ++n) counts.push_back(n);
    for (std::int64_t n : {31, 32, 33}) counts.push_back(n);
    for (const Shape& s : shapes) {
      const std::vector<float> w = random_values(static_cast<std::size_t>(s.rows * s.cols), seed++, 0.05f);
      for (std::size_t f = 0; f < layouts.size(); ++f) {
        const auto [fmt, layout] = layouts[f];
        if (!fits(fmt, layout, s.cols)) continue;
        PackedMatrix m = PackedMatrix::from_float(w.data(), s.rows, s.cols, fmt, layout);
        const std::vector<float> wd = dequantized(m);
        for (std::int64_t n : counts) {
          const std::vector<float> x = random_values(static_cast<std::size_t>(n * s.cols), seed++);
          const Reference ref =
              reference(wd, x, s.rows, s.cols, n, fmt == WeightFormat::Q8, activation_rounding(m));
          std::vector<float> y(static_cast<std::size_t>(n * s.rows), -1e30f);
          matmul(m, x.data(), n, y.data(), pool);
          for (std::size_t i = 0; i < y.size(); ++i) {
            const double err = std::fabs(y[i] - ref.y[i]);
            ASSERT_LE(err, ref.bound[i]) << name_of(fmt, layout) << " rows " << s.rows << " cols " << s.cols << " n " << n
                                         << " index " << i << " y " << y[i] << " ref " << ref.y[i];
            worst[f] = std::max(worst[f], err / ref.bound[i]);
          }
        }
      }
    }
    std::printf("%s small batches: worst error / bound: f32 %.3g  bf16 rows %.3g  q8 rows %.3g  q8 panels %.3g  "
                "bf16 panels %.3g\n",
                kernel_isa(), worst[0], worst[1], worst[2], worst[3], worst[4]);
  });
}

// Exact GGML semantics for n == 1: with activations that are already exact int8 multiples
// of a power-of-two scale, the q8 x q8 product has no activation rounding at all.
TEST(Matmul, Q8ExactWhenActivationsAreOnTheGrid) {
  for_each_isa([&] {
    const std::int64_t rows = 45, cols = 512;
    const std::vector<float> w = random_values(static_cast<std::size_t>(rows * cols), 5);
    std::mt19937 rng(9);
    std::vector<float> x(static_cast<std::size_t>(cols));
    for (std::int64_t b = 0; b < cols; b += 32) {
      // max |x| in each block is exactly 127 * 2^-5, so dx = 2^-5 and every x = k * 2^-5.
      for (int i = 0; i < 32; ++i) x[b + i] = static_cast<float>(static_cast<int>(rng() % 255) - 127) / 32.0f;
      x[b + rng() % 32] = 127.0f / 32.0f;
    }
    for (WeightLayout layout : {WeightLayout::Rows, WeightLayout::Panels}) {
      PackedMatrix m = PackedMatrix::from_float(w.data(), rows, cols, WeightFormat::Q8, layout);
      const std::vector<float> wd = dequantized(m);
      ThreadPool pool(2);
      std::vector<float> y(static_cast<std::size_t>(rows));
      matmul(m, x.data(), 1, y.data(), pool);
      const Reference ref = reference(wd, x, rows, cols, 1, false);
      for (std::int64_t r = 0; r < rows; ++r) EXPECT_NEAR(y[r], ref.y[r], ref.bound[r]) << name_of(WeightFormat::Q8, layout) << " " << r;
    }
  });
}

// WeightLayout::Auto follows the instruction set at the time the matrix is made: panels where
// the zmm kernels run without AMX tiles.
TEST(PackedMatrix, AutoLayoutFollowsTheKernels) {
  const std::vector<float> w = random_values(64 * 64, 41);
  for_each_isa([&] {
    const PackedMatrix m = PackedMatrix::from_float(w.data(), 64, 64, WeightFormat::Q8);
    EXPECT_EQ(m.layout(), std::string(kernel_isa()) == "avx512-vnni" ? WeightLayout::Panels : WeightLayout::Rows);
    __builtin_cpu_init();
    const bool bf16_panels = std::string(kernel_isa()) == "avx512-vnni" && __builtin_cpu_supports("avx512bf16");
    EXPECT_EQ(PackedMatrix::from_float(w.data(), 64, 64, WeightFormat::BF16).layout(),
              bf16_panels ? WeightLayout::Panels : WeightLayout::Rows);
    // bf16 panels hold column pairs: an odd width stays in rows, and asking for panels fails.
    EXPECT_EQ(PackedMatrix::from_float(w.data(), 64, 63, WeightFormat::BF16).layout(), WeightLayout::Rows);
    EXPECT_CONTAINS(error_of([&] { PackedMatrix::from_float(w.data(), 64, 63, WeightFormat::BF16, WeightLayout::Panels); }),
                    "even column count");
    EXPECT_EQ(PackedMatrix::from_float(w.data(), 64, 64, WeightFormat::F32, WeightLayout::Panels).layout(),
              WeightLayout::Rows);
  });
}

// On panels a token's outputs do not depend on the batch it is computed in: the same 16-row
// block sums and the same float sequence whether a decode step (n = 1) or a pass of many.
TEST(Matmul, PanelTokenResultIndependentOfBatch) {
  for_each_isa([&] {
    if (std::string(kernel_isa()) != "avx512-vnni") return;
    const std::int64_t rows = 83, cols = 320;
    const std::vector<float> w = random_values(static_cast<std::size_t>(rows * cols), 51, 0.05f);
    const PackedMatrix m = PackedMatrix::from_float(w.data(), rows, cols, WeightFormat::Q8, WeightLayout::Panels);
    ThreadPool pool(2);
    for (std::int64_t n : {2, 5, 12, 13, 17, 40}) {
      const std::vector<float> x = random_values(static_cast<std::size_t>(n * cols), 52 + static_cast<std::uint32_t>(n));
      std::vector<float> batch(static_cast<std::size_t>(n * rows));
      matmul(m, x.data(), n, batch.data(), pool);
      for (std::int64_t t = 0; t < n; ++t) {
        std::vector<float> one(static_cast<std::size_t>(rows));
        matmul(m, x.data() + t * cols, 1, one.data(), pool);
        for (std::int64_t r = 0; r < rows; ++r)
          ASSERT_EQ(one[static_cast<std::size_t>(r)], batch[static_cast<std::size_t>(t * rows + r)]) << "n " << n << " t " << t << " r " << r;
      }
    }
  });
}

TEST(Matmul, SameResultForAnyThreadCount) {
  for_each_isa([&] {
    const std::int64_t rows = 301, cols = 384;
    const std::vector<float> w = random_values(static_cast<std::size_t>(rows * cols), 21);
    for (std::int64_t n : {1, 9, 17}) {
      const std::vector<float> x = random_values(static_cast<std::size_t>(n * cols), 22);
      for (const auto& [fmt, layout] : format_layouts()) {
        PackedMatrix m = PackedMatrix::from_float(w.data(), rows, cols, fmt, layout);
        std::vector<float> y1(static_cast<std::size_t>(n * rows)), y3(y1.size());
        ThreadPool p1(1), p3(3);
        matmul(m, x.data(), n, y1.data(), p1);
        matmul(m, x.data(), n, y3.data(), p3);
        // Each output is computed by the same code whichever thread runs it.
        EXPECT_EQ(y1, y3) << name_of(fmt, layout) << " n " << n;
      }
    }
  });
}

TEST(MatmulRows, EqualsMatchingColumnsOfMatmul) {
  for_each_isa([&] {
    const std::int64_t rows = 517, cols = 256;
    const std::vector<float> w = random_values(static_cast<std::size_t>(rows * cols), 31, 0.1f);
    const std::vector<std::int32_t> ids = {516, 0, 3, 3, 100, 255, 256, 1, 400, 13, 77};
    ThreadPool pool(2);
    for (std::int64_t n : {1, 2, 7, 17, 64}) {
      const std::vector<float> x = random_values(static_cast<std::size_t>(n * cols), 32 + n);
      for (const auto& [fmt, layout] : format_layouts()) {
        PackedMatrix m = PackedMatrix::from_float(w.data(), rows, cols, fmt, layout);
        std::vector<float> full(static_cast<std::size_t>(n * rows));
        matmul(m, x.data(), n, full.data(), pool);
        std::vector<float> part(static_cast<std::size_t>(n) * ids.size());
        matmul_rows(m, ids, x.data(), n, part.data(), pool);
        for (std::int64_t t = 0; t < n; ++t)
          for (std::size_t j = 0; j < ids.size(); ++j) {
            const float a = part[static_cast<std::size_t>(t) * ids.size() + j];
            const float b = full[static_cast<std::size_t>(t * rows + ids[j])];
            ASSERT_NEAR(a, b, 1e-5f * (1.0f + std::fabs(b)))
                << name_of(fmt, layout) << " n " << n << " t " << t << " j " << j;
          }
      }
    }
    PackedMatrix m = PackedMatrix::from_float(w.data(), rows, cols, WeightFormat::Q8);
    std::vector<float> x(cols, 1.0f), y(4);
    EXPECT_CONTAINS(error_of([&] { matmul_rows(m, {0, 517}, x.data(), 1, y.data(), pool); }), "517");
    EXPECT_CONTAINS(error_of([&] { matmul_rows(m, {-1}, x.data(), 1, y.data(), pool); }), "-1");
    // An empty row list writes nothing.
    matmul_rows(m, {}, x.data(), 1, y.data(), pool);
  });
}
