// Stage 1 of the BLA paper: pretraining a brain encoder with the 4-class head, on trials
// split by trial before anything else (bla/evaluation.h), seeded and repeatable.
#pragma once

#include <torch/torch.h>

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "bla_drone/bla/evaluation.h"
#include "bla_drone/train/distributed.h"
#include "bla_drone/train/encoders.h"

namespace bla::train {

// Every labelled, non-rejected trial of a subject's T and E sessions.
struct SubjectData {
  int subject = 0;
  std::vector<eval::TrialId> trials;
  torch::Tensor windows;  // (N, 875, 22) float32, row i = trials[i]
  std::map<eval::TrialId, std::int64_t> row;

  // (n, 875, 22) and labels (n) int64 for the listed trials (throws naming a missing trial).
  std::pair<torch::Tensor, torch::Tensor> gather(const std::vector<eval::TrialId>& ids) const;
};

// Reads A0<s>T and A0<s>E (+ true_labels/A0<s>E.mat) from `dir`. Throws bla::eeg::EegError
// naming the file; std::invalid_argument when the windows are not 875 x 22.
SubjectData load_subject(const std::string& dir, int subject);

// Band-passes every window of `data` in place with bla::eeg::BandPass (the filter the runtime
// encoder applies when its config names an input band); low = high = 0 does nothing.
void band_pass_windows(SubjectData& data, double low_hz, double high_hz);

struct EncoderTrainOptions {
  int epochs = 30;
  int batch = 16;
  double lr = 1e-3;
  double weight_decay = 0.01;  // AdamW's default
  std::uint64_t seed = 2025;
  int threads = 2;             // at::set_num_threads
  bool progress = true;        // a progress bar on stderr
  // Data-parallel group (null: this process alone). Each global batch of `batch` windows is
  // shared out over the processes; the figures returned are those of the whole batch.
  DataParallel* parallel = nullptr;
  // Called after every epoch (for logs and checkpoints).
  std::function<void(int epoch, double train_loss, double train_acc, double val_acc)> on_epoch;
};

struct EpochLog {
  int epoch = 0;
  double train_loss = 0, train_accuracy = 0, validation_accuracy = 0, seconds = 0;
};

struct EncoderTrainResult {
  std::vector<EpochLog> epochs;
  int best_epoch = 0;              // by validation accuracy (the last epoch without validation)
  double test_accuracy = 0;        // of the best-epoch weights on the test trials
  std::array<std::array<int, 4>, 4> test_confusion{};  // [true][predicted]
  double windows_per_second = 0;   // training throughput (forward + backward + step)
};

// Trains `model` on split.train, selects the epoch by split.validation, evaluates on
// split.test, and leaves the selected weights in `model` (eval mode). Same seed, same data
// -> same result (torch::manual_seed, a seeded shuffle, deterministic CPU kernels).
EncoderTrainResult train_encoder(BrainEncoder& model, const SubjectData& data,
                                 const eval::TrialSplit& split, const EncoderTrainOptions& options);

// Accuracy and predicted classes of `model` (eval mode, no grad) on the trials.
double encoder_accuracy(BrainEncoder& model, const SubjectData& data,
                        const std::vector<eval::TrialId>& trials,
                        std::vector<int>* predicted = nullptr);

// Every parameter and buffer (BatchNorm statistics) as F32 safetensors, names as
// named_parameters() / named_buffers() give them (num_batches_tracked left out), with the
// architecture in the metadata. For EEG-Inception use export_eeg_inception instead: the
// runtime's folder format.
void save_encoder_safetensors(torch::nn::Module& model, const std::string& path,
                              const std::map<std::string, std::string>& metadata);
// The reverse; throws bla::lm::LmError naming the file and a missing or mis-shaped tensor.
void load_encoder_safetensors(torch::nn::Module& model, const std::string& path);

}  // namespace bla::train
