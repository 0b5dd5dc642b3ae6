// EEG-Inception: configuration, config.json, the tensor table, random weights and the folder
// writer. The inference code is in eeg_inception.cpp.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <set>
#include <sstream>

#include "bla_drone/common/files.h"
#include "bla_drone/eeg/alignment.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/filters.h"
#include "bla_drone/encoder/eeg_inception.h"

namespace bla::encoder {

namespace {
constexpr double kInputRateHz = 250.0;  // the encoder's input rate (BCI IV 2a)
}  // namespace

namespace fs = std::filesystem;
using nlohmann::json;

EegInceptionConfig EegInceptionConfig::preset_config(const std::string& name) {
  EegInceptionConfig c;
  c.preset = name;
  if (name == "paper") {
    c.filters = 48;
  } else if (name == "compact") {
    // A quarter of the paper width: 72 module channels, ~1/16 of the mixing work.
    c.filters = 12;
  } else {
    throw EncoderError("unknown EEG-Inception preset \"" + name + "\" (paper, compact)");
  }
  return c;
}

void EegInceptionConfig::validate(const std::string& where) const {
  auto fail = [&](const std::string& field, const std::string& why) {
    throw EncoderError(where + ": " + field + " " + why);
  };
  if (in_channels < 1 || in_channels > 4096) fail("in_channels", "must be in 1..4096");
  if (filters < 1 || filters > 4096) fail("filters", "must be in 1..4096");
  if (kernel_sizes.empty() || kernel_sizes.size() > 16) fail("kernel_sizes", "must list 1..16 lengths");
  if (patch_samples < 1 || patch_samples > 100000) fail("patch_samples", "must be in 1..100000");
  for (int k : kernel_sizes)
    if (k < 1 || k > 4 * patch_samples + 1) fail("kernel_sizes", "hold a length outside 1..4*patch_samples+1");
  if (pool_size < 1 || pool_size % 2 == 0) fail("pool_size", "must be odd and positive");
  if (patches < 1 || patches > 1000) fail("patches", "must be in 1..1000");
  if (token_dim < 1 || token_dim > 65536) fail("token_dim", "must be in 1..65536");
  if (modules_per_block < 1 || modules_per_block > 64) fail("modules_per_block", "must be in 1..64");
  if (blocks < 1 || blocks > 64) fail("blocks", "must be in 1..64");
  if (head_hidden < 1 || head_hidden > 65536) fail("head_hidden", "must be in 1..65536");
  if (num_classes < 2 || num_classes > 1000) fail("num_classes", "must be in 2..1000");
  if (!(bn_eps > 0) || !std::isfinite(bn_eps)) fail("bn_eps", "must be > 0");
  if (input_band_low_hz < 0 || input_band_high_hz < 0 || input_band_low_hz >= kInputRateHz / 2 ||
      input_band_high_hz >= kInputRateHz / 2 || (input_band_low_hz > 0 && input_band_high_hz > 0 && input_band_low_hz >= input_band_high_hz))
    fail("input_band_hz", "must be 0 <= low < high < 125 Hz (0 = that edge off)");
  const auto all_finite = [](const std::vector<double>& v) {
    for (double x : v)
      if (!std::isfinite(x)) return false;
    return true;
  };
  if (!input_scale.empty() && (input_scale.size() != static_cast<std::size_t>(in_channels) || !all_finite(input_scale)))
    fail("input_scale", "must hold in_channels finite numbers");
  if (!alignment_reference.empty() &&
      (alignment_reference.size() != static_cast<std::size_t>(in_channels) * static_cast<std::size_t>(in_channels) ||
       !all_finite(alignment_reference)))
    fail("input_alignment.reference", "must be in_channels x in_channels finite numbers");
  if (!(alignment_shrinkage >= 0 && alignment_shrinkage <= 1)) fail("input_alignment.shrinkage", "must be in [0, 1]");
}

bool operator==(const EegInceptionConfig& a, const EegInceptionConfig& b) {
  return a.in_channels == b.in_channels && a.filters == b.filters && a.kernel_sizes == b.kernel_sizes &&
         a.pool_size == b.pool_size && a.patch_samples == b.patch_samples && a.patches == b.patches &&
         a.token_dim == b.token_dim && a.modules_per_block == b.modules_per_block && a.blocks == b.blocks &&
         a.head_hidden == b.head_hidden && a.num_classes == b.num_classes && a.bn_eps == b.bn_eps &&
         a.input_band_low_hz == b.input_band_low_hz && a.input_band_high_hz == b.input_band_high_hz &&
         a.input_scale == b.input_scale && a.alignment_reference == b.alignment_reference &&
         a.alignment_shrinkage == b.alignment_shrinkage;
}

Eigen::MatrixXd EegInceptionConfig::input_transform(const Eigen::MatrixXd* session_reference) const {
  const Eigen::Index C = in_channels;
  Eigen::VectorXd scale;
  if (!input_scale.empty()) scale = Eigen::Map<const Eigen::VectorXd>(input_scale.data(), C);
  if (session_reference && !has_input_alignment())
    throw EncoderError("EEG-Inception: this encoder was trained without input alignment; a session reference does not apply");
  if (!has_input_alignment())
    return scale.size() ? Eigen::MatrixXd(scale.asDiagonal()) : Eigen::MatrixXd::Identity(C, C);
  if (session_reference && (session_reference->rows() != C || session_reference->cols() != C))
    throw EncoderError("EEG-Inception: session reference is " + std::to_string(session_reference->rows()) + " x " +
                  std::to_string(session_reference->cols()) + ", expected " + std::to_string(C) + " x " + std::to_string(C));
  const Eigen::MatrixXd trained =
      Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(alignment_reference.data(), C, C);
  try {
    return bla::eeg::alignment_transform(session_reference ? *session_reference : trained, alignment_shrinkage, scale);
  } catch (const bla::eeg::EegError& e) {
    throw EncoderError(std::string("EEG-Inception input alignment: ") + e.what());
  }
}

void EegInceptionConfig::filter_window(float* window) const {
  if (!has_input_band()) return;
  // Built per call: a handful of coefficients, negligible beside the network.
  const bla::eeg::BandPass band(input_band_low_hz, input_band_high_hz, kInputRateHz);
  band.apply_inplace(window, window_samples(), in_channels);
}

namespace {

int get_int(const json& j, const char* field, int fallback, const std::string& where) {
  if (!j.contains(field)) return fallback;
  const json& v = j.at(field);
  if (!v.is_number_integer()) throw EncoderError(where + ": field \"" + field + "\" must be an integer");
  const auto x = v.get<std::int64_t>();
  if (x < -(1LL << 30) || x > (1LL << 30)) throw EncoderError(where + ": field \"" + field + "\" out of range");
  return static_cast<int>(x);
}

}  // namespace

EegInceptionConfig parse_eeg_inception_config(const std::string& json_text, const std::string& where) {
  json j;
  try {
    j = json::parse(json_text);
  } catch (const json::exception& e) {
    throw EncoderError(where + ": not valid JSON (" + e.what() + ")");
  }
  if (!j.is_object()) throw EncoderError(where + ": expected a JSON object");
  if (j.contains("model_type") && !(j["model_type"].is_string() && j["model_type"] == "eeg_inception"))
    throw EncoderError(where + ": field \"model_type\" must be \"eeg_inception\"");
  EegInceptionConfig c;
  if (j.contains("preset")) {
    if (!j["preset"].is_string()) throw EncoderError(where + ": field \"preset\" must be a string");
    c.preset = j["preset"].get<std::string>();
  }
  c.in_channels = get_int(j, "in_channels", c.in_channels, where);
  c.filters = get_int(j, "filters", c.filters, where);
  c.pool_size = get_int(j, "pool_size", c.pool_size, where);
  c.patch_samples = get_int(j, "patch_samples", c.patch_samples, where);
  c.patches = get_int(j, "patches", c.patches, where);
  c.token_dim = get_int(j, "token_dim", c.token_dim, where);
  c.modules_per_block = get_int(j, "modules_per_block", c.modules_per_block, where);
  c.blocks = get_int(j, "blocks", c.blocks, where);
  c.head_hidden = get_int(j, "head_hidden", c.head_hidden, where);
  c.num_classes = get_int(j, "num_classes", c.num_classes, where);
  if (j.contains("kernel_sizes")) {
    const json& k = j["kernel_sizes"];
    if (!k.is_array()) throw EncoderError(where + ": field \"kernel_sizes\" must be an array of integers");
    c.kernel_sizes.clear();
    for (const auto& v : k) {
      if (!v.is_number_integer()) throw EncoderError(where + ": field \"kernel_sizes\" must be an array of integers");
      c.kernel_sizes.push_back(static_cast<int>(std::clamp<std::int64_t>(v.get<std::int64_t>(), -1, 1 << 30)));
    }
  }
  if (j.contains("bn_eps")) {
    if (!j["bn_eps"].is_number()) throw EncoderError(where + ": field \"bn_eps\" must be a number");
    c.bn_eps = j["bn_eps"].get<double>();
  }
  const auto numbers = [&](const json& v, std::size_t n, const char* field) {
    if (!v.is_array() || v.size() != n)
      throw EncoderError(where + ": field \"" + field + "\" must hold " + std::to_string(n) + " numbers");
    std::vector<double> out;
    for (const auto& x : v) {
      if (!x.is_number()) throw EncoderError(where + ": field \"" + field + "\" must hold numbers only");
      out.push_back(x.get<double>());
    }
    return out;
  };
  const std::size_t C = static_cast<std::size_t>(std::max(0, c.in_channels));
  if (j.contains("input_scale") && !j["input_scale"].is_null()) c.input_scale = numbers(j["input_scale"], C, "input_scale");
  if (j.contains("input_alignment") && !j["input_alignment"].is_null()) {
    const json& a = j["input_alignment"];
    if (!a.is_object() || !a.contains("reference") || !a.contains("shrinkage") || !a["shrinkage"].is_number())
      throw EncoderError(where + ": field \"input_alignment\" must be {\"shrinkage\": number, \"reference\": [C x C numbers]}");
    c.alignment_shrinkage = a["shrinkage"].get<double>();
    const json& r = a["reference"];
    if (!r.is_array() || r.size() != C) throw EncoderError(where + ": field \"input_alignment.reference\" must have " + std::to_string(C) + " rows");
    for (const auto& row : r) {
      const auto values = numbers(row, C, "input_alignment.reference");
      c.alignment_reference.insert(c.alignment_reference.end(), values.begin(), values.end());
    }
  }
  if (j.contains("input_band_hz") && !j["input_band_hz"].is_null()) {
    const json& b = j["input_band_hz"];
    if (!b.is_array() || b.size() != 2 || !b[0].is_number() || !b[1].is_number())
      throw EncoderError(where + ": field \"input_band_hz\" must be [low, high] in Hz (or null)");
    c.input_band_low_hz = b[0].get<double>();
    c.input_band_high_hz = b[1].get<double>();
  }
  c.validate(where);
  return c;
}

EegInceptionConfig read_eeg_inception_config(const std::string& path) {
  return parse_eeg_inception_config(bla::common::read_file<EncoderError>(path), path);
}

std::string eeg_inception_config_json(const EegInceptionConfig& c) {
  json j;
  j["model_type"] = "eeg_inception";
  j["preset"] = c.preset;
  j["in_channels"] = c.in_channels;
  j["filters"] = c.filters;
  j["kernel_sizes"] = c.kernel_sizes;
  j["pool_size"] = c.pool_size;
  j["patch_samples"] = c.patch_samples;
  j["patches"] = c.patches;
  j["token_dim"] = c.token_dim;
  j["modules_per_block"] = c.modules_per_block;
  j["blocks"] = c.blocks;
  j["head_hidden"] = c.head_hidden;
  j["num_classes"] = c.num_classes;
  j["bn_eps"] = c.bn_eps;
  if (c.has_input_band()) j["input_band_hz"] = {c.input_band_low_hz, c.input_band_high_hz};
  if (!c.input_scale.empty()) j["input_scale"] = c.input_scale;
  if (c.has_input_alignment()) {
    json rows = json::array();
    for (int r = 0; r < c.in_channels; ++r)
      rows.push_back(std::vector<double>(c.alignment_reference.begin() + r * c.in_channels,
                                         c.alignment_reference.begin() + (r + 1) * c.in_channels));
    j["input_alignment"] = {{"shrinkage", c.alignment_shrinkage}, {"reference", rows}};
  }
  if (c.in_channels == bla::eeg::bci2a::kNumEegChannels) {
    std::vector<std::string> names(bla::eeg::bci2a::kEegChannels.begin(), bla::eeg::bci2a::kEegChannels.end());
    j["channels"] = names;
  }
  return j.dump(2) + "\n";
}

std::vector<TensorSpec> eeg_inception_tensors(const EegInceptionConfig& c) {
  std::vector<TensorSpec> out;
  const std::int64_t F = c.filters, M = c.module_channels();
  auto bn = [&](const std::string& prefix) {
    for (const char* p : {"weight", "bias"}) out.push_back({prefix + "." + p, {M}, false});
    for (const char* p : {"running_mean", "running_var"}) out.push_back({prefix + "." + p, {M}, true});
  };
  for (int i = 0; i < c.num_modules(); ++i) {
    const std::int64_t cin = i == 0 ? c.in_channels : M;
    const std::string p = "inception." + std::to_string(i);
    out.push_back({p + ".bottleneck.weight", {F, cin, 1}});
    out.push_back({p + ".bottleneck.bias", {F}});
    for (std::size_t k = 0; k < c.kernel_sizes.size(); ++k) {
      out.push_back({p + ".convs." + std::to_string(k) + ".weight", {F, F, c.kernel_sizes[k]}});
      out.push_back({p + ".convs." + std::to_string(k) + ".bias", {F}});
    }
    out.push_back({p + ".pool_conv.weight", {F, cin, 1}});
    out.push_back({p + ".pool_conv.bias", {F}});
    bn(p + ".bn");
  }
  for (int r = 0; r < c.blocks; ++r) {
    const std::int64_t cin = r == 0 ? c.in_channels : M;
    const std::string p = "residual." + std::to_string(r);
    out.push_back({p + ".conv.weight", {M, cin, 1}});
    out.push_back({p + ".conv.bias", {M}});
    bn(p + ".bn");
  }
  out.push_back({"proj.weight", {c.token_dim, M}});
  out.push_back({"proj.bias", {c.token_dim}});
  out.push_back({"head.fc1.weight", {c.head_hidden, c.token_dim}});
  out.push_back({"head.fc1.bias", {c.head_hidden}});
  out.push_back({"head.fc2.weight", {c.num_classes, static_cast<std::int64_t>(c.patches) * c.head_hidden}});
  out.push_back({"head.fc2.bias", {c.num_classes}});
  return out;
}

TensorMap random_eeg_inception_weights(const EegInceptionConfig& config, std::uint64_t seed) {
  config.validate("random_eeg_inception_weights");
  std::mt19937_64 gen(seed);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  TensorMap out;
  for (const auto& spec : eeg_inception_tensors(config)) {
    std::int64_t n = 1;
    for (auto d : spec.shape) n *= d;
    std::vector<float> v(static_cast<std::size_t>(n));
    const auto ends = [&](const char* s) {
      const std::string suf(s);
      return spec.name.size() >= suf.size() && spec.name.compare(spec.name.size() - suf.size(), suf.size(), suf) == 0;
    };
    const bool is_bn = spec.name.find(".bn.") != std::string::npos;
    if (is_bn && ends(".weight")) {
      for (auto& x : v) x = 1.f + 0.3f * u(gen);
    } else if (is_bn && ends(".running_var")) {
      for (auto& x : v) x = 0.6f + 0.5f * (u(gen) + 1.f);
    } else if (is_bn) {  // bias, running_mean
      for (auto& x : v) x = 0.2f * u(gen);
    } else if (spec.shape.size() >= 2) {
      // PyTorch's default bound 1/sqrt(fan_in) keeps activations from growing module to module.
      std::int64_t fan_in = 1;
      for (std::size_t d = 1; d < spec.shape.size(); ++d) fan_in *= spec.shape[d];
      const float bound = 1.f / std::sqrt(static_cast<float>(fan_in));
      for (auto& x : v) x = bound * u(gen);
    } else {
      for (auto& x : v) x = 0.1f * u(gen);
    }
    out.emplace(spec.name, std::move(v));
  }
  return out;
}

void save_eeg_inception(const std::string& dir, const EegInceptionConfig& config, const TensorMap& tensors,
                        bla::io::DType dtype) {
  config.validate(dir + "/config.json");
  if (dtype != bla::io::DType::F32 && dtype != bla::io::DType::F16 && dtype != bla::io::DType::BF16)
    throw EncoderError(dir + ": EEG-Inception weights are written as F32, F16 or BF16, not " +
                  std::string(bla::io::to_string(dtype)));
  std::vector<bla::io::TensorData> data;
  std::set<std::string> expected;
  for (const auto& spec : eeg_inception_tensors(config)) {
    expected.insert(spec.name);
    const auto it = tensors.find(spec.name);
    if (it == tensors.end()) throw EncoderError(dir + ": missing tensor " + spec.name);
    std::int64_t n = 1;
    for (auto d : spec.shape) n *= d;
    if (static_cast<std::int64_t>(it->second.size()) != n)
      throw EncoderError(dir + ": tensor " + spec.name + " has " + std::to_string(it->second.size()) +
                    " values, expected " + std::to_string(n) + " for shape " + bla::io::shape_to_string(spec.shape));
    data.push_back(bla::io::TensorData::from_float(spec.name, dtype, spec.shape, it->second));
  }
  for (const auto& [name, values] : tensors)
    if (!expected.count(name)) throw EncoderError(dir + ": unexpected tensor " + name + " for this config");
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw EncoderError(dir + ": cannot create folder (" + ec.message() + ")");
  const std::string cfg_path = (fs::path(dir) / "config.json").string();
  bla::common::write_file<EncoderError>(cfg_path, eeg_inception_config_json(config));
  write_safetensors((fs::path(dir) / "model.safetensors").string(), data,
                    {{"format", "pt"}, {"model_type", "eeg_inception"}});
}

void softmax_inplace(float* values, int n) {
  if (n <= 0) return;
  float m = values[0];
  for (int i = 1; i < n; ++i) m = std::max(m, values[i]);
  double sum = 0;
  for (int i = 0; i < n; ++i) {
    values[i] = std::exp(values[i] - m);
    sum += values[i];
  }
  for (int i = 0; i < n; ++i) values[i] = static_cast<float>(values[i] / sum);
}

}  // namespace bla::encoder
