// EEG-Inception in LibTorch (training) and its export to / import from the runtime's format.
#include "bla_drone/train/eeg_inception.h"

#include <filesystem>
#include <set>

#include "bla_drone/train/fft_conv.h"
#include "bla_drone/train/sync_batch_norm.h"
#include "train_util.h"

namespace bla::train {

namespace fs = std::filesystem;
using bla::encoder::EegInceptionConfig;
using bla::encoder::EncoderError;

InceptionModuleImpl::InceptionModuleImpl(const EegInceptionConfig& c, int in_channels, TemporalConv t)
    : temporal(t) {
  const int F = c.filters;
  bottleneck = register_module("bottleneck", torch::nn::Conv1d(torch::nn::Conv1dOptions(in_channels, F, 1)));
  convs = register_module("convs", torch::nn::ModuleList());
  // padding='same': total k - 1, left floor((k - 1) / 2), as the runtime assumes.
  for (int k : c.kernel_sizes) convs->push_back(torch::nn::Conv1d(torch::nn::Conv1dOptions(F, F, k).padding(torch::kSame)));
  pool = register_module("pool", torch::nn::MaxPool1d(torch::nn::MaxPool1dOptions(c.pool_size).stride(1).padding(c.pool_size / 2)));
  pool_conv = register_module("pool_conv", torch::nn::Conv1d(torch::nn::Conv1dOptions(in_channels, F, 1)));
  bn = register_module("bn", torch::nn::BatchNorm1d(torch::nn::BatchNorm1dOptions(c.module_channels()).eps(c.bn_eps)));
}

namespace {

// A 1x1 convolution on channels-last x (N, T, I) -> (N, T, O): one matrix product over all
// N T samples, with the Conv1d's own (O, I, 1) weight.
torch::Tensor pointwise(torch::nn::Conv1dImpl& conv, const torch::Tensor& x) {
  return torch::linear(x, conv.weight.squeeze(2), conv.bias);
}

// ReLU(BatchNorm) over the channels of channels-last parts (N, T, C_i), concatenated along
// the channels: statistics over all N T samples (of every replica, sync_batch_norm.h), as
// BatchNorm1d computes them on (N, C, T). -> (N, T, sum C_i)
torch::Tensor batch_norm_relu_channels_last(torch::nn::BatchNorm1dImpl& bn, const std::vector<torch::Tensor>& parts) {
  std::vector<torch::Tensor> rows;
  for (const auto& p : parts) rows.push_back(p.reshape({-1, p.size(2)}));  // (N T, C_i)
  const auto& first = parts.front();
  return batch_norm_relu(rows, bn).view({first.size(0), first.size(1), bn.options.num_features()});
}

}  // namespace

torch::Tensor InceptionModuleImpl::forward(const torch::Tensor& x) {
  std::vector<torch::Tensor> parts;
  if (temporal == TemporalConv::Fft) {  // x (B, T, Cin)
    const torch::Tensor b = pointwise(*bottleneck, x);  // (B, T, F)
    std::vector<torch::Tensor> weights, biases;
    for (std::size_t j = 0; j < convs->size(); ++j) {
      auto& conv = convs->at<torch::nn::Conv1dImpl>(j);
      weights.push_back(conv.weight);
      biases.push_back(conv.bias);
    }
    parts.push_back(same_conv_bank_channels_last(b, weights, biases));  // (B, T, 5F)
    const torch::Tensor pooled = sliding_max_channels_last(x, pool->options.kernel_size()->front());
    parts.push_back(pointwise(*pool_conv, pooled));  // (B, T, F)
    return batch_norm_relu_channels_last(*bn, parts);  // (B, T, 6F)
  }
  const torch::Tensor b = bottleneck->forward(x);  // x (B, Cin, T) -> (B, F, T)
  for (std::size_t j = 0; j < convs->size(); ++j) parts.push_back(convs->at<torch::nn::Conv1dImpl>(j).forward(b));
  parts.push_back(pool_conv->forward(pool->forward(x)));  // (B, F, T)
  return torch::relu(bn->forward(torch::cat(parts, 1)));  // (B, 6F, T)
}

InceptionResidualImpl::InceptionResidualImpl(const EegInceptionConfig& c, int in_channels, TemporalConv t)
    : temporal(t) {
  conv = register_module("conv", torch::nn::Conv1d(torch::nn::Conv1dOptions(in_channels, c.module_channels(), 1)));
  bn = register_module("bn", torch::nn::BatchNorm1d(torch::nn::BatchNorm1dOptions(c.module_channels()).eps(c.bn_eps)));
}

torch::Tensor InceptionResidualImpl::forward(const torch::Tensor& x) {
  if (temporal == TemporalConv::Fft) return batch_norm_relu_channels_last(*bn, {pointwise(*conv, x)});
  return torch::relu(bn->forward(conv->forward(x)));
}

PatchHeadImpl::PatchHeadImpl(int patches, int token_dim, int hidden, int classes) {
  fc1 = register_module("fc1", torch::nn::Linear(token_dim, hidden));
  fc2 = register_module("fc2", torch::nn::Linear(patches * hidden, classes));
}

torch::Tensor PatchHeadImpl::forward(const torch::Tensor& tokens) {
  const torch::Tensor h = torch::gelu(fc1->forward(tokens));  // (B, patches, hidden), exact erf GELU
  return fc2->forward(h.flatten(1));                          // (B, classes)
}

EegInceptionImpl::EegInceptionImpl(const EegInceptionConfig& config, TemporalConv temporal)
    : temporal_(temporal), config_(config) {
  config_.validate("EegInception");
  inception = register_module("inception", torch::nn::ModuleList());
  residual = register_module("residual", torch::nn::ModuleList());
  const int M = config_.module_channels();
  for (int i = 0; i < config_.num_modules(); ++i) inception->push_back(InceptionModule(config_, i == 0 ? config_.in_channels : M, temporal));
  for (int r = 0; r < config_.blocks; ++r) residual->push_back(InceptionResidual(config_, r == 0 ? config_.in_channels : M, temporal));
  proj = register_module("proj", torch::nn::Linear(M, config_.token_dim));
  head = register_module("head", PatchHead(config_.patches, config_.token_dim, config_.head_hidden, config_.num_classes));
}

torch::Tensor EegInceptionImpl::encode_patches(const torch::Tensor& patches) {
  // (N, Cin, T); the Fft form runs channels-last.
  if (temporal_ == TemporalConv::Fft) return encode_channels_last(patches.transpose(1, 2).contiguous());
  return encode(patches, 2);
}

torch::Tensor EegInceptionImpl::encode_patches_channels_last(const torch::Tensor& patches) {
  // (N, T, Cin); the Direct form runs on (N, Cin, T).
  if (temporal_ == TemporalConv::Direct) return encode(patches.transpose(1, 2).contiguous(), 2);
  return encode_channels_last(patches.contiguous());
}

torch::Tensor EegInceptionImpl::encode_channels_last(const torch::Tensor& patches) { return encode(patches, 1); }

torch::Tensor EegInceptionImpl::encode(const torch::Tensor& patches, int time_dim) {
  torch::Tensor x = patches;  // (N, Cin, T) or (N, T, Cin), as the modules take it
  for (int r = 0; r < config_.blocks; ++r) {
    torch::Tensor y = x;
    for (int m = 0; m < config_.modules_per_block; ++m) {
      y = inception->at<InceptionModuleImpl>(r * config_.modules_per_block + m).forward(y);  // 6F channels
      // Training only (eval mode and the runtime: identity), as in the original EEG-Inception.
      if (dropout > 0) y = torch::dropout(y, dropout, is_training());
    }
    x = y + residual->at<InceptionResidualImpl>(r).forward(x);
  }
  return proj->forward(x.mean(time_dim));  // (N, token_dim)
}

EegInceptionOutput EegInceptionImpl::forward(const torch::Tensor& windows) {
  TORCH_CHECK(windows.dim() == 3 && windows.size(1) == config_.window_samples() && windows.size(2) == config_.in_channels,
              "EegInception: windows must be (B, ", config_.window_samples(), ", ", config_.in_channels, "), got ",
              windows.sizes());
  const int64_t B = windows.size(0), P = config_.patches, T = config_.patch_samples, C = config_.in_channels;
  // (B, P*T, C) -> (B*P, T, C): each patch on its own, channels last.
  const torch::Tensor patches = windows.reshape({B * P, T, C});
  EegInceptionOutput out;
  out.tokens = encode_patches_channels_last(patches).reshape({B, P, config_.token_dim});
  out.logits = head->forward(out.tokens);
  return out;
}

namespace {

// Parameters and buffers by name (the counters left out).
std::map<std::string, torch::Tensor> named_tensors(EegInception& model) {
  std::map<std::string, torch::Tensor> out;
  for (const auto& p : model->named_parameters(true)) out[p.key()] = p.value();
  for (const auto& b : model->named_buffers(true))
    if (!detail::is_batch_counter(b.key())) out[b.key()] = b.value();
  return out;
}

std::string first_config_difference(const EegInceptionConfig& a, const EegInceptionConfig& b) {
  if (a.in_channels != b.in_channels) return "in_channels";
  if (a.filters != b.filters) return "filters";
  if (a.kernel_sizes != b.kernel_sizes) return "kernel_sizes";
  if (a.pool_size != b.pool_size) return "pool_size";
  if (a.patch_samples != b.patch_samples) return "patch_samples";
  if (a.patches != b.patches) return "patches";
  if (a.token_dim != b.token_dim) return "token_dim";
  if (a.modules_per_block != b.modules_per_block) return "modules_per_block";
  if (a.blocks != b.blocks) return "blocks";
  if (a.head_hidden != b.head_hidden) return "head_hidden";
  if (a.num_classes != b.num_classes) return "num_classes";
  if (a.bn_eps != b.bn_eps) return "bn_eps";
  return "";
}

}  // namespace

bla::encoder::TensorMap eeg_inception_state(EegInception& model) {
  const auto tensors = named_tensors(model);
  const auto specs = bla::encoder::eeg_inception_tensors(model->config());
  bla::encoder::TensorMap out;
  for (const auto& spec : specs) {
    const auto it = tensors.find(spec.name);
    if (it == tensors.end()) throw EncoderError("EegInception: module has no tensor " + spec.name);
    const torch::Tensor t = it->second.detach().to(torch::kCPU, torch::kFloat32).contiguous();
    const std::vector<std::int64_t> shape(t.sizes().begin(), t.sizes().end());
    if (shape != spec.shape)
      throw EncoderError("EegInception: tensor " + spec.name + " has shape " + bla::io::shape_to_string(shape) +
                    ", expected " + bla::io::shape_to_string(spec.shape));
    out[spec.name] = std::vector<float>(t.data_ptr<float>(), t.data_ptr<float>() + t.numel());
  }
  if (out.size() != tensors.size())
    for (const auto& [name, t] : tensors)
      if (!out.count(name)) throw EncoderError("EegInception: tensor " + name + " is not in the shared tensor table");
  return out;
}

void export_eeg_inception(EegInception& model, const std::string& dir, bla::io::DType dtype) {
  bla::encoder::save_eeg_inception(dir, model->config(), eeg_inception_state(model), dtype);
}

void import_eeg_inception(EegInception& model, const std::string& dir) {
  const std::string cfg_path = (fs::path(dir) / "config.json").string();
  const EegInceptionConfig file_cfg = bla::encoder::read_eeg_inception_config(cfg_path);
  const std::string diff = first_config_difference(file_cfg, model->config());
  if (!diff.empty()) throw EncoderError(cfg_path + ": field \"" + diff + "\" differs from the module's config");
  const bla::io::ModelWeights weights = bla::io::ModelWeights::open(dir);
  auto tensors = named_tensors(model);
  torch::NoGradGuard no_grad;
  for (const auto& spec : bla::encoder::eeg_inception_tensors(model->config())) {
    const bla::io::TensorView& view = weights.require(spec.name, spec.shape);
    std::vector<float> values = bla::io::to_float(view);
    const torch::Tensor src = torch::from_blob(values.data(), spec.shape, torch::kFloat32);
    tensors.at(spec.name).copy_(src);
  }
}

void set_eeg_inception_state(EegInception& model, const bla::encoder::TensorMap& tensors, const std::string& where) {
  auto params = named_tensors(model);
  torch::NoGradGuard no_grad;
  for (const auto& spec : bla::encoder::eeg_inception_tensors(model->config())) {
    const auto it = tensors.find(spec.name);
    if (it == tensors.end()) throw EncoderError(where + ": missing tensor " + spec.name);
    if (static_cast<std::int64_t>(it->second.size()) != bla::io::shape_numel(spec.shape, where))
      throw EncoderError(where + ": tensor " + spec.name + " has " + std::to_string(it->second.size()) +
                    " values, expected shape " + bla::io::shape_to_string(spec.shape));
    std::vector<float> values = it->second;
    params.at(spec.name).copy_(torch::from_blob(values.data(), spec.shape, torch::kFloat32));
  }
}

EegInception load_eeg_inception(const std::string& dir) {
  const EegInceptionConfig cfg = bla::encoder::read_eeg_inception_config((fs::path(dir) / "config.json").string());
  EegInception model(cfg);
  import_eeg_inception(model, dir);
  return model;
}

}  // namespace bla::train
