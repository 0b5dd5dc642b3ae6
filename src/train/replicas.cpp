#include "bla_drone/train/replicas.h"

#include <ATen/Parallel.h>

#include <stdexcept>
#include <string>

namespace bla::train {

namespace {

bool is_counter(const std::string& name) {
  const std::string suffix = "num_batches_tracked";
  return name.size() >= suffix.size() && name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0;
}

}  // namespace

EncoderReplicas::EncoderReplicas(BrainEncoder& model, int count) : model_(model) {
  if (count < 1) throw std::invalid_argument("replicas must be >= 1, got " + std::to_string(count));
  const auto params = model.named_parameters(true);
  for (int r = 1; r < count; ++r) {
    auto twin = make_encoder(model.arch(), model.options());
    torch::NoGradGuard no_grad;
    for (auto& p : twin->named_parameters(true)) {
      const torch::Tensor* mine = params.find(p.key());
      if (!mine || mine->sizes() != p.value().sizes())
        throw std::invalid_argument("replica: parameter " + p.key() + " differs from the model's");
      p.value().set_data(*mine);  // same storage, own gradient
    }
    twins_.push_back(twin);
  }
  if (count > 1) pool_ = std::make_unique<bla::lm::ThreadPool>(count);
}

EncoderReplicas::~EncoderReplicas() = default;

EncoderReplicas::Accumulated EncoderReplicas::accumulate(const torch::Tensor& x, const torch::Tensor& y,
                                                         double divisor, double label_smoothing) {
  const int n = count();
  const std::int64_t b = x.size(0);
  std::vector<Accumulated> parts(static_cast<std::size_t>(n));
  const auto run = [&](int r) {
    BrainEncoder& m = r == 0 ? model_ : *twins_[static_cast<std::size_t>(r - 1)];
    const std::int64_t begin = b * r / n, end = b * (r + 1) / n;
    if (end <= begin) return;
    const torch::Tensor xs = x.narrow(0, begin, end - begin), ys = y.narrow(0, begin, end - begin);
    const torch::Tensor logits = m.forward(xs).logits;  // (b_r, classes)
    const torch::Tensor loss = torch::nn::functional::cross_entropy(
        logits, ys,
        torch::nn::functional::CrossEntropyFuncOptions().reduction(torch::kSum).label_smoothing(label_smoothing));
    (loss / divisor).backward();
    parts[static_cast<std::size_t>(r)] = {loss.item<double>(), logits.argmax(1).eq(ys).sum().item<std::int64_t>()};
  };
  if (!pool_) {
    run(0);
    return parts[0];
  }
  // The twins start from the model's BatchNorm statistics and have no gradients yet.
  const auto buffers = model_.named_buffers(true);
  {
    torch::NoGradGuard no_grad;
    for (auto& twin : twins_) {
      for (auto& buf : twin->named_buffers(true)) buf.value().copy_(*buffers.find(buf.key()));
      twin->zero_grad();
      twin->train(model_.is_training());
    }
  }
  pool_->parallel_for(n, 1, [&](std::int64_t begin, std::int64_t end) {
    at::set_num_threads(1);  // this pool thread's OpenMP team: the replica runs alone on it
    for (std::int64_t r = begin; r < end; ++r) run(static_cast<int>(r));
  });
  torch::NoGradGuard no_grad;
  auto params = model_.named_parameters(true);
  Accumulated total = parts[0];
  for (int r = 1; r < n; ++r) {
    total.loss_sum += parts[static_cast<std::size_t>(r)].loss_sum;
    total.correct += parts[static_cast<std::size_t>(r)].correct;
    auto& twin = *twins_[static_cast<std::size_t>(r - 1)];
    for (const auto& p : twin.named_parameters(true)) {
      if (!p.value().grad().defined()) continue;
      torch::Tensor& mine = *params.find(p.key());
      if (mine.grad().defined()) mine.mutable_grad().add_(p.value().grad());
      else mine.mutable_grad() = p.value().grad().clone();
    }
    for (const auto& buf : twin.named_buffers(true))
      if (!is_counter(buf.key())) buffers.find(buf.key())->add_(buf.value());
  }
  for (const auto& buf : buffers)
    if (!is_counter(buf.key())) buf.value().div_(n);
  return total;
}

int default_replicas(const BrainEncoder& model, int threads) {
  const EncoderArch arch = model.arch();
  // Dropout draws from torch's one generator; BatchNorm over half batches costs accuracy.
  const bool dropout = arch == EncoderArch::Transformer || arch == EncoderArch::SubTransformer;
  const bool batch_norm = arch == EncoderArch::Cnn || arch == EncoderArch::SubCnn || arch == EncoderArch::Inception;
  return dropout || batch_norm ? 1 : std::max(1, threads);
}

}  // namespace bla::train
