#include "bla_drone/train/distributed.h"

#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <chrono>
#include <stdexcept>

namespace bla::train {

struct DataParallel::Impl {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group;
};

DataParallel::DataParallel(const DistributedOptions& options) : options_(options) {
  if (options.world_size < 1) throw std::invalid_argument("world size must be >= 1");
  if (options.rank < 0 || options.rank >= options.world_size)
    throw std::invalid_argument("rank " + std::to_string(options.rank) + " outside [0, " +
                                std::to_string(options.world_size) + ")");
  if (options.world_size == 1) return;
  if (options.master_port < 1 || options.master_port > 65535)
    throw std::invalid_argument("master port " + std::to_string(options.master_port) + " outside 1..65535");
  impl_ = std::make_unique<Impl>();
  const std::string where = options.master_addr + ":" + std::to_string(options.master_port);
  try {
    c10d::TCPStoreOptions store_options;
    store_options.port = static_cast<std::uint16_t>(options.master_port);
    store_options.isServer = options.rank == 0;
    store_options.numWorkers = static_cast<std::size_t>(options.world_size);
    store_options.waitWorkers = true;
    store_options.timeout = std::chrono::seconds(options.timeout_seconds);
    impl_->store = c10::make_intrusive<c10d::TCPStore>(options.master_addr, store_options);
    auto group_options = c10d::ProcessGroupGloo::Options::create();
    group_options->timeout = std::chrono::seconds(options.timeout_seconds);
    // The interface that reaches the master; loopback for a single machine.
    group_options->devices.push_back(
        c10d::ProcessGroupGloo::createDeviceForHostname(options.master_addr));
    impl_->group = c10::make_intrusive<c10d::ProcessGroupGloo>(impl_->store, options.rank,
                                                                options.world_size, group_options);
  } catch (const std::exception& e) {
    throw std::runtime_error("data-parallel rendezvous at " + where + " (rank " +
                             std::to_string(options.rank) + " of " + std::to_string(options.world_size) +
                             ") failed: " + e.what());
  }
}

DataParallel::~DataParallel() = default;

void DataParallel::allreduce_gradients(const std::vector<torch::Tensor>& parameters) {
  if (!active()) return;
  std::vector<torch::Tensor> grads;
  for (const auto& p : parameters)
    grads.push_back(p.grad().defined() ? p.grad().reshape({-1}) : torch::zeros({p.numel()}, p.options()));
  std::vector<torch::Tensor> flat{torch::cat(grads)};  // one message per step
  impl_->group->allreduce(flat)->wait();
  std::int64_t offset = 0;
  torch::NoGradGuard no_grad;
  for (const auto& p : parameters) {
    const auto n = p.numel();
    const auto summed = flat[0].slice(0, offset, offset + n).view_as(p);
    // A rank whose share of a short last batch was empty has no gradient yet: take the sum.
    if (p.grad().defined())
      p.mutable_grad().copy_(summed);
    else
      p.mutable_grad() = summed.clone();
    offset += n;
  }
}

void DataParallel::broadcast_module(torch::nn::Module& module) {
  if (!active()) return;
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> tensors;
  for (auto& p : module.parameters()) tensors.push_back(p);
  for (auto& b : module.buffers()) tensors.push_back(b);
  for (auto& t : tensors) {
    std::vector<torch::Tensor> one{t};
    impl_->group->broadcast(one)->wait();
  }
}

double DataParallel::allreduce_sum(double value) {
  if (!active()) return value;
  std::vector<torch::Tensor> t{torch::tensor({value}, torch::kFloat64)};
  impl_->group->allreduce(t)->wait();
  return t[0].item<double>();
}

std::vector<std::size_t> DataParallel::shard(std::size_t n) const {
  std::vector<std::size_t> out;
  for (std::size_t i = static_cast<std::size_t>(options_.rank); i < n;
       i += static_cast<std::size_t>(options_.world_size))
    out.push_back(i);
  return out;
}

}  // namespace bla::train
