#include "bla_drone/train/replicas.h"

#include <ATen/Parallel.h>

#include <algorithm>
#include <exception>
#include <stdexcept>
#include <string>

#include "bla_drone/train/sync_batch_norm.h"
#include "train_util.h"

namespace bla::train {

TwinParameters bind_twin_parameters(const torch::nn::Module& model, torch::nn::Module& twin) {
  const auto params = model.named_parameters(true);
  TwinParameters pairs;
  torch::NoGradGuard no_grad;
  for (auto& p : twin.named_parameters(true)) {
    const torch::Tensor* mine = params.find(p.key());
    if (!mine || mine->sizes() != p.value().sizes())
      throw std::invalid_argument("replica: parameter " + p.key() + " differs from the model's");
    p.value().set_data(*mine);  // same storage, own gradient
    pairs.emplace_back(*mine, p.value());
  }
  if (pairs.size() != params.size())
    throw std::invalid_argument("replica: " + std::to_string(pairs.size()) + " parameters where the model has " +
                                std::to_string(params.size()));
  return pairs;
}

void add_twin_gradients(const TwinParameters& pairs) {
  torch::NoGradGuard no_grad;
  for (const auto& [mine, theirs] : pairs) {
    if (!theirs.grad().defined()) continue;
    if (mine.grad().defined()) mine.mutable_grad().add_(theirs.grad());
    else mine.mutable_grad() = theirs.grad().clone();
  }
}

EncoderReplicas::EncoderReplicas(BrainEncoder& model, int count) : model_(model) {
  if (count < 1) throw std::invalid_argument("replicas must be >= 1, got " + std::to_string(count));
  const auto buffers = model.named_buffers(true);
  for (int r = 1; r < count; ++r) {
    Twin twin{make_encoder(model.arch(), model.options()), {}, {}};
    twin.parameters = bind_twin_parameters(model, *twin.module);
    for (auto& b : twin.module->named_buffers(true))
      if (!detail::is_batch_counter(b.key())) twin.statistics.emplace_back(*buffers.find(b.key()), b.value());
    twins_.push_back(std::move(twin));
  }
  if (count > 1) pool_ = std::make_unique<bla::lm::ThreadPool>(count);
}

EncoderReplicas::~EncoderReplicas() = default;

EncoderReplicas::Accumulated EncoderReplicas::accumulate(const torch::Tensor& x, const torch::Tensor& y,
                                                         double divisor, double label_smoothing) {
  const int n = count();
  const std::int64_t b = x.size(0);
  // Replica r takes rows [b r / active, b (r + 1) / active): with fewer rows than replicas
  // the last ones sit out, so that every replica in the all-reduce has a share.
  const int active = static_cast<int>(std::min<std::int64_t>(n, std::max<std::int64_t>(b, 1)));
  std::vector<Accumulated> parts(static_cast<std::size_t>(n));
  const auto run = [&](int r) {
    BrainEncoder& m = r == 0 ? model_ : *twins_[static_cast<std::size_t>(r - 1)].module;
    const std::int64_t begin = b * r / active, end = b * (r + 1) / active;
    const torch::Tensor xs = x.narrow(0, begin, end - begin), ys = y.narrow(0, begin, end - begin);
    const torch::Tensor logits = m.forward(xs).logits;  // (b_r, classes)
    const torch::Tensor loss = torch::nn::functional::cross_entropy(
        logits, ys,
        torch::nn::functional::CrossEntropyFuncOptions().reduction(torch::kSum).label_smoothing(label_smoothing));
    (loss / divisor).backward();
    parts[static_cast<std::size_t>(r)] = {loss.item<double>(), logits.argmax(1).eq(ys).sum().item<std::int64_t>()};
  };
  if (active == 1) {
    run(0);
    return parts[0];
  }
  // The twins start from the model's BatchNorm statistics and have no gradients yet.
  {
    torch::NoGradGuard no_grad;
    for (auto& twin : twins_) {
      for (auto& [mine, theirs] : twin.statistics) theirs.copy_(mine);
      twin.module->zero_grad();
      twin.module->train(model_.is_training());
    }
  }
  // Every replica on its own thread: their BatchNorm layers wait for each other's sums.
  ReplicaAllReduce statistics(active);
  std::vector<std::exception_ptr> errors(static_cast<std::size_t>(n));
  pool_->run_per_thread([&](int r) {
    if (r >= active) return;
    at::set_num_threads(1);  // this pool thread's OpenMP team: the replica runs alone on it
    try {
      ReplicaScope scope(statistics, r);
      run(r);
    } catch (...) {
      errors[static_cast<std::size_t>(r)] = std::current_exception();
      statistics.abort();  // the others may be waiting for this replica's sums
    }
  });
  // The replica that failed first, not the ones stopped because of it.
  std::exception_ptr stopped;
  for (const auto& e : errors) {
    if (!e) continue;
    try {
      std::rethrow_exception(e);
    } catch (const ReplicaAborted&) {
      stopped = e;
    } catch (...) {
      throw;
    }
  }
  if (stopped) std::rethrow_exception(stopped);
  torch::NoGradGuard no_grad;
  Accumulated total = parts[0];
  for (int r = 1; r < active; ++r) {
    total.loss_sum += parts[static_cast<std::size_t>(r)].loss_sum;
    total.correct += parts[static_cast<std::size_t>(r)].correct;
    add_twin_gradients(twins_[static_cast<std::size_t>(r - 1)].parameters);
  }
  // The model's BatchNorm statistics: the mean of the replicas' (the same values where the
  // layers share their batch statistics, as EEG-Inception's do; see sync_batch_norm.h).
  for (int r = 1; r < active; ++r)
    for (auto& [mine, theirs] : twins_[static_cast<std::size_t>(r - 1)].statistics) mine.add_(theirs);
  // Every twin pairs the same statistics of the model: the first one's list names them.
  for (auto& stat : twins_.front().statistics) stat.first.div_(active);
  return total;
}

int default_replicas(const BrainEncoder& model, int threads) {
  const EncoderArch arch = model.arch();
  // Dropout draws from torch's one generator; torch's BatchNorm over half batches costs
  // accuracy (EEG-Inception's layers share the batch statistics instead).
  const bool dropout = arch == EncoderArch::Transformer || arch == EncoderArch::SubTransformer ||
                       (arch == EncoderArch::Inception && model.options().inception_dropout > 0);
  const bool split_batch_norm =
      arch == EncoderArch::Cnn || arch == EncoderArch::SubCnn ||
      (arch == EncoderArch::Inception && model.options().inception_temporal == TemporalConv::Direct);
  return dropout || split_batch_norm ? 1 : std::max(1, threads);
}

}  // namespace bla::train
