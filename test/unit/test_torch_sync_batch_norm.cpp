// batch_norm_relu against torch's BatchNorm1d + ReLU (double precision: values, gradients,
// running statistics, training and eval mode), parts concatenated without a copy, replicas
// that share the batch statistics computing the whole batch's function, and the all-reduce
// those replicas meet in.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <thread>
#include <vector>

#include "bla_drone/train/sync_batch_norm.h"

using namespace bla::train;

namespace {

const auto kDouble = torch::TensorOptions().dtype(torch::kFloat64);

double max_abs(const torch::Tensor& t) { return t.abs().max().item<double>(); }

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
