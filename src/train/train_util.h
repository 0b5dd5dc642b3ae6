// Pieces both trainers use (src/train only): the progress bar and the snapshot of a
// module's state that keeps the best epoch's weights.
#pragma once

#include <torch/torch.h>

#include <cstddef>
#include <string>
#include <vector>

namespace bla::train::detail {

// "\r  epoch   3/30 [#########.....] 1234/2008  loss 0.7341" on stderr.
void draw_progress(int epoch, int epochs, std::size_t done, std::size_t total, double loss);

// Parameters and buffers of `m` (cloned), and the reverse.
std::vector<torch::Tensor> snapshot(torch::nn::Module& m);
void restore(torch::nn::Module& m, const std::vector<torch::Tensor>& state);

// True for BatchNorm's num_batches_tracked counters, the buffers that are not model state
// to export, load or average.
bool is_batch_counter(const std::string& buffer_name);

}  // namespace bla::train::detail
