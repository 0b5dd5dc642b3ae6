#include "bla_drone/train/encoder_trainer.h"
#include "bla_drone/train/replicas.h"
#include "bla_drone/train/threads.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <cstdio>
#include <iostream>
#include <numeric>
#include <stdexcept>

#include "bla_drone/common/random.h"
#include "bla_drone/eeg/alignment.h"
#include "bla_drone/eeg/dataset.h"
#include "bla_drone/eeg/filters.h"
#include "bla_drone/io/safetensors.h"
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

SubjectData load_subject(const std::string& dir, int subject, int context_samples) {
  bla::eeg::SessionFiles files;
  files.dir = dir;
  return load_subject(files, subject, context_samples);
}

SubjectData load_subject(const bla::eeg::SessionFiles& files, int subject, int context_samples) {
  SubjectData data;
  data.subject = subject;
  data.context = std::max(0, context_samples);
  const long widened = 875 + 2L * data.context;
  std::vector<torch::Tensor> windows, widened_windows;
  for (char session : {'T', 'E'}) {
    if (files.path(subject, session).empty()) continue;  // a training file without a test file
    const auto s = bla::eeg::load_session_windows(files, subject, session, data.context / 250.0);
    for (std::size_t i = 0; i < s.windows.size(); ++i) {
      const auto& w = s.windows[i];
      if (w.rows() != widened || w.cols() != 22)
        throw std::invalid_argument(s.path + ": windows are " + std::to_string(w.rows() - 2 * data.context) + " x " +
                                    std::to_string(w.cols()) + ", the encoders need 875 x 22 (250 Hz, 22 EEG channels)");
      // (875 + 2 context, 22) row-major copy; SampleMatrix is row-major.
      const auto t = torch::from_blob(const_cast<float*>(w.data()), {widened, 22}, torch::kFloat32).clone();
      windows.push_back(t.narrow(0, data.context, 875).clone());
      if (data.context > 0) widened_windows.push_back(t);
      const eval::TrialId id{subject, session, s.trial_index[i], s.labels[i]};
      data.row[id] = static_cast<std::int64_t>(data.trials.size());
      data.trials.push_back(id);
    }
  }
  data.windows = torch::stack(windows, 0);  // (N, 875, 22)
  if (data.context > 0) data.widened = torch::stack(widened_windows, 0);  // (N, 875 + 2 context, 22)
  return data;
}

namespace {

bla::eeg::SampleMatrix to_matrix(const torch::Tensor& window) {  // (S, 22) float32
  const auto c = window.contiguous();
  bla::eeg::SampleMatrix m(c.size(0), c.size(1));
  std::memcpy(m.data(), c.data_ptr<float>(), sizeof(float) * static_cast<std::size_t>(c.numel()));
  return m;
}

torch::Tensor to_tensor(const bla::eeg::SampleMatrix& m) {
  return torch::from_blob(const_cast<float*>(m.data()), {m.rows(), m.cols()}, torch::kFloat32).clone();
}

// data.windows of one session's trials, as matrices.
std::vector<bla::eeg::SampleMatrix> session_windows(const SubjectData& data, char session) {
  std::vector<bla::eeg::SampleMatrix> out;
  for (std::size_t i = 0; i < data.trials.size(); ++i)
    if (data.trials[i].session == session) out.push_back(to_matrix(data.windows[static_cast<std::int64_t>(i)]));
  return out;
}

// data.windows (and the widened raw windows: the spatial transform commutes with the
// band-pass, so a crop filtered later is the same as one cut from transformed data) of each
// trial <- X A^T with its session's transform.
void apply_session_transforms(SubjectData& data) {
  for (std::size_t i = 0; i < data.trials.size(); ++i) {
    const auto it = data.session_transform.find(data.trials[i].session);
    if (it == data.session_transform.end()) continue;
    const auto row = static_cast<std::int64_t>(i);
    for (torch::Tensor* t : {&data.windows, &data.widened}) {
      if (!t->defined()) continue;
      bla::eeg::SampleMatrix w = to_matrix((*t)[row]);
      bla::eeg::apply_spatial_transform(w, it->second);
      (*t)[row].copy_(to_tensor(w));
    }
  }
}

}  // namespace

void prepare_inputs(SubjectData& data, const eval::TrialSplit& split, const InputOptions& options) {
  band_pass_windows(data, options.band_low_hz, options.band_high_hz);
  data.session_transform.clear();
  data.session_reference.clear();
  data.input_scale = Eigen::VectorXd();
  data.align_shrinkage = options.align ? options.align_shrinkage : 0;
  if (!options.align && !options.standardize) return;
  const Eigen::Index C = data.windows.size(2);
  std::map<char, Eigen::MatrixXd> transform;
  for (char session : {'T', 'E'}) {
    transform[session] = Eigen::MatrixXd::Identity(C, C);
    if (!options.align) continue;
    const std::vector<bla::eeg::SampleMatrix> windows = session_windows(data, session);
    if (windows.empty()) continue;
    data.session_reference[session] = bla::eeg::session_reference(windows);
    transform[session] = bla::eeg::alignment_transform(data.session_reference[session], options.align_shrinkage);
  }
  if (options.standardize) {
    // Per-channel power of the training trials after their session's alignment.
    Eigen::VectorXd power = Eigen::VectorXd::Zero(C);
    double samples = 0;
    for (const auto& id : split.train) {
      bla::eeg::SampleMatrix w = to_matrix(data.windows[data.row.at(id)]);
      bla::eeg::apply_spatial_transform(w, transform.at(id.session));
      const Eigen::MatrixXd x = w.cast<double>();
      const Eigen::RowVectorXd mean = x.colwise().mean();
      power += (x.rowwise() - mean).array().square().colwise().sum().matrix().transpose();
      samples += static_cast<double>(x.rows());
    }
    if (samples == 0) throw std::invalid_argument("standardisation: no training trials");
    Eigen::VectorXd scale(C);
    for (Eigen::Index c = 0; c < C; ++c) scale[c] = power[c] > 0 ? 1.0 / std::sqrt(power[c] / samples) : 1.0;
    for (auto& [session, a] : transform) a = scale.asDiagonal() * a;
    data.input_scale = scale;
  }
  data.session_transform = transform;
  apply_session_transforms(data);
}

SubjectData pool_subjects(const std::vector<SubjectData>& subjects) {
  if (subjects.empty()) throw std::invalid_argument("pool_subjects: no subjects");
  SubjectData out;
  out.subject = 0;
  out.context = subjects.front().context;
  out.band_low_hz = subjects.front().band_low_hz;
  out.band_high_hz = subjects.front().band_high_hz;
  out.band = subjects.front().band;
  std::vector<torch::Tensor> windows, widened;
  for (const auto& s : subjects) {
    if (s.context != out.context || s.band_low_hz != out.band_low_hz || s.band_high_hz != out.band_high_hz)
      throw std::invalid_argument("pool_subjects: subjects prepared differently (context or band)");
    for (std::size_t i = 0; i < s.trials.size(); ++i) {
      out.row[s.trials[i]] = static_cast<std::int64_t>(out.trials.size());
      out.trials.push_back(s.trials[i]);
    }
    windows.push_back(s.windows);
    if (s.widened.defined()) widened.push_back(s.widened);
  }
  out.windows = torch::cat(windows, 0);  // (sum N, 875, 22)
  if (!widened.empty()) out.widened = torch::cat(widened, 0);
  return out;
}

void record_inputs(const SubjectData& data, EncoderOptions& options) {
  options.input_band_low_hz = data.band_low_hz;
  options.input_band_high_hz = data.band_high_hz;
  options.input_scale.assign(data.input_scale.data(), data.input_scale.data() + data.input_scale.size());
  options.alignment_reference.clear();
  options.alignment_shrinkage = 0;
  const auto it = data.session_reference.find('T');
  if (it != data.session_reference.end()) {
    const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> r = it->second;
    options.alignment_reference.assign(r.data(), r.data() + r.size());
    options.alignment_shrinkage = data.align_shrinkage;
  }
}

void apply_encoder_inputs(SubjectData& data, const bla::encoder::EegInceptionConfig& config) {
  band_pass_windows(data, config.input_band_low_hz, config.input_band_high_hz);
  data.session_transform.clear();
  if (!config.has_input_transform()) return;
  for (char session : {'T', 'E'}) {
    const std::vector<bla::eeg::SampleMatrix> windows = session_windows(data, session);
    if (windows.empty()) continue;
    if (config.has_input_alignment()) {
      const Eigen::MatrixXd reference = bla::eeg::session_reference(windows);  // already band-passed
      data.session_transform[session] = config.input_transform(&reference);
    } else {
      data.session_transform[session] = config.input_transform();
    }
  }
  apply_session_transforms(data);
}

torch::Tensor training_crop(const SubjectData& data, std::int64_t row, int shift) {
  if (std::abs(shift) > data.context)
    throw std::invalid_argument("training crop: shift " + std::to_string(shift) + " exceeds the loaded context of " +
                                std::to_string(data.context) + " samples");
  if (shift == 0 || !data.widened.defined()) return data.windows[row];
  bla::eeg::SampleMatrix w = to_matrix(data.widened[row].narrow(0, data.context + shift, 875));
  if (!data.band.identity()) data.band.apply_inplace(w.data(), w.rows(), w.cols());
  return to_tensor(w);  // widened is already spatially transformed
}

void band_pass_windows(SubjectData& data, double low_hz, double high_hz) {
  data.band_low_hz = std::max(0.0, low_hz);
  data.band_high_hz = std::max(0.0, high_hz);
  data.band = bla::eeg::BandPass();
  if (low_hz <= 0 && high_hz <= 0) return;
  data.band = bla::eeg::BandPass(low_hz, high_hz, 250.0);
  const bla::eeg::BandPass& band = data.band;
  auto w = data.windows.contiguous();  // (N, 875, 22) float32
  float* p = w.data_ptr<float>();
  const long n = static_cast<long>(w.size(0)), samples = static_cast<long>(w.size(1)),
             channels = static_cast<long>(w.size(2));
  for (long i = 0; i < n; ++i) band.apply_inplace(p + i * samples * channels, samples, channels);
  data.windows = w;
}

void copy_encoder_state(BrainEncoder& from, BrainEncoder& to) {
  torch::NoGradGuard no_grad;
  auto src_p = from.named_parameters(true), dst_p = to.named_parameters(true);
  auto src_b = from.named_buffers(true), dst_b = to.named_buffers(true);
  if (src_p.size() != dst_p.size() || src_b.size() != dst_b.size())
    throw std::invalid_argument("copy_encoder_state: the encoders have different tensor sets");
  for (auto& item : dst_p) {
    const torch::Tensor* src = src_p.find(item.key());
    if (!src || src->sizes() != item.value().sizes())
      throw std::invalid_argument("copy_encoder_state: tensor " + item.key() + " differs");
    item.value().copy_(*src);
  }
  for (auto& item : dst_b) {
    const torch::Tensor* src = src_b.find(item.key());
    if (!src || src->sizes() != item.value().sizes())
      throw std::invalid_argument("copy_encoder_state: buffer " + item.key() + " differs");
    item.value().copy_(*src);
  }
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
  if (options.crop > data.context)
    throw std::invalid_argument("training crops of up to " + std::to_string(options.crop) +
                                " samples need the data loaded with that much context (it has " +
                                std::to_string(data.context) + ")");
  if (options.replicas < 0) throw std::invalid_argument("replicas must be >= 0");
  const int replicas = options.replicas > 0 ? options.replicas : default_replicas(model, options.threads);
  EncoderReplicas group(model, replicas);  // before the seed: building the twins draws numbers
  set_training_threads(std::max(1, options.threads / replicas));
  torch::manual_seed(options.seed);
  const auto [x_train, y_train] = data.gather(split.train);
  if (options.parallel) options.parallel->broadcast_module(model);  // one start for all ranks
  torch::optim::AdamW optimizer(model.parameters(), torch::optim::AdamWOptions(options.lr)
                                                        .weight_decay(options.weight_decay));
  EncoderTrainResult result;
  std::vector<torch::Tensor> best;
  double best_val = -1;
  bla::common::SplitMix64 shuffle_rng(options.seed);  // epoch shuffles, independent of torch
  bla::common::SplitMix64 crop_rng(options.seed ^ 0x63726f70ULL);  // training-crop shifts
  double train_seconds = 0;
  std::int64_t trained_windows = 0;
  const auto all = static_cast<std::size_t>(x_train.size(0));
  // Windows trained per epoch: all of them, or the first max_windows_per_epoch of each shuffle.
  const std::size_t n = options.max_windows_per_epoch > 0
                            ? std::min(all, static_cast<std::size_t>(options.max_windows_per_epoch))
                            : all;
  std::vector<std::int64_t> order(all);
  std::vector<std::int64_t> train_rows;
  for (const auto& id : split.train) train_rows.push_back(data.row.at(id));
  for (int epoch = 1; epoch <= options.epochs; ++epoch) {
    std::iota(order.begin(), order.end(), 0);
    shuffle_rng.shuffle(order);
    if (options.cosine) {
      const double lr = 0.5 * options.lr * (1 + std::cos(M_PI * (epoch - 1) / options.epochs));
      for (auto& group : optimizer.param_groups())
        static_cast<torch::optim::AdamWOptions&>(group.options()).lr(lr);
    }
    model.train();
    const auto t0 = Clock::now();
    double loss_sum = 0;
    std::int64_t correct = 0;
    for (std::size_t begin = 0; begin < n; begin += static_cast<std::size_t>(options.batch)) {
      const std::size_t end = std::min(n, begin + static_cast<std::size_t>(options.batch));
      // This process's share of the global batch (all of it when alone).
      std::vector<std::int64_t> mine;
      std::vector<int> my_shifts;
      const std::size_t global = end - begin;
      // Crop shifts are drawn for the whole global batch, so every process (and a single
      // one) sees the same augmentation and the shuffles stay in step.
      std::vector<int> shifts(global, 0);
      if (options.crop > 0)
        for (auto& shift : shifts)
          shift = static_cast<int>(crop_rng.below(static_cast<std::size_t>(2 * options.crop + 1))) - options.crop;
      if (options.parallel) {
        for (std::size_t k : options.parallel->shard(global)) {
          mine.push_back(order[begin + k]);
          my_shifts.push_back(shifts[k]);
        }
      } else {
        mine.assign(order.begin() + static_cast<std::ptrdiff_t>(begin), order.begin() + static_cast<std::ptrdiff_t>(end));
        my_shifts = shifts;
      }
      optimizer.zero_grad();
      double batch_loss = 0;
      std::int64_t batch_correct = 0;
      if (!mine.empty()) {
        const auto idx = torch::tensor(mine, torch::kInt64);
        torch::Tensor xb;  // (b, 875, 22)
        if (options.crop > 0) {
          std::vector<torch::Tensor> crops;
          for (std::size_t j = 0; j < mine.size(); ++j)
            crops.push_back(training_crop(data, train_rows[static_cast<std::size_t>(mine[j])], my_shifts[j]));
          xb = torch::stack(crops, 0);
        } else {
          xb = x_train.index_select(0, idx);
        }
        const auto yb = y_train.index_select(0, idx);  // (b)
        // Sum over this share / global batch size: summed over processes it is the mean
        // loss of the global batch, so the summed gradients equal one process's.
        const auto sums = group.accumulate(xb, yb, static_cast<double>(global), options.label_smoothing);
        batch_loss = sums.loss_sum;
        batch_correct = sums.correct;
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
  std::vector<bla::io::TensorData> tensors;
  const auto add = [&](const std::string& name, const torch::Tensor& t) {
    const auto c = t.detach().to(torch::kFloat32).contiguous();
    std::vector<std::int64_t> shape(c.sizes().begin(), c.sizes().end());
    tensors.push_back(bla::io::TensorData::from_float(name, bla::io::DType::F32, shape,
                                                       c.data_ptr<float>(), static_cast<std::size_t>(c.numel())));
  };
  for (const auto& p : model.named_parameters()) add(p.key(), p.value());
  for (const auto& b : model.named_buffers())
    if (!detail::is_batch_counter(b.key())) add(b.key(), b.value());
  bla::io::write_safetensors(path, tensors, metadata);
}

void load_encoder_safetensors(torch::nn::Module& model, const std::string& path) {
  const auto file = bla::io::SafetensorsFile::open(path);
  torch::NoGradGuard no_grad;
  const auto load = [&](const std::string& name, torch::Tensor& dst) {
    const bla::io::TensorView& view = file.at(name);  // throws naming file and tensor
    const std::vector<std::int64_t> expected(dst.sizes().begin(), dst.sizes().end());
    if (view.shape != expected)
      throw bla::io::IoError(path + ": tensor " + name + " has shape " + bla::io::shape_to_string(view.shape) +
                             ", the model needs " + bla::io::shape_to_string(expected) +
                             " (a checkpoint of another architecture or width?)");
    auto values = bla::io::to_float(view);
    dst.copy_(torch::from_blob(values.data(), dst.sizes(), torch::kFloat32).to(dst.dtype()));
  };
  for (auto& p : model.named_parameters()) load(p.key(), p.value());
  for (auto& b : model.named_buffers())
    if (!detail::is_batch_counter(b.key())) load(b.key(), b.value());
}

}  // namespace bla::train
