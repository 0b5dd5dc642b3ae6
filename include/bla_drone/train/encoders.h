// The nine brain-encoder families of the BLA paper behind one interface, for training:
// windows (batch, 875, 22) -> brain tokens (batch, 5, 128), each of the five 175-sample
// patches encoded on its own by the same patch encoder, plus the common pretraining head
// (per patch Linear 128 -> 16 + GELU, flatten 80, Linear 80 -> 4).
#pragma once

#include <torch/torch.h>

#include <memory>
#include <string>
#include <vector>

#include "bla_drone/train/eeg_inception.h"

namespace bla::train {

enum class EncoderArch { Mlp, Rnn, Lstm, Gru, Cnn, SubCnn, Transformer, SubTransformer, Inception };

const std::vector<EncoderArch>& all_encoder_archs();  // in the order above
// "mlp", "rnn", "lstm", "gru", "cnn", "subcnn", "transformer", "subtransformer", "inception"
const char* to_string(EncoderArch arch);
// Throws std::invalid_argument listing the names.
EncoderArch encoder_arch_from_string(const std::string& name);
// The paper's name for figures: "MLP", "RNN", ..., "Sub-CNN", "EEG-Inception".
const char* display_name(EncoderArch arch);

// Shape of every family's input and output.
struct EncoderShape {
  int window_samples = 875;
  int channels = 22;
  int patches = 5;
  int token_dim = 128;
  int head_hidden = 16;
  int classes = 4;
  int patch_samples() const { return window_samples / patches; }
};

struct EncoderOutput {
  torch::Tensor tokens;  // (B, patches, token_dim)
  torch::Tensor logits;  // (B, classes)
};

// Options of the families (sizes kept CPU-friendly; the paper gives no widths except
// EEG-Inception's 48 filters).
struct EncoderOptions {
  EncoderShape shape;
  std::string inception_preset = "paper";  // "paper" (F = 48) or "compact"
  // The input band-pass recorded in the EEG-Inception config (0/0: raw microvolts, as the
  // paper); the trainer filters the data with it (band_pass_windows).
  double input_band_low_hz = 0, input_band_high_hz = 0;
  // EEG-Inception's long temporal convolutions: FFT products (default) or direct Conv1d.
  TemporalConv inception_temporal = TemporalConv::Fft;
  double inception_dropout = 0;  // after every inception module, training only
  // The spatial input preprocessing the data was prepared with, recorded in the
  // EEG-Inception config (see EegInceptionConfig::input_scale / alignment_reference).
  std::vector<double> input_scale, alignment_reference;
  double alignment_shrinkage = 0;
  int hidden = 128;                        // RNN state, MLP hidden
  int cnn_channels = 32;
  int transformer_dim = 64;
  int transformer_heads = 4;
  int transformer_layers = 2;
  int transformer_token_samples = 5;  // samples per transformer token (175 / 5 = 35 tokens a patch)
};

// Base of all families. Subclasses implement encode_patches; forward cuts the windows into
// patches, encodes them and applies the head.
class BrainEncoder : public torch::nn::Module {
 public:
  BrainEncoder(EncoderArch arch, const EncoderShape& shape);
  ~BrainEncoder() override = default;

  // windows (B, window_samples, channels) in microvolts.
  EncoderOutput forward(const torch::Tensor& windows);
  // patches (N, patch_samples, channels) -> (N, token_dim)
  virtual torch::Tensor encode_patches(const torch::Tensor& patches) = 0;
  // tokens (B, patches, token_dim) -> logits (B, classes)
  virtual torch::Tensor head_logits(const torch::Tensor& tokens);

  EncoderArch arch() const { return arch_; }
  const EncoderShape& shape() const { return shape_; }
  // What make_encoder built it from (a twin: make_encoder(arch(), options())).
  const EncoderOptions& options() const { return options_; }

 protected:
  void make_head();  // registers the common head as "head" (families other than Inception)

  EncoderArch arch_;
  EncoderShape shape_;
  EncoderOptions options_;
  PatchHead head_{nullptr};

  friend std::shared_ptr<BrainEncoder> make_encoder(EncoderArch arch, const EncoderOptions& options);
};

// A new, randomly initialised encoder of the family (torch's default initialisation under
// the current torch::manual_seed).
std::shared_ptr<BrainEncoder> make_encoder(EncoderArch arch, const EncoderOptions& options = {});

// The EEG-Inception network inside an encoder of that family (for the runtime export);
// nullptr for other families.
EegInception* inception_network(BrainEncoder& encoder);

}  // namespace bla::train
