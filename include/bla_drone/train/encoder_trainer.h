// Stage 1 of the BLA paper: pretraining a brain encoder with the 4-class head, on trials
// split by trial before anything else (bla/evaluation.h), seeded and repeatable.
#pragma once

#include <torch/torch.h>

#include <Eigen/Core>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "bla_drone/eeg/dataset.h"
#include "bla_drone/eeg/filters.h"
#include "bla_drone/eval/evaluation.h"
#include "bla_drone/train/distributed.h"
#include "bla_drone/train/encoders.h"

namespace bla::train {

// Every labelled, non-rejected trial of a subject's T and E sessions.
struct SubjectData {
  int subject = 0;
  std::vector<eval::TrialId> trials;
  torch::Tensor windows;  // (N, 875, 22) float32, row i = trials[i]: the model's input
  std::map<eval::TrialId, std::int64_t> row;
  // Training crops (load_subject with context): the windows widened by `context` samples on
  // each side, (N, 875 + 2 context, 22), unfiltered but spatially transformed as `windows`
  // (training_crop band-passes each crop as the runtime filters a window); and what
  // prepare_inputs did (band, per-session spatial transform).
  int context = 0;
  torch::Tensor widened;
  double band_low_hz = 0, band_high_hz = 0;
  bla::eeg::BandPass band;  // that band (identity for none), built once for the crops
  std::map<char, Eigen::MatrixXd> session_transform;  // (22, 22) per session; absent: identity
  // Their parts, for the export: each session's reference R (alignment only), the shrinkage,
  // and the per-channel scale (standardisation only; empty otherwise).
  std::map<char, Eigen::MatrixXd> session_reference;
  double align_shrinkage = 0;
  Eigen::VectorXd input_scale;

  // (n, 875, 22) and labels (n) int64 for the listed trials (throws naming a missing trial).
  std::pair<torch::Tensor, torch::Tensor> gather(const std::vector<eval::TrialId>& ids) const;
};

// Reads A0<s>T and A0<s>E (+ true_labels/A0<s>E.mat) from `dir`. Throws bla::eeg::EegError
// naming the file; std::invalid_argument when the windows are not 875 x 22.
// context_samples > 0 also keeps the widened raw windows for training crops.
SubjectData load_subject(const std::string& dir, int subject, int context_samples = 0);
// The same from explicit files or a folder (eeg::SessionFiles): the sessions it names (T, and
// E unless train_file is given without test_file).
SubjectData load_subject(const bla::eeg::SessionFiles& files, int subject, int context_samples = 0);

// The input half of the training recipe, everything fitted without session E's labels.
struct InputOptions {
  double band_low_hz = 0, band_high_hz = 0;  // bla::eeg::BandPass; 0/0 none
  // Euclidean alignment of each session on its own trials' band-passed windows, labels
  // unused (for E: unsupervised, on its unlabelled trials).
  bool align = false;
  double align_shrinkage = 0.1;  // reference <- (1 - a) R + a tr(R)/C I before R^(-1/2)
  // Per-channel scale 1 / std of the training trials (after alignment), the same for every
  // session.
  bool standardize = false;
};

// Applies the options to data.windows in place: band-pass, then X <- X A_s^T with
// A_s = D R_s^(-1/2) (alignment and/or standardisation) per session; records them in `data`
// for the crops. The standardisation is fitted on split.train only.
void prepare_inputs(SubjectData& data, const eval::TrialSplit& split, const InputOptions& options);

// The trials of several prepared subjects as one data set (multi-subject pretraining);
// TrialIds carry the subject, so the rows stay distinct.
SubjectData pool_subjects(const std::vector<SubjectData>& subjects);

// What prepare_inputs did, in the EncoderOptions an EEG-Inception records in its config
// (band, per-channel scale, the training session T's alignment reference and shrinkage).
void record_inputs(const SubjectData& data, EncoderOptions& options);

// The reverse, for a trained encoder's config: prepares data.windows as the runtime
// encoder sees them (band-pass, then the config's spatial transform; with input alignment
// each session re-centred on its own unlabelled windows, as train-encoder evaluated it).
void apply_encoder_inputs(SubjectData& data, const bla::encoder::EegInceptionConfig& config);

// One training crop: trial row `row`, shifted by `shift` in [-context, context] samples from
// the standard window, processed as prepare_inputs processed data.windows: (875, 22).
torch::Tensor training_crop(const SubjectData& data, std::int64_t row, int shift);

// Band-passes every window of `data` in place with bla::eeg::BandPass (the filter the runtime
// encoder applies when its config names an input band) and records the band in `data`
// (band_low_hz/high_hz, band: what training crops are filtered with); low = high = 0 leaves
// the windows as they are.
void band_pass_windows(SubjectData& data, double low_hz, double high_hz);

struct EncoderTrainOptions {
  int epochs = 30;
  int batch = 16;
  double lr = 1e-3;
  double weight_decay = 0.01;  // AdamW's default
  double label_smoothing = 0;  // cross-entropy towards the uniform distribution
  bool cosine = false;         // learning rate decays from lr to 0 over the epochs (half cosine)
  // Training crops: each epoch every training trial is seen at a random shift of up to this
  // many samples each way (needs data.context >= crop); 0 = the standard windows.
  int crop = 0;
  std::uint64_t seed = 2025;
  // > 0: each epoch trains on only this many windows of its shuffle (smoke runs); 0: all.
  int max_windows_per_epoch = 0;
  int threads = 2;             // cores to use
  // In-process data parallelism (EncoderReplicas): this many replicas, each on its share of
  // every batch with threads / replicas LibTorch threads; 0: default_replicas (one per
  // thread, but one for dropout and torch's BatchNorm). EEG-Inception's BatchNorm layers use
  // the whole batch's statistics (sync_batch_norm.h), the CNN families' each replica's.
  int replicas = 0;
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

// Copies every parameter and buffer of `from` into `to` (same family and sizes;
// std::invalid_argument naming the first tensor that differs).
void copy_encoder_state(BrainEncoder& from, BrainEncoder& to);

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
