// BatchNorm + ReLU in one autograd function, with batch statistics shared by in-process
// replicas (replicas.h): each replica normalises its share of a batch with the statistics of
// the whole batch, so that replicas compute exactly the function one model computes on the
// whole batch (the gradient too), whatever the share.
//
// How a replica finds its group: EncoderReplicas runs each replica inside a ReplicaScope on
// its thread; batch_norm_relu in training mode reads the thread's scope and all-reduces its
// per-channel sums with the other replicas (forward: sum x and sum x^2; backward: the sums
// of the gradient and of the gradient times x-hat). Without a scope (one model) the
// statistics are the rows' own, as torch's BatchNorm computes them.
#pragma once

#include <torch/torch.h>

#include <condition_variable>
#include <cstdint>
#include <map>
#include <mutex>
#include <stdexcept>
#include <vector>

namespace bla::train {

// Thrown to the replicas still waiting in an all-reduce when another replica has failed.
struct ReplicaAborted : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Sums vectors over `parties` threads: each call names a key, every party makes the calls
// of the same keys (in any order), and a call returns once every party has contributed to
// its key. The sum is taken in party order, so a result does not depend on arrival order.
class ReplicaAllReduce {
 public:
  explicit ReplicaAllReduce(int parties);  // std::invalid_argument for parties < 1

  int parties() const { return parties_; }
  // values (n) of party `party` in [0, parties) -> the sum over the parties, in place.
  // Throws ReplicaAborted once abort() was called; std::invalid_argument when two parties
  // give the same key different lengths or a party contributes twice.
  void sum(std::uint64_t key, int party, double* values, std::size_t n);
  // A party failed: every waiting and later call throws ReplicaAborted.
  void abort();

 private:
  struct Slot {
    std::vector<std::vector<double>> contributions;  // per party
    std::vector<double> total;
    int arrived = 0, collected = 0;
  };
  int parties_;
  std::mutex mutex_;
  std::condition_variable done_;
  std::map<std::uint64_t, Slot> slots_;
  bool aborted_ = false;
};

// Makes `group` the current thread's replica group, as party `party`, for its lifetime;
// batch_norm_relu calls inside it are numbered in order, so that the same layer of every
// replica meets under the same key. Scopes do not nest.
class ReplicaScope {
 public:
  ReplicaScope(ReplicaAllReduce& group, int party);
  ~ReplicaScope();
  ReplicaScope(const ReplicaScope&) = delete;
  ReplicaScope& operator=(const ReplicaScope&) = delete;
};

// ReLU(BatchNorm(x)) of the channels-last rows x = [parts_0 | parts_1 | ...] (R, C_0 + C_1 +
// ...), the parts concatenated along the channels without a copy; returns (R, C). In
// training mode it normalises with the batch statistics (the group's, inside a
// ReplicaScope) and updates bn's running mean and unbiased variance with its momentum and
// counter, as torch's BatchNorm1d does; in eval mode it uses the running statistics.
// Differentiable in the parts and in bn's weight and bias.
torch::Tensor batch_norm_relu(const std::vector<torch::Tensor>& parts, torch::nn::BatchNorm1dImpl& bn);

}  // namespace bla::train
