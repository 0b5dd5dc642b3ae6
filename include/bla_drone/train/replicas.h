// Data parallelism inside one process, for training on a few cores. LibTorch's CPU
// operators split poorly over two threads at these model sizes (each matrix product runs on
// one thread, and the small convolutions, FFTs and norms barely gain), so instead each
// thread runs a whole replica of the model, single-threaded, on its share of the batch.
#pragma once

#include <torch/torch.h>

#include <memory>
#include <utility>
#include <vector>

#include "bla_drone/lm/kernels.h"
#include "bla_drone/train/encoders.h"

namespace bla::train {

// (model's tensor, twin's tensor) pairs of one replica's parameters.
using TwinParameters = std::vector<std::pair<torch::Tensor, torch::Tensor>>;

// Rebinds every parameter of `twin` (a module built as `model` was) to `model`'s storage, so
// that one optimizer step on the model moves the twin too while each keeps its own
// gradients. Returns the pairs. Throws std::invalid_argument naming a parameter the model
// lacks or holds in another shape.
TwinParameters bind_twin_parameters(const torch::nn::Module& model, torch::nn::Module& twin);

// Adds each twin's gradient to its model tensor's (a model gradient not yet defined becomes
// a copy); twins without a gradient are skipped.
void add_twin_gradients(const TwinParameters& pairs);

class EncoderReplicas {
 public:
  // `count` replicas of `model`: the model itself and count - 1 twins built as it was
  // (make_encoder(arch, options); it draws their initial weights from torch's generator, so build this before
  // seeding the run). The twins' parameters share the model's storage, so one optimizer step
  // on the model moves them all; each has its own gradients and BatchNorm statistics.
  // Throws std::invalid_argument for count < 1.
  EncoderReplicas(BrainEncoder& model, int count);
  ~EncoderReplicas();

  int count() const { return static_cast<int>(twins_.size()) + 1; }

  struct Accumulated {
    double loss_sum = 0;        // summed cross-entropy of the batch (label smoothing included)
    std::int64_t correct = 0;   // argmax hits
  };
  // Forward and backward of sum-reduced cross-entropy / `divisor` on windows x (b, 875, 22)
  // with labels y (b): replica r takes rows [r b / k, (r + 1) b / k) on its own thread, k =
  // min(count, b). Leaves the model's gradients as the sum over replicas and its BatchNorm
  // running statistics as the replicas' mean. EEG-Inception's BatchNorm layers normalise
  // with the statistics of the whole batch (sync_batch_norm.h), so for it the sum is the
  // whole batch's gradient; torch's BatchNorm (the CNN families) uses each replica's rows.
  // Same inputs, same result: each replica always takes the same rows. The exception of the
  // replica that failed is rethrown here.
  Accumulated accumulate(const torch::Tensor& x, const torch::Tensor& y, double divisor,
                         double label_smoothing);

 private:
  // A copy with its tensors paired to the model's (same names), found once.
  struct Twin {
    std::shared_ptr<BrainEncoder> module;
    TwinParameters parameters;
    std::vector<std::pair<torch::Tensor, torch::Tensor>> statistics;  // BatchNorm buffers, no counters
  };
  BrainEncoder& model_;
  std::vector<Twin> twins_;
  std::unique_ptr<bla::lm::ThreadPool> pool_;  // null with one replica
};

// Replicas a training run uses by default for `threads` LibTorch threads: one per thread,
// except one for the families with dropout (the transformers, EEG-Inception's --dropout) or
// with torch's BatchNorm (CNN, Sub-CNN, EEG-Inception's Direct reference path). Dropout draws from torch's one generator, so
// replicas would make a run depend on thread timing; BatchNorm over half batches trained
// worse (EEG-Inception's recipe, before its layers shared the batch statistics, scored lower
// with two replicas on 8 of 9 subjects: mean 0.648 against 0.676 with one).
int default_replicas(const BrainEncoder& model, int threads);

}  // namespace bla::train
