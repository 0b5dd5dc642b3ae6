#include "train_util.h"

#include <cstdio>
#include <string>

namespace bla::train::detail {

void draw_progress(int epoch, int epochs, std::size_t done, std::size_t total, double loss) {
  const int width = 30;
  const int filled = total ? static_cast<int>(width * done / total) : width;
  std::string bar(static_cast<std::size_t>(filled), '#');
  bar.resize(width, '.');
  std::fprintf(stderr, "\r  epoch %3d/%d [%s] %5zu/%zu  loss %.4f", epoch, epochs, bar.c_str(), done, total, loss);
  std::fflush(stderr);
}

std::vector<torch::Tensor> snapshot(torch::nn::Module& m) {
  std::vector<torch::Tensor> out;
  for (const auto& p : m.parameters()) out.push_back(p.detach().clone());
  for (const auto& b : m.buffers()) out.push_back(b.detach().clone());
  return out;
}

void restore(torch::nn::Module& m, const std::vector<torch::Tensor>& state) {
  torch::NoGradGuard no_grad;
  std::size_t i = 0;
  for (auto& p : m.parameters()) p.copy_(state[i++]);
  for (auto& b : m.buffers()) b.copy_(state[i++]);
}

bool is_batch_counter(const std::string& buffer_name) {
  const std::string suffix = "num_batches_tracked";
  return buffer_name.size() >= suffix.size() &&
         buffer_name.compare(buffer_name.size() - suffix.size(), suffix.size(), suffix) == 0;
}

}  // namespace bla::train::detail
