// EEG-Inception as a LibTorch module, for training. Same network, conventions and tensor
// names as the runtime (bla_drone/encoder/eeg_inception.h): named_parameters() plus the
// BatchNorm running statistics are exactly eeg_inception_tensors(config) (torch's
// num_batches_tracked counters are not exported), and export/import use the runtime's
// folder format (config.json + model.safetensors).
#pragma once

#include <torch/torch.h>

#include <string>

#include "bla_drone/encoder/eeg_inception.h"

namespace bla::train {

// How the long temporal operations are computed in training: Fft (the default) runs the
// network channels-last, each module's five 'same' convolutions as one frequency-domain
// product and its 25-wide max-pool as a sliding maximum across the channels (fft_conv.h):
// the same function, several times faster on CPU. Direct uses LibTorch's Conv1d and
// MaxPool1d on (N, C, T) (the reference, kept for tests and benchmarks). The parameters and
// their names are the same either way.
enum class TemporalConv { Fft, Direct };

// One inception module: bottleneck 1x1 -> five 'same' convs, max-pool -> 1x1, concat, BN, ReLU.
// Fft runs channels-last, (B, T, Cin) -> (B, T, 6F): each 1x1 convolution is one matrix
// product and the FFTs run across the contiguous channels. Direct runs as Conv1d does,
// (B, Cin, T) -> (B, 6F, T).
struct InceptionModuleImpl : torch::nn::Module {
  InceptionModuleImpl(const bla::encoder::EegInceptionConfig& config, int in_channels,
                      TemporalConv temporal = TemporalConv::Fft);
  torch::Tensor forward(const torch::Tensor& x);

  TemporalConv temporal = TemporalConv::Fft;

  torch::nn::Conv1d bottleneck{nullptr};
  torch::nn::ModuleList convs;
  torch::nn::MaxPool1d pool{nullptr};
  torch::nn::Conv1d pool_conv{nullptr};
  torch::nn::BatchNorm1d bn{nullptr};
};
TORCH_MODULE(InceptionModule);

// Residual shortcut: ReLU(BN(1x1 conv(x))), in the layout of the modules (see above).
struct InceptionResidualImpl : torch::nn::Module {
  InceptionResidualImpl(const bla::encoder::EegInceptionConfig& config, int in_channels,
                        TemporalConv temporal = TemporalConv::Fft);
  torch::Tensor forward(const torch::Tensor& x);

  TemporalConv temporal = TemporalConv::Fft;

  torch::nn::Conv1d conv{nullptr};
  torch::nn::BatchNorm1d bn{nullptr};
};
TORCH_MODULE(InceptionResidual);

// The pretraining classifier head: per patch GELU(Linear 128 -> 16), flatten, Linear 80 -> 4.
struct PatchHeadImpl : torch::nn::Module {
  PatchHeadImpl(int patches, int token_dim, int hidden, int classes);
  torch::Tensor forward(const torch::Tensor& tokens);  // (B, patches, token_dim) -> logits (B, classes)

  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
};
TORCH_MODULE(PatchHead);

struct EegInceptionOutput {
  torch::Tensor tokens;  // (B, patches, token_dim)
  torch::Tensor logits;  // (B, classes); softmax gives the runtime's probabilities
};

struct EegInceptionImpl : torch::nn::Module {
  explicit EegInceptionImpl(const bla::encoder::EegInceptionConfig& config,
                            TemporalConv temporal = TemporalConv::Fft);

  // windows (B, window_samples, in_channels), samples x channels as the runtime takes them.
  EegInceptionOutput forward(const torch::Tensor& windows);
  // patches (N, in_channels, patch_samples) -> tokens (N, token_dim).
  torch::Tensor encode_patches(const torch::Tensor& patches);
  // The same from patches (N, patch_samples, in_channels), as windows are cut into them.
  torch::Tensor encode_patches_channels_last(const torch::Tensor& patches);

  const bla::encoder::EegInceptionConfig& config() const { return config_; }

  // Dropout after every inception module while training (0: none); not part of the
  // exported model, which is the same function in eval mode.
  double dropout = 0;

  torch::nn::ModuleList inception;
  torch::nn::ModuleList residual;
  torch::nn::Linear proj{nullptr};
  PatchHead head{nullptr};

 private:
  torch::Tensor encode_channels_last(const torch::Tensor& patches);
  torch::Tensor encode(const torch::Tensor& patches, int time_dim);

  TemporalConv temporal_;
  bla::encoder::EegInceptionConfig config_;
};
TORCH_MODULE(EegInception);

// Every exported tensor (parameters and BN running statistics) by its shared name, as float
// CPU tensors; checks the set against eeg_inception_tensors (EncoderError on a mismatch).
bla::encoder::TensorMap eeg_inception_state(EegInception& model);

// Copies name -> values (the shared names; every tensor of the table required, sizes
// checked) into the module's parameters and BN statistics.
void set_eeg_inception_state(EegInception& model, const bla::encoder::TensorMap& tensors,
                             const std::string& where = "tensors");

// DIR/config.json + DIR/model.safetensors, loadable by bla::encoder::EegInceptionEncoder.
void export_eeg_inception(EegInception& model, const std::string& dir,
                          bla::io::DType dtype = bla::io::DType::F32);
// Copies the weights of DIR into `model` (its config must equal DIR's: EncoderError naming the
// file and field otherwise; shapes and missing tensors are reported by name).
void import_eeg_inception(EegInception& model, const std::string& dir);
// A new module built from DIR's config with DIR's weights.
EegInception load_eeg_inception(const std::string& dir);

}  // namespace bla::train
