// Data-parallel training across processes and machines with LibTorch's c10d over Gloo (TCP):
// every process holds the whole model, takes its share of each global batch, and the
// gradients are summed across processes before each optimizer step, so N processes follow
// the same trajectory as one process with the same global batch (within floating-point
// tolerance; BatchNorm statistics are per process, as in DDP without SyncBatchNorm).
#pragma once

#include <torch/torch.h>

#include <memory>
#include <string>
#include <vector>

namespace bla::train {

struct DistributedOptions {
  int world_size = 1;
  int rank = 0;
  std::string master_addr = "127.0.0.1";
  int master_port = 29500;
  int timeout_seconds = 300;  // for the rendezvous and each collective
};

class DataParallel {
 public:
  // world_size 1: a no-op group (no sockets). Otherwise rank 0 hosts the TCP store at
  // master_addr:master_port and every rank connects; throws std::runtime_error naming the
  // address on failure and std::invalid_argument for a bad rank / world size.
  explicit DataParallel(const DistributedOptions& options = {});
  ~DataParallel();

  int rank() const { return options_.rank; }
  int world_size() const { return options_.world_size; }
  bool active() const { return options_.world_size > 1; }

  // Sums the gradients of `parameters` over all processes (one flattened buffer).
  void allreduce_gradients(const std::vector<torch::Tensor>& parameters);
  // Copies rank 0's parameters and buffers to every process (same start everywhere).
  void broadcast_module(torch::nn::Module& module);
  // Sum over processes.
  double allreduce_sum(double value);

  // Positions of a global batch [0, n) this rank handles: rank, rank + world, ...
  std::vector<std::size_t> shard(std::size_t n) const;

 private:
  struct Impl;
  DistributedOptions options_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace bla::train
