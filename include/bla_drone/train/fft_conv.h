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

// x (N, I, T); weights[k] (O_k, I, K_k), biases[k] (O_k) or undefined -> (N, sum O_k, T):
// concat_k conv1d(x, weights[k], biases[k], padding='same') in PyTorch's convention
// (cross-correlation, left padding floor((K-1)/2)). Any floating dtype; differentiable in
// x, weights and biases.
torch::Tensor same_conv_bank_spectral(const torch::Tensor& x, const std::vector<torch::Tensor>& weights,
                                 const std::vector<torch::Tensor>& biases);

// MaxPool1d(k, stride 1, padding (k-1)/2) with -inf padding, for odd k: (..., T) -> (..., T),
// from about 2 log2(k) elementwise maxima instead of LibTorch's CPU pooling loop (which is
// the slowest step of EEG-Inception's training otherwise). Differentiable; the gradient
// goes to the maximum as in max-pooling (ties, which continuous signals do not have, split
// it).
torch::Tensor sliding_max_same(const torch::Tensor& x, std::int64_t k);

}  // namespace bla::train
