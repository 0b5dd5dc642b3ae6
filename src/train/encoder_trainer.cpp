#include "bla_drone/train/encoder_trainer.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <numeric>
#include <stdexcept>

#include "bla_drone/bla/splitmix.h"
#include "bla_drone/eeg/filters.h"
#include "bla_drone/eeg/dataset.h"
#include "bla_drone/lm/safetensors.h"
#include "train_util.h"

namespace bla::train {

using detail::draw_progress;
using detail::restore;
using detail::snapshot;

namespace {

using Clock = std::chrono::steady_clock;

}  // namespace

std::pair<torch::Tensor, torch::Tensor> SubjectData::gather(const std::vector<eval::TrialId>& ids) const {
  std::vector<std::int64_t> rows, labels;
  for (const auto& t : ids) {
    const auto it = row.find(t);
    if (it == row.end())
      throw std::invalid_argument("trial " + std::to_string(t.index) + " of session " +
                                  std::string(1, t.session) + " is not in subject " +
                                  std::to_string(subject) + "'s data");
    rows.push_back(it->second);
    labels.push_back(trials[static_cast<std::size_t>(it->second)].label);
  }
  const auto index = torch::tensor(rows, torch::kInt64);
  return {windows.index_select(0, index), torch::tensor(labels, torch::kInt64)};
}

SubjectData load_subject(const std::string& dir, int subject) {
  SubjectData data;
  data.subject = subject;
  std::vector<torch::Tensor> windows;
  for (char session : {'T', 'E'}) {
    const auto s = bla::eeg::load_session_windows(dir, subject, session);
    for (std::size_t i = 0; i < s.windows.size(); ++i) {
      const auto& w = s.windows[i];
      if (w.rows() != 875 || w.cols() != 22)
        throw std::invalid_argument(s.path + ": windows are " + std::to_string(w.rows()) + " x " +
                                    std::to_string(w.cols()) + ", the encoders need 875 x 22 (250 Hz, 22 EEG channels)");
      // (875, 22) row-major copy; SampleMatrix is row-major.
      windows.push_back(torch::from_blob(const_cast<float*>(w.data()), {875, 22}, torch::kFloat32).clone());
      const eval::TrialId id{subject, session, s.trial_index[i], s.labels[i]};
      data.row[id] = static_cast<std::int64_t>(data.trials.size());
      data.trials.push_back(id);
    }
  }
  data.windows = torch::stack(windows, 0);  // (N, 875, 22)
  return data;
}

void band_pass_windows(SubjectData& data, double low_hz, double high_hz) {
  if (low_hz <= 0 && high_hz <= 0) return;
  const bla::eeg::BandPass band(low_hz, high_hz, 250.0);
  auto w = data.windows.contiguous();  // (N, 875, 22) float32
  float* p = w.data_ptr<float>();
  const long n = static_cast<long>(w.size(0)), samples = static_cast<long>(w.size(1)),
             channels = static_cast<long>(w.size(2));
  for (long i = 0; i < n; ++i) band.apply_inplace(p + i * samples * channels, samples, channels);
  data.windows = w;
}

double encoder_accuracy(BrainEncoder& model, const SubjectData& data,
                        const std::vector<eval::TrialId>& trials, std::vector<int>* predicted) {
  if (trials.empty()) return 0;
  torch::NoGradGuard no_grad;
  model.eval();
  const auto [x, y] = data.gather(trials);
  std::int64_t correct = 0;
  if (predicted) predicted->clear();
  for (std::int64_t begin = 0; begin < x.size(0); begin += 64) {
    const auto end = std::min<std::int64_t>(begin + 64, x.size(0));
    const auto pred = model.forward(x.slice(0, begin, end)).logits.argmax(1);  // (n)
    correct += pred.eq(y.slice(0, begin, end)).sum().item<std::int64_t>();
    if (predicted)
      for (std::int64_t i = 0; i < pred.size(0); ++i) predicted->push_back(static_cast<int>(pred[i].item<std::int64_t>()));
  }
  return static_cast<double>(correct) / static_cast<double>(x.size(0));
}

EncoderTrainResult train_encoder(BrainEncoder& model, const SubjectData& data,
                                 const eval::TrialSplit& split, const EncoderTrainOptions& options) {
  if (split.train.empty()) throw std::invalid_argument("no training trials");
  if (options.epochs < 1 || options.batch < 1) throw std::invalid_argument("epochs and batch must be >= 1");
  at::set_num_threads(std::max(1, options.threads));
  torch::manual_seed(options.seed);
  const auto [x_train, y_train] = data.gather(split.train);
  if (options.parallel) options.parallel->broadcast_module(model);  // one start for all ranks
  torch::optim::AdamW optimizer(model.parameters(), torch::optim::AdamWOptions(options.lr)
                                                        .weight_decay(options.weight_decay));
  EncoderTrainResult result;
  std::vector<torch::Tensor> best;
  double best_val = -1;
  bla::actions::SplitMix64 shuffle_rng(options.seed);  // epoch shuffles, independent of torch
  double train_seconds = 0;
  std::int64_t trained_windows = 0;
  const auto n = static_cast<std::size_t>(x_train.size(0));
  std::vector<std::int64_t> order(n);
  for (int epoch = 1; epoch <= options.epochs; ++epoch) {
    std::iota(order.begin(), order.end(), 0);
    shuffle_rng.shuffle(order);
    model.train();
    const auto t0 = Clock::now();
    double loss_sum = 0;
    std::int64_t correct = 0;
    for (std::size_t begin = 0; begin < n; begin += static_cast<std::size_t>(options.batch)) {
      const std::size_t end = std::min(n, begin + static_cast<std::size_t>(options.batch));
      // This process's share of the global batch (all of it when alone).
      std::vector<std::int64_t> mine;
      const std::size_t global = end - begin;
      if (options.parallel) {
        for (std::size_t k : options.parallel->shard(global)) mine.push_back(order[begin + k]);
      } else {
        mine.assign(order.begin() + static_cast<std::ptrdiff_t>(begin), order.begin() + static_cast<std::ptrdiff_t>(end));
      }
      optimizer.zero_grad();
      double batch_loss = 0;
      std::int64_t batch_correct = 0;
      if (!mine.empty()) {
        const auto idx = torch::tensor(mine, torch::kInt64);
        const auto xb = x_train.index_select(0, idx);  // (b, 875, 22)
        const auto yb = y_train.index_select(0, idx);  // (b)
        const auto logits = model.forward(xb).logits;  // (b, 4)
        // Sum over this share / global batch size: summed over processes it is the mean
        // loss of the global batch, so the summed gradients equal one process's.
        const auto loss_sum_local = torch::nn::functional::cross_entropy(
            logits, yb, torch::nn::functional::CrossEntropyFuncOptions().reduction(torch::kSum));
        (loss_sum_local / static_cast<double>(global)).backward();
        batch_loss = loss_sum_local.item<double>();
        batch_correct = logits.argmax(1).eq(yb).sum().item<std::int64_t>();
      }
      if (options.parallel) {
        options.parallel->allreduce_gradients(model.parameters());
        batch_loss = options.parallel->allreduce_sum(batch_loss);
        batch_correct = static_cast<std::int64_t>(options.parallel->allreduce_sum(static_cast<double>(batch_correct)));
      }
      optimizer.step();
      loss_sum += batch_loss;
      correct += batch_correct;
      if (options.progress) draw_progress(epoch, options.epochs, end, n, loss_sum / static_cast<double>(end));
    }
    const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    train_seconds += seconds;
    trained_windows += static_cast<std::int64_t>(n);
    EpochLog log;
    log.epoch = epoch;
    log.train_loss = loss_sum / static_cast<double>(n);
    log.train_accuracy = static_cast<double>(correct) / static_cast<double>(n);
    log.validation_accuracy = encoder_accuracy(model, data, split.validation);
    log.seconds = seconds;
    result.epochs.push_back(log);
    if (options.progress) {
      std::fprintf(stderr, "  train acc %.3f  val acc %.3f  %.1f s\n", log.train_accuracy,
                   log.validation_accuracy, seconds);
    }
    if (options.on_epoch) options.on_epoch(epoch, log.train_loss, log.train_accuracy, log.validation_accuracy);
    // Model selection by validation only; ties keep the later (longer-trained) epoch.
    if (split.validation.empty() || log.validation_accuracy >= best_val) {
      best_val = log.validation_accuracy;
      result.best_epoch = epoch;
      best = snapshot(model);
    }
  }
  restore(model, best);
  model.eval();
  std::vector<int> predicted;
  result.test_accuracy = encoder_accuracy(model, data, split.test, &predicted);
  for (std::size_t i = 0; i < split.test.size(); ++i)
    ++result.test_confusion[static_cast<std::size_t>(split.test[i].label)][static_cast<std::size_t>(predicted[i])];
  result.windows_per_second = train_seconds > 0 ? static_cast<double>(trained_windows) / train_seconds : 0;
  return result;
}

void save_encoder_safetensors(torch::nn::Module& model, const std::string& path,
                              const std::map<std::string, std::string>& metadata) {
  std::vector<bla::lm::TensorData> tensors;
  const auto add = [&](const std::string& name, const torch::Tensor& t) {
    const auto c = t.detach().to(torch::kFloat32).contiguous();
    std::vector<std::int64_t> shape(c.sizes().begin(), c.sizes().end());
    tensors.push_back(bla::lm::TensorData::from_float(name, bla::lm::DType::F32, shape,
                                                       c.data_ptr<float>(), static_cast<std::size_t>(c.numel())));
  };
  for (const auto& p : model.named_parameters()) add(p.key(), p.value());
  for (const auto& b : model.named_buffers())
    if (b.key().find("num_batches_tracked") == std::string::npos) add(b.key(), b.value());
  bla::lm::write_safetensors(path, tensors, metadata);
}

void load_encoder_safetensors(torch::nn::Module& model, const std::string& path) {
  const auto file = bla::lm::SafetensorsFile::open(path);
  torch::NoGradGuard no_grad;
  const auto load = [&](const std::string& name, torch::Tensor& dst) {
    const bla::lm::TensorView& view = file.at(name);  // throws naming file and tensor
    const std::vector<std::int64_t> expected(dst.sizes().begin(), dst.sizes().end());
    if (view.shape != expected)
      throw bla::lm::LmError(path + ": tensor " + name + " has shape " + bla::lm::shape_to_string(view.shape) +
                             ", the model needs " + bla::lm::shape_to_string(expected) +
                             " (a checkpoint of another architecture or width?)");
    auto values = bla::lm::to_float(view);
    dst.copy_(torch::from_blob(values.data(), dst.sizes(), torch::kFloat32).to(dst.dtype()));
  };
  for (auto& p : model.named_parameters()) load(p.key(), p.value());
  for (auto& b : model.named_buffers())
    if (b.key().find("num_batches_tracked") == std::string::npos) load(b.key(), b.value());
}

}  // namespace bla::train
