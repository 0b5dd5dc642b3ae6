#include "bla_drone/train/encoders.h"

#include <stdexcept>

namespace bla::train {

namespace {

struct ArchInfo {
  EncoderArch arch;
  const char* name;
  const char* display;
};

const ArchInfo kArchs[] = {
    {EncoderArch::Mlp, "mlp", "MLP"},
    {EncoderArch::Rnn, "rnn", "RNN"},
    {EncoderArch::Lstm, "lstm", "LSTM"},
    {EncoderArch::Gru, "gru", "GRU"},
    {EncoderArch::Cnn, "cnn", "CNN"},
    {EncoderArch::SubCnn, "subcnn", "Sub-CNN"},
    {EncoderArch::Transformer, "transformer", "Transformer"},
    {EncoderArch::SubTransformer, "subtransformer", "Sub-Transformer"},
    {EncoderArch::Inception, "inception", "EEG-Inception"},
};

const ArchInfo& info(EncoderArch arch) {
  for (const ArchInfo& a : kArchs)
    if (a.arch == arch) return a;
  throw std::invalid_argument("unknown encoder architecture");
}

// ---------------------------------------------------------------- building blocks

// Conv1d -> BatchNorm -> ReLU layers with 'same' padding, optional max-pool by 2 after
// all but the last, then the mean over time: (N, C, T) -> (N, channels.back()).
struct ConvStackImpl : torch::nn::Module {
  ConvStackImpl(int in_channels, const std::vector<int>& channels, const std::vector<int>& kernels) {
    int c_in = in_channels;
    for (std::size_t i = 0; i < channels.size(); ++i) {
      auto conv = torch::nn::Conv1d(
          torch::nn::Conv1dOptions(c_in, channels[i], kernels[i]).padding(kernels[i] / 2));
      auto bn = torch::nn::BatchNorm1d(channels[i]);
      convs->push_back(conv);
      norms->push_back(bn);
      c_in = channels[i];
    }
    register_module("convs", convs);
    register_module("norms", norms);
  }
  torch::Tensor forward(torch::Tensor x) {  // (N, C, T)
    const std::size_t n = convs->size();
    for (std::size_t i = 0; i < n; ++i) {
      x = convs[i]->as<torch::nn::Conv1d>()->forward(x);
      x = torch::relu(norms[i]->as<torch::nn::BatchNorm1d>()->forward(x));
      if (i + 1 < n) x = torch::max_pool1d(x, 2);  // (N, C_i, T / 2^(i+1))
    }
    return x.mean(2);  // (N, C_last)
  }
  torch::nn::ModuleList convs, norms;
};
TORCH_MODULE(ConvStack);

// A small Transformer over a patch: each run of `group` consecutive samples becomes one
// token (a linear embedding of group x C values, as ViT-style models embed patches), so
// attention runs over T / group tokens: (N, T, C) -> (N, d). Over all 175 samples the
// attention and its softmax cost about 25 times more and the family trained at ~17 windows/s
// on 2 cores.
struct TimeTransformerImpl : torch::nn::Module {
  TimeTransformerImpl(int channels, int steps, int dim, int heads, int layers, int group)
      : group(group),
        embed(register_module("embed", torch::nn::Linear(channels * group, dim))),
        encoder(register_module(
            "encoder", torch::nn::TransformerEncoder(
                           torch::nn::TransformerEncoderOptions(
                               torch::nn::TransformerEncoderLayerOptions(dim, heads)
                                   .dim_feedforward(2 * dim)
                                   .dropout(0.1),
                               layers)))) {
    if (group < 1 || steps % group != 0)
      throw std::invalid_argument("transformer token group " + std::to_string(group) + " does not divide " +
                                  std::to_string(steps) + " samples");
    position = register_parameter("position", torch::randn({1, steps / group, dim}) * 0.02);
  }
  torch::Tensor forward(const torch::Tensor& x) {  // (N, T, C)
    const auto n = x.size(0), tokens = x.size(1) / group;
    auto h = embed->forward(x.reshape({n, tokens, group * x.size(2)})) + position;  // (N, T / group, d)
    h = encoder->forward(h.transpose(0, 1));  // (T / group, N, d): torch 1.13 is sequence-first
    return h.mean(0);                         // (N, d)
  }
  int group;
  torch::nn::Linear embed;
  torch::nn::TransformerEncoder encoder;
  torch::Tensor position;
};
TORCH_MODULE(TimeTransformer);

// ---------------------------------------------------------------- the families

class MlpEncoder : public BrainEncoder {
 public:
  MlpEncoder(const EncoderOptions& o) : BrainEncoder(EncoderArch::Mlp, o.shape) {
    const int in = o.shape.patch_samples() * o.shape.channels;
    fc1 = register_module("fc1", torch::nn::Linear(in, o.hidden));
    fc2 = register_module("fc2", torch::nn::Linear(o.hidden, o.shape.token_dim));
    make_head();
  }
  torch::Tensor encode_patches(const torch::Tensor& p) override {  // (N, T, C)
    return fc2->forward(torch::gelu(fc1->forward(p.flatten(1))));  // (N, token_dim)
  }
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
};

// RNN, LSTM or GRU over the time steps; the last hidden state is projected to a token.
template <class Rnn, class RnnOptions>
class RecurrentEncoder : public BrainEncoder {
 public:
  RecurrentEncoder(EncoderArch arch, const EncoderOptions& o) : BrainEncoder(arch, o.shape) {
    rnn = register_module("rnn", Rnn(RnnOptions(o.shape.channels, o.hidden).batch_first(true)));
    proj = register_module("proj", torch::nn::Linear(o.hidden, o.shape.token_dim));
    make_head();
  }
  torch::Tensor encode_patches(const torch::Tensor& p) override {  // (N, T, C)
    auto out = std::get<0>(rnn->forward(p));                       // (N, T, hidden)
    return proj->forward(out.select(1, out.size(1) - 1));          // (N, token_dim)
  }
  Rnn rnn{nullptr};
  torch::nn::Linear proj{nullptr};
};

class CnnEncoder : public BrainEncoder {
 public:
  CnnEncoder(const EncoderOptions& o) : BrainEncoder(EncoderArch::Cnn, o.shape) {
    const int c = o.cnn_channels;
    stack = register_module("stack", ConvStack(o.shape.channels, std::vector<int>{c, 2 * c, 2 * c},
                                               std::vector<int>{7, 5, 3}));
    proj = register_module("proj", torch::nn::Linear(2 * c, o.shape.token_dim));
    make_head();
  }
  torch::Tensor encode_patches(const torch::Tensor& p) override {
    return proj->forward(stack->forward(p.transpose(1, 2)));  // (N, C, T) -> (N, token_dim)
  }
  ConvStack stack{nullptr};
  torch::nn::Linear proj{nullptr};
};

// Two feature extractors; the second is subtracted through a learned per-feature weight
// (initialised to 1): token = proj(a - w * b).
class SubCnnEncoder : public BrainEncoder {
 public:
  SubCnnEncoder(const EncoderOptions& o) : BrainEncoder(EncoderArch::SubCnn, o.shape) {
    const int c = o.cnn_channels;
    branch_a = register_module("branch_a", ConvStack(o.shape.channels, std::vector<int>{c, 2 * c, 2 * c},
                                                     std::vector<int>{7, 5, 3}));
    branch_b = register_module("branch_b", ConvStack(o.shape.channels, std::vector<int>{c, 2 * c, 2 * c},
                                                     std::vector<int>{25, 11, 5}));
    subtract = register_parameter("subtract", torch::ones({2 * c}));
    proj = register_module("proj", torch::nn::Linear(2 * c, o.shape.token_dim));
    make_head();
  }
  torch::Tensor encode_patches(const torch::Tensor& p) override {
    const auto x = p.transpose(1, 2);  // (N, C, T)
    return proj->forward(branch_a->forward(x) - subtract * branch_b->forward(x));
  }
  ConvStack branch_a{nullptr}, branch_b{nullptr};
  torch::Tensor subtract;
  torch::nn::Linear proj{nullptr};
};

class TransformerEncoderFamily : public BrainEncoder {
 public:
  TransformerEncoderFamily(const EncoderOptions& o) : BrainEncoder(EncoderArch::Transformer, o.shape) {
    net = register_module("net", TimeTransformer(o.shape.channels, o.shape.patch_samples(),
                                                 o.transformer_dim, o.transformer_heads,
                                                 o.transformer_layers, o.transformer_token_samples));
    proj = register_module("proj", torch::nn::Linear(o.transformer_dim, o.shape.token_dim));
    make_head();
  }
  torch::Tensor encode_patches(const torch::Tensor& p) override { return proj->forward(net->forward(p)); }
  TimeTransformer net{nullptr};
  torch::nn::Linear proj{nullptr};
};

class SubTransformerEncoder : public BrainEncoder {
 public:
  SubTransformerEncoder(const EncoderOptions& o) : BrainEncoder(EncoderArch::SubTransformer, o.shape) {
    const auto branch = [&] {
      return TimeTransformer(o.shape.channels, o.shape.patch_samples(), o.transformer_dim,
                             o.transformer_heads, o.transformer_layers, o.transformer_token_samples);
    };
    branch_a = register_module("branch_a", branch());
    branch_b = register_module("branch_b", branch());
    subtract = register_parameter("subtract", torch::ones({o.transformer_dim}));
    proj = register_module("proj", torch::nn::Linear(o.transformer_dim, o.shape.token_dim));
    make_head();
  }
  torch::Tensor encode_patches(const torch::Tensor& p) override {
    return proj->forward(branch_a->forward(p) - subtract * branch_b->forward(p));
  }
  TimeTransformer branch_a{nullptr}, branch_b{nullptr};
  torch::Tensor subtract;
  torch::nn::Linear proj{nullptr};
};

// EEG-Inception keeps its own head so that its export holds the whole runtime model.
class InceptionEncoder : public BrainEncoder {
 public:
  InceptionEncoder(const EncoderOptions& o) : BrainEncoder(EncoderArch::Inception, o.shape) {
    auto config = bla::encoder::EegInceptionConfig::preset_config(o.inception_preset);
    config.input_band_low_hz = o.input_band_low_hz;
    config.input_band_high_hz = o.input_band_high_hz;
    config.input_scale = o.input_scale;
    config.alignment_reference = o.alignment_reference;
    config.alignment_shrinkage = o.alignment_shrinkage;
    config.validate("EEG-Inception options");
    if (config.in_channels != o.shape.channels || config.patch_samples != o.shape.patch_samples() ||
        config.patches != o.shape.patches || config.token_dim != o.shape.token_dim)
      throw std::invalid_argument("EEG-Inception preset '" + o.inception_preset +
                                  "' does not match the encoder shape");
    net = register_module("net", EegInception(config, o.inception_temporal));
    net->dropout = o.inception_dropout;
  }
  torch::Tensor encode_patches(const torch::Tensor& p) override {
    return net->encode_patches_channels_last(p);  // (N, T, C) -> (N, token_dim)
  }
  torch::Tensor head_logits(const torch::Tensor& tokens) override { return net->head->forward(tokens); }
  EegInception net{nullptr};
};

}  // namespace

const std::vector<EncoderArch>& all_encoder_archs() {
  static const std::vector<EncoderArch> all = [] {
    std::vector<EncoderArch> v;
    for (const ArchInfo& a : kArchs) v.push_back(a.arch);
    return v;
  }();
  return all;
}

const char* to_string(EncoderArch arch) { return info(arch).name; }
const char* display_name(EncoderArch arch) { return info(arch).display; }

EncoderArch encoder_arch_from_string(const std::string& name) {
  std::string names;
  for (const ArchInfo& a : kArchs) {
    if (name == a.name) return a.arch;
    names += (names.empty() ? "" : ", ") + std::string(a.name);
  }
  throw std::invalid_argument("unknown encoder architecture '" + name + "' (" + names + ")");
}

BrainEncoder::BrainEncoder(EncoderArch arch, const EncoderShape& shape) : arch_(arch), shape_(shape) {
  if (shape.window_samples % shape.patches != 0)
    throw std::invalid_argument("window of " + std::to_string(shape.window_samples) +
                                " samples does not split into " + std::to_string(shape.patches) + " patches");
}

void BrainEncoder::make_head() {
  head_ = register_module("head", PatchHead(shape_.patches, shape_.token_dim, shape_.head_hidden,
                                             shape_.classes));
}

torch::Tensor BrainEncoder::head_logits(const torch::Tensor& tokens) { return head_->forward(tokens); }

EncoderOutput BrainEncoder::forward(const torch::Tensor& windows) {
  TORCH_CHECK(windows.dim() == 3 && windows.size(1) == shape_.window_samples &&
                  windows.size(2) == shape_.channels,
              "encoder input must be (batch, ", shape_.window_samples, ", ", shape_.channels,
              "), got ", windows.sizes());
  const auto b = windows.size(0);
  // (B, 875, 22) -> (B * 5, 175, 22): consecutive samples form a patch.
  const auto patches = windows.reshape({b * shape_.patches, shape_.patch_samples(), shape_.channels});
  const auto tokens = encode_patches(patches).reshape({b, shape_.patches, shape_.token_dim});
  return {tokens, head_logits(tokens)};
}

namespace {

std::shared_ptr<BrainEncoder> build_encoder(EncoderArch arch, const EncoderOptions& o) {
  switch (arch) {
    case EncoderArch::Mlp: return std::make_shared<MlpEncoder>(o);
    case EncoderArch::Rnn:
      return std::make_shared<RecurrentEncoder<torch::nn::RNN, torch::nn::RNNOptions>>(arch, o);
    case EncoderArch::Lstm:
      return std::make_shared<RecurrentEncoder<torch::nn::LSTM, torch::nn::LSTMOptions>>(arch, o);
    case EncoderArch::Gru:
      return std::make_shared<RecurrentEncoder<torch::nn::GRU, torch::nn::GRUOptions>>(arch, o);
    case EncoderArch::Cnn: return std::make_shared<CnnEncoder>(o);
    case EncoderArch::SubCnn: return std::make_shared<SubCnnEncoder>(o);
    case EncoderArch::Transformer: return std::make_shared<TransformerEncoderFamily>(o);
    case EncoderArch::SubTransformer: return std::make_shared<SubTransformerEncoder>(o);
    case EncoderArch::Inception: return std::make_shared<InceptionEncoder>(o);
  }
  throw std::invalid_argument("unknown encoder architecture");
}

}  // namespace

std::shared_ptr<BrainEncoder> make_encoder(EncoderArch arch, const EncoderOptions& o) {
  auto encoder = build_encoder(arch, o);
  encoder->options_ = o;
  return encoder;
}

EegInception* inception_network(BrainEncoder& encoder) {
  auto* inception = dynamic_cast<InceptionEncoder*>(&encoder);
  return inception ? &inception->net : nullptr;
}

}  // namespace bla::train
