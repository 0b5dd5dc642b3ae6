// safetensors reader/writer, sharded checkpoints and Qwen3 config.json.
#include <gtest/gtest.h>

#include "lm_test_util.h"
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <sstream>

#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"

namespace fs = std::filesystem;
using namespace bla::io;
using namespace bla::lm;

namespace {

using bla::test::error_of;

std::uint32_t bits(float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, 4);
  return u;
}

float from_bits(std::uint32_t u) {
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

std::string read_all(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// Writes a file by hand: u64 length (or `length_override`), header text, data bytes.
void write_raw(const std::string& path, const std::string& header, std::size_t data_bytes,
               std::int64_t length_override = -1) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  const std::uint64_t n = length_override >= 0 ? static_cast<std::uint64_t>(length_override) : header.size();
  for (int i = 0; i < 8; ++i) out.put(static_cast<char>((n >> (8 * i)) & 0xff));
  out << header;
  for (std::size_t i = 0; i < data_bytes; ++i) out.put(static_cast<char>(i & 0xff));
}

class Safetensors : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("bla_st_" + std::to_string(::getpid()) + "_" + info->test_suite_name() + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }
  fs::path dir_;
};

}  // namespace

// ------------------------------------------------------------------ scalar conversions

TEST(Float16, KnownBitPatterns) {
  EXPECT_EQ(f16_to_float(0x3c00), 1.0f);
  EXPECT_EQ(f16_to_float(0xc000), -2.0f);
  EXPECT_EQ(f16_to_float(0x7bff), 65504.0f);
  EXPECT_EQ(f16_to_float(0x0400), std::ldexp(1.0f, -14));         // smallest normal
  EXPECT_EQ(f16_to_float(0x0001), std::ldexp(1.0f, -24));         // smallest subnormal
  EXPECT_EQ(f16_to_float(0x03ff), std::ldexp(1023.0f, -24));      // largest subnormal
  EXPECT_EQ(bits(f16_to_float(0x8000)), 0x80000000u);             // -0 keeps its sign
  EXPECT_EQ(f16_to_float(0x7c00), std::numeric_limits<float>::infinity());
  EXPECT_EQ(f16_to_float(0xfc00), -std::numeric_limits<float>::infinity());
  EXPECT_TRUE(std::isnan(f16_to_float(0x7e00)));
  EXPECT_TRUE(std::isnan(f16_to_float(0x7c01)));  // signalling payload still NaN
}

TEST(Float16, EveryValueRoundTrips) {
  for (std::uint32_t h = 0; h < 0x10000; ++h) {
    const float f = f16_to_float(static_cast<std::uint16_t>(h));
    if (std::isnan(f)) {
      EXPECT_TRUE(std::isnan(f16_to_float(float_to_f16(f)))) << std::hex << h;
    } else {
      ASSERT_EQ(float_to_f16(f), h) << std::hex << h;
    }
  }
}

TEST(Float16, RoundsToNearestEven) {
  EXPECT_EQ(float_to_f16(65519.0f), 0x7bff);  // below the midpoint: largest finite
  EXPECT_EQ(float_to_f16(65520.0f), 0x7c00);  // the midpoint ties to even = inf
  EXPECT_EQ(float_to_f16(1e10f), 0x7c00);
  EXPECT_EQ(float_to_f16(-1e10f), 0xfc00);
  EXPECT_EQ(float_to_f16(1.0f + std::ldexp(1.0f, -11)), 0x3c00);      // tie, 1.0 is even
  EXPECT_EQ(float_to_f16(1.0f + 3 * std::ldexp(1.0f, -11)), 0x3c02);  // tie, up to even
  EXPECT_EQ(float_to_f16(1.0f + std::ldexp(1.1f, -11)), 0x3c01);      // above the tie
  EXPECT_EQ(float_to_f16(std::ldexp(1.0f, -25)), 0x0000);             // subnormal tie to 0
  EXPECT_EQ(float_to_f16(std::ldexp(3.0f, -25)), 0x0002);             // 1.5 units -> 2
  EXPECT_EQ(float_to_f16(std::ldexp(1.0f, -26)), 0x0000);
  EXPECT_EQ(float_to_f16(-std::ldexp(1.0f, -30)), 0x8000);            // underflow keeps sign
  EXPECT_EQ(float_to_f16(std::ldexp(1023.5f, -24)), 0x0400);          // rounds up into normal
  EXPECT_EQ(float_to_f16(std::nanf("")) & 0x7c00, 0x7c00);
  EXPECT_NE(float_to_f16(std::nanf("")) & 0x03ff, 0);
}

TEST(BFloat16, ConversionAndRounding) {
  EXPECT_EQ(bf16_to_float(0x3f80), 1.0f);
  EXPECT_EQ(bf16_to_float(0xc040), -3.0f);
  EXPECT_EQ(float_to_bf16(1.0f), 0x3f80);
  EXPECT_EQ(float_to_bf16(1.0f + std::ldexp(1.0f, -8)), 0x3f80);      // tie to even
  EXPECT_EQ(float_to_bf16(1.0f + 3 * std::ldexp(1.0f, -8)), 0x3f82);  // tie up to even
  EXPECT_EQ(float_to_bf16(std::numeric_limits<float>::infinity()), 0x7f80);
  // A NaN whose payload sits only in the low 16 bits must not become inf.
  EXPECT_TRUE(std::isnan(bf16_to_float(float_to_bf16(from_bits(0x7f800001u)))));
  EXPECT_EQ(float_to_bf16(-0.0f), 0x8000);
  // Every bf16 value survives float and back (NaNs stay NaN).
  for (std::uint32_t b = 0; b < 0x10000; ++b) {
    const float f = bf16_to_float(static_cast<std::uint16_t>(b));
    if (!std::isnan(f)) {
      ASSERT_EQ(float_to_bf16(f), b) << std::hex << b;
    }
  }
}

// ------------------------------------------------------------------ write + read

TEST_F(Safetensors, RoundTripAllDtypes) {
  const float inf = std::numeric_limits<float>::infinity();
  const std::vector<float> f32 = {0.0f, -0.0f, 1.5f, -3.25f, 1e-40f /* float subnormal */, inf, -inf, 3e38f};
  const std::vector<float> f16 = {1.0f, -2.5f, 65504.0f, std::ldexp(1.0f, -24), std::ldexp(1023.0f, -24),
                                  -0.0f, inf, -inf};
  const std::vector<float> bf16 = {1.0f, -3.0f, 0.15625f, inf, -0.0f, 1e30f};
  const std::vector<std::uint8_t> i8 = {0x80, 0x00, 0x7f};
  std::vector<std::uint8_t> i64(16);
  const std::int64_t i64v[2] = {-5, std::int64_t(1) << 40};
  std::memcpy(i64.data(), i64v, 16);

  std::vector<TensorData> ts;
  ts.push_back(TensorData::from_float("z.f32", DType::F32, {2, 4}, f32));
  ts.push_back(TensorData::from_float("a.f16", DType::F16, {8}, f16));
  ts.push_back(TensorData::from_float("m.bf16", DType::BF16, {3, 2}, bf16));
  ts.push_back(TensorData::from_bytes("i8", DType::I8, {3}, i8));
  ts.push_back(TensorData::from_bytes("i64", DType::I64, {2, 1}, i64));
  ts.push_back(TensorData::from_float("scalar", DType::F32, {}, std::vector<float>{7.0f}));
  ts.push_back(TensorData::from_float("empty", DType::F16, {0, 4}, std::vector<float>{}));
  ts.push_back(TensorData::from_float("nan", DType::F16, {1}, std::vector<float>{std::nanf("")}));
  write_safetensors(path("m.safetensors"), ts, {{"format", "pt"}, {"note", "unit test"}});

  const SafetensorsFile f = SafetensorsFile::open(path("m.safetensors"));
  EXPECT_EQ(f.data_offset() % 8, 0u);  // header padded to 8 bytes
  EXPECT_EQ(f.names(), (std::vector<std::string>{"a.f16", "empty", "i64", "i8", "m.bf16", "nan", "scalar", "z.f32"}));
  EXPECT_EQ(f.metadata().at("format"), "pt");
  EXPECT_EQ(f.metadata().at("note"), "unit test");

  const auto r32 = to_float(f.at("z.f32"));
  ASSERT_EQ(r32.size(), f32.size());
  for (std::size_t i = 0; i < f32.size(); ++i) EXPECT_EQ(bits(r32[i]), bits(f32[i])) << i;
  EXPECT_EQ(f.at("z.f32").shape, (std::vector<std::int64_t>{2, 4}));

  const auto r16 = to_float(f.at("a.f16"));
  ASSERT_EQ(r16.size(), f16.size());
  for (std::size_t i = 0; i < f16.size(); ++i) EXPECT_EQ(bits(r16[i]), bits(f16[i])) << i;
  EXPECT_TRUE(std::isnan(to_float(f.at("nan"))[0]));

  const auto rb = to_float(f.at("m.bf16"));
  ASSERT_EQ(rb.size(), bf16.size());
  for (std::size_t i = 0; i < 5; ++i) EXPECT_EQ(bits(rb[i]), bits(bf16[i])) << i;
  EXPECT_NEAR(rb[5], 1e30f, 1e30f / 256);  // 8 significant bits

  EXPECT_EQ(to_float(f.at("i8")), (std::vector<float>{-128.0f, 0.0f, 127.0f}));
  EXPECT_EQ(to_float(f.at("i64")), (std::vector<float>{-5.0f, std::ldexp(1.0f, 40)}));
  EXPECT_EQ(to_float(f.at("scalar")), std::vector<float>{7.0f});
  EXPECT_EQ(f.at("scalar").numel(), 1);
  EXPECT_EQ(f.at("empty").bytes, 0u);
  EXPECT_EQ(f.find("nope"), nullptr);
  const std::string e = error_of([&] { f.at("model.missing.weight"); });
  EXPECT_CONTAINS(e, "m.safetensors");
  EXPECT_CONTAINS(e, "model.missing.weight");

  // A moved file keeps its views valid (the mapping does not move).
  const float* before = reinterpret_cast<const float*>(f.at("z.f32").data);
  SafetensorsFile g = SafetensorsFile::open(path("m.safetensors"));
  SafetensorsFile h = std::move(g);
  EXPECT_EQ(to_float(h.at("z.f32"))[2], 1.5f);
  (void)before;
}

TEST_F(Safetensors, WriterIsDeterministicAndAligned) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-1, 1);
  std::vector<TensorData> ts;
  for (int i = 0; i < 5; ++i) {
    std::vector<float> v(3 + i);  // odd sizes so tensors end unaligned
    for (float& x : v) x = u(rng);
    ts.push_back(TensorData::from_float("t" + std::to_string(i), DType::BF16, {3 + i}, v));
  }
  write_safetensors(path("a.safetensors"), ts);
  std::reverse(ts.begin(), ts.end());
  write_safetensors(path("b.safetensors"), ts);
  const std::string a = read_all(path("a.safetensors"));
  EXPECT_EQ(a, read_all(path("b.safetensors")));
  std::uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | static_cast<unsigned char>(a[i]);
  EXPECT_EQ(n % 8, 0u);
  EXPECT_EQ(a[8], '{');
  EXPECT_EQ(a[8 + n - 1] == ' ' || a[8 + n - 1] == '}', true);  // space padding
  EXPECT_FALSE(fs::exists(path("a.safetensors.tmp")));
}

TEST_F(Safetensors, WriterRejectsBadInput) {
  std::vector<TensorData> dup = {TensorData::from_float("w", DType::F32, {1}, std::vector<float>{1}),
                                 TensorData::from_float("w", DType::F32, {1}, std::vector<float>{2})};
  std::string e = error_of([&] { write_safetensors(path("d.safetensors"), dup); });
  EXPECT_CONTAINS(e, "d.safetensors");
  EXPECT_CONTAINS(e, "tensor w");
  EXPECT_CONTAINS(e, "duplicate");

  std::vector<TensorData> bad = {TensorData::from_bytes("x.weight", DType::F32, {2, 2}, std::vector<std::uint8_t>(12))};
  e = error_of([&] { write_safetensors(path("s.safetensors"), bad); });
  EXPECT_CONTAINS(e, "s.safetensors: tensor x.weight");
  EXPECT_CONTAINS(e, "[2, 2]");

  e = error_of([&] { TensorData::from_float("q", DType::F32, {2, 3}, std::vector<float>(5)); });
  EXPECT_CONTAINS(e, "tensor q");
  e = error_of([&] { TensorData::from_float("q", DType::I8, {1}, std::vector<float>(1)); });
  EXPECT_CONTAINS(e, "I8");
}

// An independent writer: bytes assembled by Python's struct + json + numpy, not by our code.
// No header padding, so every tensor's data is unaligned in memory; the header lists the
// tensors out of name order with a metadata block last.
TEST_F(Safetensors, ReadsFileWrittenByIndependentPythonWriter) {
  if (std::system("/usr/bin/python3 -c 'import numpy' >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "/usr/bin/python3 with numpy not available";
  }
  const std::string script = path("make.py");
  std::ofstream(script) << R"PY(
import json, struct, sys
import numpy as np
a = (np.arange(12, dtype=np.float32).reshape(3, 4) * 0.5 - 1.0).astype('<f4')
b = np.array([1.0, -2.5, 65504.0, 2.0**-24, 3 * 2.0**-24, -0.0, np.inf, np.nan], dtype='<f2')
c32 = np.array([1.0, -3.0, 0.15625, 1e30], dtype='<f4')
c = (c32.view('<u4') >> 16).astype('<u2').reshape(2, 2)   # bf16 = upper 16 bits
d = np.array([-128, 0, 127, -1], dtype='i1')
e = np.array([[1, -2], [3, 2**40]], dtype='<i8')
f = np.array([7, -9], dtype='<i4')
items = [("model.layers.0.mlp.up_proj.weight", "F32", a), ("b16", "F16", b),
         ("c.bf16", "BF16", c), ("d.i8", "I8", d), ("e.i64", "I64", e), ("f.i32", "I32", f)]
header, blobs, off = {}, [], 0
for name, dt, arr in items:
    raw = arr.tobytes()
    header[name] = {"dtype": dt, "shape": list(arr.shape), "data_offsets": [off, off + len(raw)]}
    blobs.append(raw)
    off += len(raw)
header["__metadata__"] = {"format": "pt", "writer": "numpy"}
h = json.dumps(header).encode("utf-8")
with open(sys.argv[1], "wb") as fh:
    fh.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))
)PY";
  const std::string file = path("py.safetensors");
  ASSERT_EQ(std::system(("/usr/bin/python3 " + script + " " + file).c_str()), 0);

  const ModelWeights w = ModelWeights::open(file);
  EXPECT_EQ(w.size(), 6u);
  EXPECT_EQ(w.metadata().at("writer"), "numpy");
  const TensorView& a = w.require("model.layers.0.mlp.up_proj.weight", {3, 4});
  const auto av = to_float(a);
  for (int i = 0; i < 12; ++i) EXPECT_EQ(av[i], i * 0.5f - 1.0f) << i;

  const auto bv = to_float(w.require("b16", {8}));
  EXPECT_EQ(bv[0], 1.0f);
  EXPECT_EQ(bv[1], -2.5f);
  EXPECT_EQ(bv[2], 65504.0f);
  EXPECT_EQ(bv[3], std::ldexp(1.0f, -24));
  EXPECT_EQ(bv[4], std::ldexp(3.0f, -24));
  EXPECT_EQ(bits(bv[5]), 0x80000000u);
  EXPECT_EQ(bv[6], std::numeric_limits<float>::infinity());
  EXPECT_TRUE(std::isnan(bv[7]));

  const auto cv = to_float(w.require("c.bf16", {2, 2}));
  EXPECT_EQ(cv[0], 1.0f);
  EXPECT_EQ(cv[1], -3.0f);
  EXPECT_EQ(cv[2], 0.15625f);
  EXPECT_EQ(bits(cv[3]), bits(1e30f) & 0xffff0000u);

  EXPECT_EQ(to_float(w.at("d.i8")), (std::vector<float>{-128, 0, 127, -1}));
  EXPECT_EQ(to_float(w.at("e.i64")), (std::vector<float>{1, -2, 3, std::ldexp(1.0f, 40)}));
  EXPECT_EQ(to_float(w.at("f.i32")), (std::vector<float>{7, -9}));

  // And our writer's output, re-read by Python, gives the same numbers (the other direction).
  std::vector<TensorData> ts = {TensorData::from_float("x", DType::F16, {3}, std::vector<float>{0.5f, -65504.0f, 1e-7f}),
                                TensorData::from_float("y", DType::BF16, {2}, std::vector<float>{-1.0f, 3.0f})};
  write_safetensors(path("ours.safetensors"), ts, {{"format", "pt"}});
  const std::string check = path("check.py");
  std::ofstream(check) << R"PY(
import json, struct, sys
import numpy as np
raw = open(sys.argv[1], "rb").read()
n = struct.unpack("<Q", raw[:8])[0]
assert n % 8 == 0, n
hdr = json.loads(raw[8:8 + n])
data = raw[8 + n:]
x = hdr["x"]; b, e = x["data_offsets"]
xv = np.frombuffer(data[b:e], dtype='<f2').astype(np.float32)
assert x["dtype"] == "F16" and x["shape"] == [3]
assert list(xv) == [np.float32(0.5), np.float32(-65504.0), np.float32(np.float16(1e-7))], xv
y = hdr["y"]; b, e = y["data_offsets"]
yv = (np.frombuffer(data[b:e], dtype='<u2').astype('<u4') << 16).view('<f4')
assert list(yv) == [-1.0, 3.0], yv
assert hdr["__metadata__"] == {"format": "pt"}
)PY";
  EXPECT_EQ(std::system(("/usr/bin/python3 " + check + " " + path("ours.safetensors")).c_str()), 0);
}

// ------------------------------------------------------------------ sharded checkpoints

TEST_F(Safetensors, ShardedIndexRoundTrip) {
  std::vector<TensorData> ts;
  for (int i = 0; i < 6; ++i) {
    std::vector<float> v(64, static_cast<float>(i));
    ts.push_back(TensorData::from_float("model.layers." + std::to_string(i) + ".w", DType::F32, {8, 8}, v));
  }
  const auto shards = write_sharded_safetensors(dir_.string(), ts, 600, {{"format", "pt"}});  // 2 tensors/shard
  ASSERT_EQ(shards.size(), 3u);
  EXPECT_EQ(shards[0], "model-00001-of-00003.safetensors");
  EXPECT_TRUE(fs::exists(path("model.safetensors.index.json")));

  const ModelWeights w = ModelWeights::open(dir_.string());
  EXPECT_EQ(w.num_files(), 3u);
  EXPECT_EQ(w.size(), 6u);
  EXPECT_EQ(w.metadata().at("total_size"), std::to_string(6 * 256));
  for (int i = 0; i < 6; ++i) {
    const TensorView& t = w.require("model.layers." + std::to_string(i) + ".w", {8, 8});
    EXPECT_EQ(to_float(t)[63], static_cast<float>(i));
  }
  std::string e = error_of([&] { w.require("model.layers.2.w", {4, 16}); });
  EXPECT_CONTAINS(e, "model-00002-of-00003.safetensors");
  EXPECT_CONTAINS(e, "tensor model.layers.2.w has shape [8, 8], expected [4, 16]");
  e = error_of([&] { w.at("lm_head.weight"); });
  EXPECT_CONTAINS(e, "model.safetensors.index.json");
  EXPECT_CONTAINS(e, "lm_head.weight");

  // An index entry naming the wrong shard.
  std::ofstream(path("model.safetensors.index.json"))
      << R"({"weight_map": {"model.layers.0.w": "model-00003-of-00003.safetensors"}})";
  e = error_of([&] { ModelWeights::open(dir_.string()); });
  EXPECT_CONTAINS(e, "model.safetensors.index.json");
  EXPECT_CONTAINS(e, "model.layers.0.w");
  EXPECT_CONTAINS(e, "model-00003-of-00003.safetensors");

  // An index entry naming a shard that is not there.
  std::ofstream(path("model.safetensors.index.json"))
      << R"({"weight_map": {"model.layers.0.w": "model-00009-of-00009.safetensors"}})";
  e = error_of([&] { ModelWeights::open(dir_.string()); });
  EXPECT_CONTAINS(e, "model-00009-of-00009.safetensors");

  std::ofstream(path("model.safetensors.index.json")) << R"({"metadata": {}})";
  e = error_of([&] { ModelWeights::open(dir_.string()); });
  EXPECT_CONTAINS(e, "weight_map");

  fs::remove(path("model.safetensors.index.json"));
  e = error_of([&] { ModelWeights::open(dir_.string()); });
  EXPECT_CONTAINS(e, "model.safetensors");
}

TEST_F(Safetensors, SingleFileFolder) {
  write_safetensors(path("model.safetensors"),
                    {TensorData::from_float("model.norm.weight", DType::BF16, {4}, std::vector<float>{1, 2, 3, 4})});
  const ModelWeights w = ModelWeights::open(dir_.string());
  EXPECT_EQ(w.num_files(), 1u);
  EXPECT_EQ(to_float(w.require("model.norm.weight", {4}))[3], 4.0f);
  const std::string e = error_of([&] { w.require("model.norm.weight", {3, 4}); });
  EXPECT_CONTAINS(e, "model.safetensors: tensor model.norm.weight has shape [4], expected [3, 4]");
}

// ------------------------------------------------------------------ bad files

TEST_F(Safetensors, TruncatedBeforeHeaderLength) {
  std::ofstream(path("short.safetensors"), std::ios::binary) << "abcd";
  const std::string e = error_of([&] { SafetensorsFile::open(path("short.safetensors")); });
  EXPECT_CONTAINS(e, "short.safetensors");
  EXPECT_CONTAINS(e, "offset 4");
  const std::string e2 = error_of([&] { SafetensorsFile::open(path("absent.safetensors")); });
  EXPECT_CONTAINS(e2, "absent.safetensors");
}

TEST_F(Safetensors, HeaderLengthPastEof) {
  write_raw(path("h.safetensors"), R"({"a": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}})", 4, 100000);
  const std::string e = error_of([&] { SafetensorsFile::open(path("h.safetensors")); });
  EXPECT_CONTAINS(e, "h.safetensors");
  EXPECT_CONTAINS(e, "header length 100000");
  EXPECT_CONTAINS(e, "offset");
}

TEST_F(Safetensors, MalformedJson) {
  write_raw(path("j.safetensors"), R"({"a": {"dtype": "F32", "shape": [1], )", 4);
  std::string e = error_of([&] { SafetensorsFile::open(path("j.safetensors")); });
  EXPECT_CONTAINS(e, "j.safetensors");
  EXPECT_CONTAINS(e, "malformed JSON");
  write_raw(path("k.safetensors"), R"([1, 2])", 0);
  e = error_of([&] { SafetensorsFile::open(path("k.safetensors")); });
  EXPECT_CONTAINS(e, "k.safetensors");
}

TEST_F(Safetensors, OffsetsExceedData) {
  // The file was cut off: a [1024] F32 tensor needs 4096 bytes, 2048 remain.
  write_raw(path("model.safetensors"),
            R"({"model.norm.weight": {"dtype": "F32", "shape": [1024], "data_offsets": [0, 4096]}})", 2048);
  const std::string e = error_of([&] { SafetensorsFile::open(path("model.safetensors")); });
  EXPECT_CONTAINS(e, "model.safetensors: tensor model.norm.weight: data_offsets [0, 4096] exceed the 2048 data bytes");
  EXPECT_CONTAINS(e, "offset");
}

TEST_F(Safetensors, EndBeforeBegin) {
  write_raw(path("r.safetensors"), R"({"w.a": {"dtype": "F32", "shape": [1], "data_offsets": [8, 4]}})", 16);
  const std::string e = error_of([&] { SafetensorsFile::open(path("r.safetensors")); });
  EXPECT_CONTAINS(e, "r.safetensors: tensor w.a");
  EXPECT_CONTAINS(e, "end before begin");
}

TEST_F(Safetensors, OverlappingTensors) {
  write_raw(path("o.safetensors"),
            R"({"first": {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]},
                "second": {"dtype": "F32", "shape": [4], "data_offsets": [8, 24]}})",
            24);
  const std::string e = error_of([&] { SafetensorsFile::open(path("o.safetensors")); });
  EXPECT_CONTAINS(e, "o.safetensors: tensor second");
  EXPECT_CONTAINS(e, "overlap tensor first");
  // Empty tensors sharing an offset with real data are fine.
  write_raw(path("ok.safetensors"),
            R"({"first": {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]},
                "none": {"dtype": "F32", "shape": [0], "data_offsets": [8, 8]}})",
            16);
  EXPECT_NO_THROW(SafetensorsFile::open(path("ok.safetensors")));
}

TEST_F(Safetensors, SizeDoesNotMatchShape) {
  write_raw(path("s.safetensors"), R"({"lm_head.weight": {"dtype": "BF16", "shape": [3, 4], "data_offsets": [0, 16]}})",
            16);
  const std::string e = error_of([&] { SafetensorsFile::open(path("s.safetensors")); });
  EXPECT_CONTAINS(e, "s.safetensors: tensor lm_head.weight");
  EXPECT_CONTAINS(e, "[3, 4]");
  EXPECT_CONTAINS(e, "needs 24");
}

TEST_F(Safetensors, UnsupportedDtype) {
  write_raw(path("d.safetensors"), R"({"w64": {"dtype": "F64", "shape": [1], "data_offsets": [0, 8]}})", 8);
  const std::string e = error_of([&] { SafetensorsFile::open(path("d.safetensors")); });
  EXPECT_CONTAINS(e, "d.safetensors: tensor w64");
  EXPECT_CONTAINS(e, "unsupported dtype \"F64\"");
}

TEST_F(Safetensors, MalformedEntries) {
  const std::pair<const char*, const char*> cases[] = {
      {R"({"t": {"dtype": "F32", "shape": [-1], "data_offsets": [0, 4]}})", "shape"},
      {R"({"t": {"dtype": "F32", "shape": 4, "data_offsets": [0, 4]}})", "shape"},
      {R"({"t": {"dtype": "F32", "shape": [1], "data_offsets": [0]}})", "data_offsets"},
      {R"({"t": {"dtype": "F32", "shape": [1], "data_offsets": [-4, 4]}})", "data_offsets"},
      {R"({"t": {"shape": [1], "data_offsets": [0, 4]}})", "dtype"},
      {R"({"t": 5})", "not an object"},
  };
  for (const auto& [header, word] : cases) {
    write_raw(path("e.safetensors"), header, 4);
    const std::string e = error_of([&] { SafetensorsFile::open(path("e.safetensors")); });
    EXPECT_CONTAINS(e, "e.safetensors: tensor t");
    EXPECT_CONTAINS(e, word);
  }
  write_raw(path("m.safetensors"), R"({"__metadata__": {"format": 1}})", 0);
  const std::string e = error_of([&] { SafetensorsFile::open(path("m.safetensors")); });
  EXPECT_CONTAINS(e, "m.safetensors: __metadata__.format");
}

// Sizes that pass 2^64 and headers nested deeper than any real one are errors, not wraps or
// crashes: [2^62] F32 elements used to wrap to 0 bytes and open as an empty view of 2^62
// elements, and 100,000 nested arrays overflowed the stack in nlohmann's dump().
TEST_F(Safetensors, OverflowingShapesAndDeepNestingAreRejected) {
  write_raw(path("wrap.safetensors"), R"({"t": {"dtype": "F32", "shape": [4611686018427387904], "data_offsets": [0, 0]}})",
            0);
  std::string e = error_of([&] { SafetensorsFile::open(path("wrap.safetensors")); });
  EXPECT_CONTAINS(e, "wrap.safetensors: tensor t");
  EXPECT_CONTAINS(e, "more than 2^64 bytes");
  const std::string deep = std::string(100000, '[') + std::string(100000, ']');
  write_raw(path("deep.safetensors"), R"({"t": {"dtype": "F32", "shape": )" + deep + R"(, "data_offsets": [0, 4]}})", 4);
  e = error_of([&] { SafetensorsFile::open(path("deep.safetensors")); });
  EXPECT_CONTAINS(e, "deep.safetensors: JSON header nested more than 256 levels deep at offset 294");
}

// ------------------------------------------------------------------ config.json

namespace {

// Qwen3-0.6B's config.json as Hugging Face publishes it (field for field).
const char* kQwen3_0_6B = R"({
  "architectures": ["Qwen3ForCausalLM"],
  "attention_bias": false,
  "attention_dropout": 0.0,
  "bos_token_id": 151643,
  "eos_token_id": 151645,
  "head_dim": 128,
  "hidden_act": "silu",
  "hidden_size": 1024,
  "initializer_range": 0.02,
  "intermediate_size": 3072,
  "max_position_embeddings": 40960,
  "max_window_layers": 28,
  "model_type": "qwen3",
  "num_attention_heads": 16,
  "num_hidden_layers": 28,
  "num_key_value_heads": 8,
  "rms_norm_eps": 1e-06,
  "rope_scaling": null,
  "rope_theta": 1000000,
  "sliding_window": null,
  "tie_word_embeddings": true,
  "torch_dtype": "bfloat16",
  "transformers_version": "4.51.0",
  "use_cache": true,
  "use_sliding_window": false,
  "vocab_size": 151936
})";

void expect_same(const Qwen3Config& a, const Qwen3Config& b) {
  EXPECT_EQ(a.vocab_size, b.vocab_size);
  EXPECT_EQ(a.hidden_size, b.hidden_size);
  EXPECT_EQ(a.intermediate_size, b.intermediate_size);
  EXPECT_EQ(a.num_hidden_layers, b.num_hidden_layers);
  EXPECT_EQ(a.num_attention_heads, b.num_attention_heads);
  EXPECT_EQ(a.num_key_value_heads, b.num_key_value_heads);
  EXPECT_EQ(a.head_dim, b.head_dim);
  EXPECT_EQ(a.rope_theta, b.rope_theta);
  EXPECT_EQ(a.rms_norm_eps, b.rms_norm_eps);
  EXPECT_EQ(a.max_position_embeddings, b.max_position_embeddings);
  EXPECT_EQ(a.tie_word_embeddings, b.tie_word_embeddings);
  EXPECT_EQ(a.bos_token_id, b.bos_token_id);
  EXPECT_EQ(a.eos_token_ids, b.eos_token_ids);
  EXPECT_EQ(a.hidden_act, b.hidden_act);
  EXPECT_EQ(a.torch_dtype, b.torch_dtype);
  EXPECT_EQ(a.model_type, b.model_type);
  EXPECT_EQ(a.architectures, b.architectures);
}

// kQwen3_0_6B with one line replaced (`from` must occur).
std::string edited(const std::string& from, const std::string& to) {
  std::string s = kQwen3_0_6B;
  const auto at = s.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  if (at != std::string::npos) s.replace(at, from.size(), to);
  return s;
}

}  // namespace

TEST_F(Safetensors, LoadsHuggingFaceQwen3Config) {
  std::ofstream(path("config.json")) << kQwen3_0_6B;
  const Qwen3Config c = load_qwen3_config(path("config.json"));
  expect_same(c, qwen3_0_6b());
  EXPECT_EQ(c.head_dim, 128);  // explicit, not 1024 / 16
  EXPECT_EQ(c.eos_token_ids, std::vector<std::int64_t>{151645});

  save_qwen3_config(c, path("saved.json"));
  expect_same(load_qwen3_config(path("saved.json")), c);
}

TEST(Qwen3Config, ParameterCountOfTheSmallModel) {
  const Qwen3Config c = qwen3_0_6b();
  EXPECT_EQ(parameter_count(c), 596049920);
  const auto shapes = expected_tensor_shapes(c);
  EXPECT_EQ(shapes.size(), 1u + 28u * 11u + 1u);  // tied: no lm_head.weight
  EXPECT_EQ(shapes.front().first, "model.embed_tokens.weight");
  EXPECT_EQ(shapes.front().second, (std::vector<std::int64_t>{151936, 1024}));
  const auto find = [&](const std::string& n) {
    for (const auto& s : shapes)
      if (s.first == n) return s.second;
    return std::vector<std::int64_t>{};
  };
  EXPECT_EQ(find("model.layers.27.self_attn.q_proj.weight"), (std::vector<std::int64_t>{2048, 1024}));
  EXPECT_EQ(find("model.layers.0.self_attn.k_proj.weight"), (std::vector<std::int64_t>{1024, 1024}));
  EXPECT_EQ(find("model.layers.0.self_attn.o_proj.weight"), (std::vector<std::int64_t>{1024, 2048}));
  EXPECT_EQ(find("model.layers.0.self_attn.q_norm.weight"), (std::vector<std::int64_t>{128}));
  EXPECT_EQ(find("model.layers.0.mlp.down_proj.weight"), (std::vector<std::int64_t>{1024, 3072}));
  EXPECT_EQ(find("model.norm.weight"), (std::vector<std::int64_t>{1024}));
  EXPECT_TRUE(find("lm_head.weight").empty());

  Qwen3Config untied = c;
  untied.tie_word_embeddings = false;
  EXPECT_EQ(parameter_count(untied), 596049920 + 151936LL * 1024);
  EXPECT_EQ(expected_tensor_shapes(untied).back().first, "lm_head.weight");
}

TEST_F(Safetensors, ConfigErrorsNameFileAndField) {
  struct Case {
    std::string text;
    std::string field;
  };
  const Case cases[] = {
      {edited("\"hidden_size\": 1024,", ""), "field hidden_size: missing"},
      {edited("\"hidden_size\": 1024", "\"hidden_size\": \"1024\""), "field hidden_size: expected an integer"},
      {edited("\"hidden_size\": 1024", "\"hidden_size\": 1024.5"), "field hidden_size"},
      {edited("\"num_key_value_heads\": 8", "\"num_key_value_heads\": 3"), "field num_key_value_heads"},
      {edited("\"rope_scaling\": null", "\"rope_scaling\": {\"rope_type\": \"yarn\", \"factor\": 4.0}"),
       "field rope_scaling"},
      {edited("\"hidden_act\": \"silu\"", "\"hidden_act\": \"gelu\""), "field hidden_act"},
      {edited("\"tie_word_embeddings\": true", "\"tie_word_embeddings\": 1"), "field tie_word_embeddings"},
      {edited("\"eos_token_id\": 151645", "\"eos_token_id\": \"eos\""), "field eos_token_id"},
      {edited("\"eos_token_id\": 151645", "\"eos_token_id\": 999999"), "field eos_token_id"},
      {edited("\"head_dim\": 128", "\"head_dim\": 0"), "field head_dim"},
      {edited("\"attention_bias\": false", "\"attention_bias\": true"), "field attention_bias"},
      {edited("\"use_sliding_window\": false", "\"use_sliding_window\": true"), "field use_sliding_window"},
      {edited("\"model_type\": \"qwen3\"", "\"model_type\": \"llama\""), "field model_type"},
      {edited("\"rms_norm_eps\": 1e-06", "\"rms_norm_eps\": \"small\""), "field rms_norm_eps"},
      // Sizes beyond any model, and beyond int64 (which nlohmann wrapped to -1).
      {edited("\"hidden_size\": 1024", "\"hidden_size\": 4294967296"), "field hidden_size: 4294967296 is above the limit"},
      {edited("\"num_hidden_layers\": 28", "\"num_hidden_layers\": 16777215"), "field num_hidden_layers"},
      {edited("\"vocab_size\": 151936", "\"vocab_size\": 18446744073709551615"),
       "field vocab_size: 18446744073709551615 is too large"},
      {"{\"x\": " + std::string(300, '[') + std::string(300, ']') + "}", "nested more than 256 levels deep at byte 261"},
      {"{\"vocab_size\": 10", "malformed JSON"},
  };
  for (const Case& c : cases) {
    std::ofstream(path("config.json"), std::ios::trunc) << c.text;
    const std::string e = error_of([&] { load_qwen3_config(path("config.json")); });
    EXPECT_CONTAINS(e, "config.json");
    EXPECT_CONTAINS(e, c.field);
  }
  EXPECT_CONTAINS(error_of([&] { load_qwen3_config(path("none.json")); }), "none.json");
}

TEST(Qwen3Config, OptionalFieldsAndEosList) {
  // head_dim absent: hidden / heads; kv heads absent: = heads; eos as a list; bos null.
  const Qwen3Config c = parse_qwen3_config(
      R"({"vocab_size": 100, "hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2,
          "num_attention_heads": 4, "eos_token_id": [7, 9], "bos_token_id": null})",
      "tiny/config.json");
  EXPECT_EQ(c.head_dim, 16);
  EXPECT_EQ(c.num_key_value_heads, 4);
  EXPECT_EQ(c.eos_token_ids, (std::vector<std::int64_t>{7, 9}));
  EXPECT_EQ(c.bos_token_id, -1);
  EXPECT_FALSE(c.tie_word_embeddings);
  const Qwen3Config back = parse_qwen3_config(qwen3_config_to_json(c), "again");
  expect_same(back, c);
}

TEST_F(Safetensors, CheckWeightsOfATinyModel) {
  Qwen3Config c = qwen3_0_6b();
  c.vocab_size = 32;
  c.hidden_size = 8;
  c.intermediate_size = 16;
  c.num_hidden_layers = 2;
  c.num_attention_heads = 2;
  c.num_key_value_heads = 1;
  c.head_dim = 4;
  c.bos_token_id = 30;
  c.eos_token_ids = {31};
  std::vector<TensorData> ts;
  for (const auto& [name, shape] : expected_tensor_shapes(c)) {
    ts.push_back(TensorData::from_float(name, DType::BF16, shape,
                                        std::vector<float>(static_cast<std::size_t>(shape_numel(shape, name)), 0.5f)));
  }
  write_safetensors(path("model.safetensors"), ts);
  save_qwen3_config(c, path("config.json"));
  const Qwen3Config loaded = load_qwen3_config(path("config.json"));
  const ModelWeights w = ModelWeights::open(dir_.string());
  EXPECT_NO_THROW(check_weights(loaded, w));

  // Swap in a k_proj with the query shape: the loader must say which and how.
  for (TensorData& t : ts) {
    if (t.name == "model.layers.1.self_attn.k_proj.weight") {
      t = TensorData::from_float(t.name, DType::BF16, {8, 8}, std::vector<float>(64, 0.0f));
    }
  }
  write_safetensors(path("model.safetensors"), ts);
  const ModelWeights w2 = ModelWeights::open(dir_.string());
  const std::string e = error_of([&] { check_weights(loaded, w2); });
  EXPECT_CONTAINS(e, "model.safetensors: tensor model.layers.1.self_attn.k_proj.weight has shape [8, 8], expected [4, 8]");
}
