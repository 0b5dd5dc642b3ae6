// In-process data parallelism (EncoderReplicas): the summed gradients of the replicas are
// the gradient of the whole batch (in training mode too, EEG-Inception's BatchNorm layers
// sharing the batch statistics), the BatchNorm running statistics are the whole batch's,
// the twins follow the model's parameters, the result does not depend on thread timing, and
// the error of the replica that failed reaches the caller.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <map>
#include <string>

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
      for (const auto& [name, g] : ga)
        EXPECT_LT(max_abs(gb.at(name) - g), 1e-4 * (1e-3 + max_abs(g))) << what << " " << name;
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

}  // namespace
