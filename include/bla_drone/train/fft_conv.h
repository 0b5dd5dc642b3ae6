// A bank of 'same' 1-D convolutions that share one input, computed as one product in the
// frequency domain. LibTorch's CPU Conv1d runs long kernels (EEG-Inception's 25..175 taps
// on 175-sample patches) as direct loops; here the input and output go through real FFTs,
// the kernels through a DFT matrix product, and the cost per frequency bin is one small
// matrix product. Autograd carries the gradients through, so training uses the same parameters
// (the Conv1d modules' weight and bias) at a fraction of the time.
#pragma once

#include <torch/torch.h>

#include <vector>

namespace bla::train {

// The smallest length >= n whose prime factors are 2, 3 and 5 (fast FFT sizes).
std::int64_t fft_friendly_length(std::int64_t n);

// DFT length for 'same' convolutions of these kernel lengths on `samples`-long inputs with
// no circular wrap-around: samples + max(left, right) padding, at least the longest kernel.
std::int64_t same_conv_length(std::int64_t samples, const std::vector<std::int64_t>& kernel_sizes);

// The forms the trainer's EEG-Inception runs on are channels-last: x (N, T, C), time on dim 1
// and the channels contiguous, so that every 1x1 convolution around them is one matrix
// product. Any floating dtype; differentiable.
//
// same_conv_bank_channels_last: x (N, T, I); weights[k] (O_k, I, K_k), biases[k] (O_k) or
// undefined -> (N, T, sum O_k): concat_k conv1d(x^T, weights[k], biases[k], padding='same')^T
// in PyTorch's convention (cross-correlation, left padding floor((K-1)/2)). The FFTs run along
// dim 1 across the contiguous channels, and the per-frequency products read the transform in
// place (complex parts interleaved), so no operand is transposed in memory.
torch::Tensor same_conv_bank_channels_last(const torch::Tensor& x, const std::vector<torch::Tensor>& weights,
                                           const std::vector<torch::Tensor>& biases);
// sliding_max_channels_last: (N, T, C) -> (N, T, C), MaxPool1d(k, stride 1, padding (k-1)/2)
// with -inf padding along dim 1, for odd k, all channels at once (LibTorch's CPU pooling loop
// is the slowest step of EEG-Inception's training otherwise). Its backward adds each
// gradient to its window's first maximum, as max-pooling does.
torch::Tensor sliding_max_channels_last(const torch::Tensor& x, std::int64_t k);

}  // namespace bla::train
