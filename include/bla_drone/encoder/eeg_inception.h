// EEG-Inception brain encoder: fast CPU inference (no LibTorch) and the definitions shared
// with the LibTorch training module (src/train/eeg_inception.cpp): configuration, tensor
// names and shapes, and the on-disk folder format.
//
// Network, per patch of `patch_samples` (175) samples x `in_channels` (22) EEG channels:
//   inception module(Cin -> 6F):
//     b  = bottleneck 1x1 conv Cin -> F                     (F, T)
//     yk = 'same' conv F -> F of length k, k in kernels    5 x (F, T)
//     q  = 1x1 conv Cin -> F of max-pool(25, stride 1, pad 12, pads are -inf) of the input
//     concat [y25, y51, y75, y125, y175, q] -> (6F, T) -> BatchNorm -> ReLU
//   block r (r = 0, 1): x_out = modules(x_in) + ReLU(BN(1x1 conv(x_in)))   (3 modules each)
//   token = Linear(6F -> 128)(mean over time)                               (128)
// Window (875 x 22) -> 5 patches of 175 consecutive samples -> tokens (5, 128).
// Classifier head (pretraining): per patch GELU(Linear 128 -> 16) (exact erf GELU), flatten
// patch-major 5 x 16 = 80, Linear 80 -> 4, softmax.
//
// Conventions (identical in the LibTorch module):
//   - every Conv1d has a bias (PyTorch's default); the runtime folds BatchNorm (eps from the
//     config, 1e-5) and the conv biases into the convs at load time;
//   - 'same' padding follows PyTorch's padding='same': total k - 1, left floor((k-1)/2),
//     right the rest (all the paper's lengths are odd, so the padding is symmetric);
//   - max-pool padding never wins (PyTorch pads MaxPool1d with -inf);
//   - the concatenation order is the kernel order of the config, then the pool branch.
//
// Folder format (load_eeg_inception / save_eeg_inception): config.json (schema below) and
// model.safetensors with every tensor of eeg_inception_tensors(config), F32, F16 or BF16.
// config.json: {"model_type": "eeg_inception", "preset": "paper", "in_channels": 22,
//   "filters": 48, "kernel_sizes": [25, 51, 75, 125, 175], "pool_size": 25,
//   "patch_samples": 175, "patches": 5, "token_dim": 128, "modules_per_block": 3,
//   "blocks": 2, "head_hidden": 16, "num_classes": 4, "bn_eps": 1e-5,
//   "channels": ["Fz", ...]}   (channels: informative, the BCI IV 2a order)
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "bla_drone/common/error.h"
#include "bla_drone/eeg/alignment.h"
#include "bla_drone/io/safetensors.h"  // ModelWeights, DType

namespace bla::encoder {

// Errors of the encoder: EncoderError, naming the file and the tensor or config field at
// fault (a file the safetensors reader itself rejects raises its EncoderError).
class EncoderError : public bla::Error {
 public:
  using bla::Error::Error;
};

struct EegInceptionConfig {
  std::string preset = "paper";
  int in_channels = 22;
  int filters = 48;                                   // F
  std::vector<int> kernel_sizes{25, 51, 75, 125, 175};
  int pool_size = 25;                                 // odd, stride 1, pad (size - 1) / 2
  int patch_samples = 175;                            // T
  int patches = 5;
  int token_dim = 128;
  int modules_per_block = 3;
  int blocks = 2;
  int head_hidden = 16;
  int num_classes = 4;
  double bn_eps = 1e-5;
  // Band-pass applied to each window before the network (bla::eeg::BandPass at 250 Hz), as
  // "input_band_hz": [low, high] in config.json; 0/0 (absent, the paper's setting): raw
  // microvolts. The runtime applies it in encode(); the trainers apply it to their data
  // (filter_window), so both see the same signal. The LibTorch module itself does not filter.
  double input_band_low_hz = 0, input_band_high_hz = 0;
  bool has_input_band() const { return input_band_low_hz > 0 || input_band_high_hz > 0; }
  // Filters one (window_samples, in_channels) row-major window in place (no-op without a band).
  void filter_window(float* window) const;

  // Spatial preprocessing after the band-pass, fitted by the trainer, every sample x <- A x:
  //   "input_scale": [s_1 .. s_C], per-channel standardisation (1 / std of the training
  //     trials); absent: ones;
  //   "input_alignment": {"shrinkage": a, "reference": C x C}: Euclidean alignment (He & Wu
  //     2019), R the mean spatial covariance of the training session's band-passed windows.
  // A = diag(s) ((1 - a) R + a tr(R)/C I)^(-1/2) (bla::eeg::alignment_transform), or diag(s)
  // without alignment. A new session is re-centred by giving its own (unlabelled) reference
  // in place of R: EegInceptionEncoder::set_session_reference.
  std::vector<double> input_scale;         // empty or in_channels values
  std::vector<double> alignment_reference; // empty or in_channels^2, row-major
  double alignment_shrinkage = 0;
  bool has_input_alignment() const { return !alignment_reference.empty(); }
  bool has_input_transform() const { return !input_scale.empty() || has_input_alignment(); }
  // (C, C) A for the training session's reference, or for `session_reference` when given
  // (needs input_alignment: EncoderError otherwise). Identity when there is no transform.
  Eigen::MatrixXd input_transform(const Eigen::MatrixXd* session_reference = nullptr) const;

  // 6F: channels of a module's output.
  int module_channels() const { return filters * (static_cast<int>(kernel_sizes.size()) + 1); }
  int window_samples() const { return patch_samples * patches; }
  int num_modules() const { return modules_per_block * blocks; }

  // "paper" (F = 48) or "compact" (F = 12); throws EncoderError naming the unknown preset.
  static EegInceptionConfig preset_config(const std::string& name);
  // Throws EncoderError("<where>: <field> ...") for a value outside its range.
  void validate(const std::string& where) const;
};

bool operator==(const EegInceptionConfig& a, const EegInceptionConfig& b);

// config.json <-> config. Parsing checks every field (types, ranges) and names the file and
// field at fault; unknown fields are ignored, missing ones take the paper defaults.
EegInceptionConfig parse_eeg_inception_config(const std::string& json_text, const std::string& where);
EegInceptionConfig read_eeg_inception_config(const std::string& path);
std::string eeg_inception_config_json(const EegInceptionConfig& config);

// One tensor of the model. `buffer` marks BatchNorm running statistics (buffers in torch).
struct TensorSpec {
  std::string name;
  std::vector<std::int64_t> shape;
  bool buffer = false;
};

// The single definition of every tensor name and shape (torch's own names and shapes):
//   inception.{i}.bottleneck.{weight [F, Cin, 1], bias [F]}
//   inception.{i}.convs.{j}.{weight [F, F, k_j], bias [F]}
//   inception.{i}.pool_conv.{weight [F, Cin, 1], bias [F]}
//   inception.{i}.bn.{weight, bias, running_mean, running_var} [6F]
//   residual.{r}.conv.{weight [6F, Cin_r, 1], bias [6F]}, residual.{r}.bn.* [6F]
//   proj.{weight [128, 6F], bias [128]}
//   head.fc1.{weight [16, 128], bias [16]}, head.fc2.{weight [4, 80], bias [4]}
// Module i's input has Cin = in_channels for i == 0 and 6F otherwise; residual r's input is
// the block input (in_channels for r == 0). Torch's num_batches_tracked is not stored.
std::vector<TensorSpec> eeg_inception_tensors(const EegInceptionConfig& config);

// Name -> values (row-major in the listed shape).
using TensorMap = std::map<std::string, std::vector<float>>;

// Seeded random weights of the right shapes (fan-in scaled uniform convs and linears,
// BatchNorm gamma/beta/mean/var drawn around 1/0/0/1), for tests and benchmarks.
TensorMap random_eeg_inception_weights(const EegInceptionConfig& config, std::uint64_t seed);

// Writes DIR/config.json and DIR/model.safetensors (creates DIR). Checks that `tensors`
// holds exactly the tensors of eeg_inception_tensors with their sizes (EncoderError otherwise).
void save_eeg_inception(const std::string& dir, const EegInceptionConfig& config,
                        const TensorMap& tensors, bla::io::DType dtype = bla::io::DType::F32);

using RowMatrix = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

struct EncodeResult {
  RowMatrix tokens;                   // (patches, token_dim)
  Eigen::VectorXf logits;             // (num_classes)
  Eigen::VectorXf probabilities;      // softmax(logits)
  int predicted_class = -1;           // argmax
};

class EegInceptionEncoder {
 public:
  // DIR holds config.json and model.safetensors (or a sharded checkpoint).
  static EegInceptionEncoder load(const std::string& dir, int threads = 1);
  // From already opened weights; shapes are checked against `config`.
  static EegInceptionEncoder from_weights(const EegInceptionConfig& config,
                                          const bla::io::ModelWeights& weights, int threads = 1);
  static EegInceptionEncoder from_tensors(const EegInceptionConfig& config, const TensorMap& tensors,
                                          int threads = 1, const std::string& where = "tensors");

  EegInceptionEncoder(EegInceptionEncoder&&) noexcept;
  EegInceptionEncoder& operator=(EegInceptionEncoder&&) noexcept;
  ~EegInceptionEncoder();

  const EegInceptionConfig& config() const;
  // Threads used by encode (1 = the calling thread only); clamped to >= 1.
  void set_threads(int threads);
  int threads() const;

  // Re-centres the input alignment on a session: `reference` (in_channels, in_channels) is
  // that session's mean spatial covariance of band-passed windows (bla::eeg::
  // session_reference over its trials, no labels needed; online: bla::eeg::RunningAlignment).
  // EncoderError when the encoder has no input_alignment or the size differs.
  void set_session_reference(const Eigen::MatrixXd& reference);

  // window: (window_samples, in_channels) row-major, microvolts as read (875 x 22).
  EncodeResult encode(const float* window) const;
  EncodeResult encode(const RowMatrix& window) const;  // checks the shape (EncoderError)
  // n windows back to back; tokens (n, patches, token_dim) and probabilities
  // (n, num_classes), row-major; either output may be null. logits optional too.
  void encode_batch(const float* windows, std::int64_t n, float* tokens, float* probabilities,
                    float* logits = nullptr) const;

  struct Impl;

 private:
  explicit EegInceptionEncoder(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The mean spatial covariance of a session's windows (raw microvolts, each (window_samples,
// in_channels)) after the config's band-pass: the reference to re-centre an encoder with
// input alignment on that session (set_session_reference). Uses no labels. EncoderError for no
// windows or a wrong shape.
Eigen::MatrixXd session_reference(const EegInceptionConfig& config, const std::vector<RowMatrix>& windows);

// Live re-centring (He & Wu's online form): the running mean spatial covariance of the
// band-passed windows seen so far. Until `min_windows` have been seen the encoder keeps
// the training session's reference (a reference from a window or two is mostly noise).
class OnlineAlignment {
 public:
  explicit OnlineAlignment(const EegInceptionConfig& config, int min_windows = 8);
  // Adds one raw (window_samples, in_channels) window; true when reference() should now be
  // given to the encoder (set_session_reference). EncoderError for a wrong shape.
  bool observe(const RowMatrix& window);
  Eigen::MatrixXd reference() const;
  long count() const { return running_.count(); }

 private:
  EegInceptionConfig config_;
  int min_windows_;
  bla::eeg::RunningAlignment running_;  // of the band-passed windows
};

// Convenience: softmax of `logits` in place (max-subtracted).
void softmax_inplace(float* values, int n);

}  // namespace bla::encoder
