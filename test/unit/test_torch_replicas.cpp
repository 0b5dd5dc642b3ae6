// In-process data parallelism (EncoderReplicas): the summed gradients of the replicas are
// the gradient of the whole batch (in training mode too, EEG-Inception's BatchNorm layers
// sharing the batch statistics), the BatchNorm running statistics are the whole batch's,
// the twins follow the model's parameters, the result does not depend on thread timing, and
// the error of the replica that failed reaches the caller. And the pieces under it:
// batch_norm_relu against torch's BatchNorm1d + ReLU (double precision: values, gradients,
// running statistics, training and eval mode), replicas in a ReplicaScope computing the whole
// batch's function, and the all-reduce they meet in.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include "bla_drone/train/replicas.h"
#include "bla_drone/train/sync_batch_norm.h"

using namespace bla::train;

namespace {

double max_abs(const torch::Tensor& t) { return t.abs().max().item<double>(); }

std::map<std::string, torch::Tensor> gradients(BrainEncoder& model) {
  std::map<std::string, torch::Tensor> out;
  for (const auto& p : model.named_parameters(true))
    if (p.value().grad().defined()) out[p.key()] = p.value().grad().clone();
  return out;
}

std::shared_ptr<BrainEncoder> small_inception() {
  torch::manual_seed(3);
  EncoderOptions o;
  o.inception_preset = "compact";
  return make_encoder(EncoderArch::Inception, o);
}

struct Batch {
  torch::Tensor x, y;
};
Batch batch(int b) {
  torch::manual_seed(4);
  return {torch::randn({b, 875, 22}) * 10, torch::randint(0, 4, {b}, torch::kInt64)};
}
Batch data_of(int b) {
  torch::manual_seed(6);
  return {torch::randn({b, 875, 22}) * 10, torch::randint(0, 4, {b}, torch::kInt64)};
}

// Two replicas give the one-replica gradient, with the running statistics (eval mode) and
// with the batch statistics (training mode: each replica normalises with the whole batch's).
TEST(EncoderReplicas, SummedGradientsAreTheWholeBatchGradient) {
  for (bool training : {false, true})
    for (EncoderArch arch : {EncoderArch::Mlp, EncoderArch::Inception}) {
      const std::string what = std::string(to_string(arch)) + (training ? " training" : " eval");
      torch::manual_seed(5);
      EncoderOptions o;
      o.inception_preset = "compact";
      auto model = make_encoder(arch, o);
      model->train(training);
      const Batch data = batch(5);  // odd: shards of 2 and 3
      EncoderReplicas one(*model, 1), two(*model, 2);
      ASSERT_EQ(two.count(), 2);
      {  // an optimizer step first: the twins must compute at the model's new weights
        torch::optim::AdamW optimizer(model->parameters(), torch::optim::AdamWOptions(0.05));
        const Batch other = data_of(5);
        optimizer.zero_grad();
        one.accumulate(other.x, other.y, 5, 0);
        optimizer.step();
      }
      model->zero_grad();
      const auto a = one.accumulate(data.x, data.y, 5, 0.1);
      const auto ga = gradients(*model);
      model->zero_grad();
      const auto b = two.accumulate(data.x, data.y, 5, 0.1);
      const auto gb = gradients(*model);
      EXPECT_NEAR(a.loss_sum, b.loss_sum, 1e-4 * std::abs(a.loss_sum)) << what;
      EXPECT_EQ(a.correct, b.correct) << what;
      ASSERT_EQ(ga.size(), gb.size());
      // A bias feeding a batch norm in training mode has a true gradient of zero and a
      // float-noise one (~1e-7) whose value depends on the summation order: the floor of the
      // tolerance is set by the model's largest gradient, not by each parameter's own.
      double largest = 0;
      for (const auto& entry : ga) largest = std::max(largest, max_abs(entry.second));
      for (const auto& [name, g] : ga)
        EXPECT_LT(max_abs(gb.at(name) - g), 1e-4 * (1e-2 * largest + max_abs(g))) << what << " " << name;
    }
}

TEST(EncoderReplicas, BatchNormStatisticsAreTheWholeBatchs) {
  const Batch data = batch(4);
  // References: the whole batch and its first half, each on one model from the same start.
  std::vector<std::map<std::string, torch::Tensor>> reference;
  for (int rows : {4, 2}) {
    auto m = small_inception();
    m->train();
    EncoderReplicas alone(*m, 1);
    alone.accumulate(data.x.narrow(0, 0, rows), data.y.narrow(0, 0, rows), 4, 0);
    std::map<std::string, torch::Tensor> buffers;
    for (const auto& b : m->named_buffers(true)) buffers[b.key()] = b.value().clone();
    reference.push_back(buffers);
  }
  auto model = small_inception();
  model->train();
  EncoderReplicas two(*model, 2);
  two.accumulate(data.x, data.y, 4, 0);
  int checked = 0;
  for (const auto& b : model->named_buffers(true)) {
    if (b.key().find("running_mean") == std::string::npos && b.key().find("running_var") == std::string::npos) continue;
    const torch::Tensor& whole = reference[0].at(b.key());
    EXPECT_LT(max_abs(b.value() - whole), 1e-5 * (1 + max_abs(whole))) << b.key();
    // ... and not one half's: the check can fail.
    EXPECT_GT(max_abs(b.value() - reference[1].at(b.key())), 1e-7) << b.key();
    ++checked;
  }
  EXPECT_EQ(checked, 16);  // 6 modules + 2 residuals, mean and var each
}

TEST(EncoderReplicas, TwinsFollowTheModelAndRepeat) {
  const Batch data = batch(6);
  std::vector<std::map<std::string, torch::Tensor>> runs;
  for (int run = 0; run < 2; ++run) {
    auto model = small_inception();
    model->train();
    EncoderReplicas two(*model, 2);
    torch::optim::AdamW optimizer(model->parameters(), torch::optim::AdamWOptions(1e-2));
    for (int step = 0; step < 3; ++step) {  // the twins must see each step's new weights
      optimizer.zero_grad();
      two.accumulate(data.x, data.y, 6, 0);
      optimizer.step();
    }
    runs.push_back(gradients(*model));
  }
  for (const auto& [name, g] : runs[0]) EXPECT_TRUE(torch::equal(g, runs[1].at(name))) << name;
}

TEST(EncoderReplicas, ErrorsReachTheCaller) {
  auto model = small_inception();
  EXPECT_THROW(EncoderReplicas(*model, 0), std::invalid_argument);
  EncoderReplicas two(*model, 2);
  const auto wrong = torch::randn({4, 100, 22});  // not 875 samples
  EXPECT_THROW(two.accumulate(wrong, torch::zeros({4}, torch::kInt64), 4, 0), c10::Error);
  // One replica fails (a label out of range in the second half) after the forward pass,
  // while the other waits for its BatchNorm sums in the backward: the caller gets that
  // error, not the other replica's stop.
  model->train();
  const Batch data = batch(4);
  const torch::Tensor bad_labels = torch::tensor({0, 1, 2, 7}, torch::kInt64);
  try {
    two.accumulate(data.x, bad_labels, 4, 0);
    ADD_FAILURE() << "no error";
  } catch (const ReplicaAborted& e) {
    ADD_FAILURE() << "the stopped replica's error: " << e.what();
  } catch (const c10::Error& e) {
    EXPECT_NE(std::string(e.what()).find("out of bounds"), std::string::npos) << e.what();
  }
  // The group still works afterwards.
  EXPECT_NO_THROW(two.accumulate(data.x, data.y, 4, 0));
}

TEST(EncoderReplicas, DropoutAndTorchBatchNormFamiliesKeepOneReplica) {
  EncoderOptions o;
  o.inception_preset = "compact";
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Lstm, o), 3), 3);
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Mlp, o), 2), 2);
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Transformer, o), 2), 1);
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Inception, o), 2), 2);  // shared batch statistics
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Cnn, o), 2), 1);        // torch's BatchNorm
  o.inception_temporal = TemporalConv::Direct;  // the reference path: torch's BatchNorm
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Inception, o), 2), 1);
  o.inception_temporal = TemporalConv::Fft;
  o.inception_dropout = 0.2;
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Inception, o), 2), 1);
}

// ---------------------------------------------------------------- shared batch statistics

const auto kDouble = torch::TensorOptions().dtype(torch::kFloat64);

torch::nn::BatchNorm1d make_bn(int channels, std::uint64_t seed) {
  torch::manual_seed(seed);
  torch::nn::BatchNorm1d bn(torch::nn::BatchNorm1dOptions(channels).eps(1e-5));
  bn->to(torch::kFloat64);
  torch::NoGradGuard no_grad;
  bn->weight.uniform_(0.5, 1.5);
  bn->bias.uniform_(-0.5, 0.5);
  bn->running_mean.uniform_(-1, 1);
  bn->running_var.uniform_(0.5, 2);
  return bn;
}

std::vector<torch::Tensor> gradients_of(const torch::Tensor& loss, const std::vector<torch::Tensor>& of) {
  return torch::autograd::grad({loss}, of);
}

TEST(BatchNormRelu, EqualsTorchBatchNormAndRelu) {
  for (bool training : {true, false}) {
    auto mine = make_bn(7, 1), ref = make_bn(7, 1);
    mine->train(training);
    ref->train(training);
    torch::manual_seed(2);
    // Two parts (R, 3) and (R, 4), with a mean far from zero: the sums must not cancel.
    const auto a = (torch::randn({50, 3}, kDouble) * 3 + 20).requires_grad_(true);
    const auto b = (torch::randn({50, 4}, kDouble) - 1).requires_grad_(true);
    const auto up = torch::randn({50, 7}, kDouble);
    const auto y = batch_norm_relu({a, b}, *mine);
    const auto y_ref = torch::relu(ref->forward(torch::cat({a, b}, 1)));
    const char* mode = training ? "training" : "eval";
    EXPECT_LT(max_abs(y - y_ref), 1e-12) << mode;
    EXPECT_GT(y.eq(0).sum().item<int64_t>(), 0) << mode << ": the ReLU must cut somewhere";
    const auto g = gradients_of((y * up).sum(), {a, b, mine->weight, mine->bias});
    const auto g_ref = gradients_of((y_ref * up).sum(), {a, b, ref->weight, ref->bias});
    for (int i = 0; i < 4; ++i) EXPECT_LT(max_abs(g[i] - g_ref[i]), 1e-10 * (1 + max_abs(g_ref[i]))) << mode << " " << i;
    EXPECT_LT(max_abs(mine->running_mean - ref->running_mean), 1e-12) << mode;
    EXPECT_LT(max_abs(mine->running_var - ref->running_var), 1e-12) << mode;
    EXPECT_EQ(mine->num_batches_tracked.item<int64_t>(), ref->num_batches_tracked.item<int64_t>()) << mode;
  }
}

TEST(BatchNormRelu, RejectsWrongShapes) {
  auto bn = make_bn(4, 1);
  EXPECT_THROW(batch_norm_relu({torch::randn({10, 3}, kDouble)}, *bn), c10::Error);     // 3 channels for 4
  EXPECT_THROW(batch_norm_relu({torch::randn({10, 2, 2}, kDouble)}, *bn), c10::Error);  // not (rows, channels)
  EXPECT_THROW(batch_norm_relu({torch::randn({1, 4}, kDouble)}, *bn), c10::Error);      // one value per channel
  EXPECT_THROW(batch_norm_relu({}, *bn), c10::Error);
}

// Two threads, each with half of the rows in a ReplicaScope: outputs and input gradients
// are the whole batch's, and the parameter gradients sum to the whole batch's.
TEST(BatchNormRelu, ReplicasInAScopeComputeTheWholeBatch) {
  auto whole = make_bn(5, 3);
  whole->train();
  torch::manual_seed(4);
  const auto x = torch::randn({40, 5}, kDouble) * 2 + 1;
  const auto up = torch::randn({40, 5}, kDouble);
  const auto xw = x.clone().requires_grad_(true);
  const auto yw = batch_norm_relu({xw}, *whole);
  const auto gw = gradients_of((yw * up).sum(), {xw, whole->weight, whole->bias});

  ReplicaAllReduce group(2);
  std::vector<torch::nn::BatchNorm1d> bns{make_bn(5, 3), make_bn(5, 3)};
  std::vector<torch::Tensor> ys(2), gx(2), gw_half(2), gb_half(2);
  const int64_t cut[] = {0, 15, 40};  // unequal shares
  std::vector<std::thread> threads;
  for (int r = 0; r < 2; ++r)
    threads.emplace_back([&, r] {
      bns[r]->train();
      ReplicaScope scope(group, r);
      const auto xs = x.narrow(0, cut[r], cut[r + 1] - cut[r]).clone().requires_grad_(true);
      ys[r] = batch_norm_relu({xs}, *bns[r]);
      const auto g = gradients_of((ys[r] * up.narrow(0, cut[r], cut[r + 1] - cut[r])).sum(),
                                  {xs, bns[r]->weight, bns[r]->bias});
      gx[r] = g[0];
      gw_half[r] = g[1];
      gb_half[r] = g[2];
    });
  for (auto& t : threads) t.join();
  EXPECT_LT(max_abs(torch::cat({ys[0], ys[1]}) - yw), 1e-12);
  EXPECT_LT(max_abs(torch::cat({gx[0], gx[1]}) - gw[0]), 1e-12);
  EXPECT_LT(max_abs(gw_half[0] + gw_half[1] - gw[1]), 1e-10);
  EXPECT_LT(max_abs(gb_half[0] + gb_half[1] - gw[2]), 1e-10);
  for (int r = 0; r < 2; ++r) {  // both replicas keep the whole batch's running statistics
    EXPECT_LT(max_abs(bns[r]->running_mean - whole->running_mean), 1e-12);
    EXPECT_LT(max_abs(bns[r]->running_var - whole->running_var), 1e-12);
  }
  // Without the scope each half is normalised on its own: a different function.
  auto alone = make_bn(5, 3);
  alone->train();
  EXPECT_GT(max_abs(batch_norm_relu({x.narrow(0, 0, 15)}, *alone) - yw.narrow(0, 0, 15)), 1e-3);
}

TEST(ReplicaAllReduce, SumsInPartyOrderAndStopsOnAbort) {
  ReplicaAllReduce group(3);
  // In party order 1 + 1e16 rounds to 1e16 and the total is 0; in any order that adds the
  // two large values first it would be 1.
  std::vector<std::vector<double>> values{{1, 1}, {1e16, 2}, {-1e16, 3}};
  std::vector<std::thread> threads;
  for (int p = 2; p >= 0; --p)  // arrival order reversed
    threads.emplace_back([&, p] { group.sum(7, p, values[p].data(), 2); });
  for (auto& t : threads) t.join();
  for (const auto& v : values) {
    EXPECT_EQ(v[0], 0.0);
    EXPECT_EQ(v[1], 6);
  }
  double twice[1] = {1};
  ReplicaAllReduce pair(2);
  std::thread waiter([&] { EXPECT_THROW(pair.sum(1, 0, twice, 1), ReplicaAborted); });
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  pair.abort();
  waiter.join();
  EXPECT_THROW(pair.sum(2, 1, twice, 1), ReplicaAborted);
  EXPECT_THROW(ReplicaAllReduce(0), std::invalid_argument);
  ReplicaAllReduce lengths(2);
  std::thread first([&] {
    double v[2] = {0, 0};
    EXPECT_THROW(lengths.sum(3, 0, v, 2), ReplicaAborted);
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  double w[1] = {0};
  EXPECT_THROW(lengths.sum(3, 1, w, 1), std::invalid_argument);
  lengths.abort();
  first.join();
}

}  // namespace
