// In-process data parallelism (EncoderReplicas): the summed gradients of the replicas are
// the gradient of the whole batch, BatchNorm statistics come out as the replicas' mean, the
// twins follow the model's parameters, the result does not depend on thread timing, and a
// replica's error reaches the caller.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <map>
#include <string>

#include "bla_drone/train/replicas.h"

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

// Without batch statistics (eval mode) two replicas give the one-replica gradient.
TEST(EncoderReplicas, SummedGradientsAreTheWholeBatchGradient) {
  for (EncoderArch arch : {EncoderArch::Mlp, EncoderArch::Inception}) {
    torch::manual_seed(5);
    EncoderOptions o;
    o.inception_preset = "compact";
    auto model = make_encoder(arch, o);
    model->eval();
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
    EXPECT_NEAR(a.loss_sum, b.loss_sum, 1e-4 * std::abs(a.loss_sum)) << to_string(arch);
    EXPECT_EQ(a.correct, b.correct);
    ASSERT_EQ(ga.size(), gb.size());
    for (const auto& [name, g] : ga)
      EXPECT_LT(max_abs(gb.at(name) - g), 1e-4 * (1e-3 + max_abs(g))) << to_string(arch) << " " << name;
  }
}

TEST(EncoderReplicas, BatchNormStatisticsAreTheReplicasMean) {
  const Batch data = batch(4);
  // Reference: each half alone from the same start, in train mode.
  std::vector<std::map<std::string, torch::Tensor>> halves;
  for (int h = 0; h < 2; ++h) {
    auto m = small_inception();
    m->train();
    EncoderReplicas alone(*m, 1);
    alone.accumulate(data.x.narrow(0, 2 * h, 2), data.y.narrow(0, 2 * h, 2), 4, 0);
    std::map<std::string, torch::Tensor> buffers;
    for (const auto& b : m->named_buffers(true)) buffers[b.key()] = b.value().clone();
    halves.push_back(buffers);
  }
  auto model = small_inception();
  model->train();
  EncoderReplicas two(*model, 2);
  two.accumulate(data.x, data.y, 4, 0);
  int checked = 0;
  for (const auto& b : model->named_buffers(true)) {
    if (b.key().find("running_mean") == std::string::npos && b.key().find("running_var") == std::string::npos) continue;
    const torch::Tensor mean = (halves[0].at(b.key()) + halves[1].at(b.key())) / 2;
    EXPECT_LT(max_abs(b.value() - mean), 1e-5 * (1 + max_abs(mean))) << b.key();
    // ... and not one half's alone: the check can fail.
    EXPECT_GT(max_abs(b.value() - halves[0].at(b.key())), 1e-7) << b.key();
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
  // The group still works afterwards.
  const Batch data = batch(4);
  EXPECT_NO_THROW(two.accumulate(data.x, data.y, 4, 0));
}

TEST(EncoderReplicas, DropoutAndBatchNormFamiliesKeepOneReplica) {
  EncoderOptions o;
  o.inception_preset = "compact";
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Lstm, o), 3), 3);
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Mlp, o), 2), 2);
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Transformer, o), 2), 1);
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Inception, o), 2), 1);
  EXPECT_EQ(default_replicas(*make_encoder(EncoderArch::Cnn, o), 2), 1);
}

}  // namespace
