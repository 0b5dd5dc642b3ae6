// 'Same' convolution banks as frequency-domain products (see fft_conv.h).
//
// For a kernel w of length K with left padding l = (K-1)/2 and right padding r = K-1-l,
// PyTorch's 'same' convolution is y[t] = sum_j w[j] x[t + j - l]. Writing the kernel into a
// buffer of length L at positions (j - l) mod L makes this the circular cross-correlation
// c[t] = sum_m wbuf[m] x[(t + m) mod L] of the zero-padded input, whose DFT is
// X[f] conj(Wbuf[f]) = X[f] V[f] with V[f] = sum_j w[j] exp(+2 pi i f (j - l) / L). For t < T the indices t + j - l stay in [-l, T - 1 + r]; with
// L >= T + max(l, r) the wrapped ones land in the zero padding, so c[t] = y[t] exactly.
#include "bla_drone/train/fft_conv.h"

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <functional>
#include <limits>
#include <map>
#include <stdexcept>
#include <string>

namespace bla::train {

torch::Tensor sliding_max_same(const torch::Tensor& x, std::int64_t k) {
  TORCH_CHECK(k >= 1 && k % 2 == 1, "sliding_max_same: the window must be odd, got ", k);
  if (k == 1) return x;
  const std::int64_t T = x.size(-1), pad = (k - 1) / 2;
  const double neg_inf = -std::numeric_limits<double>::infinity();
  // (..., T + k - 1): the -inf padding never wins, as in MaxPool1d.
  const torch::Tensor padded = torch::constant_pad_nd(x, {pad, pad}, neg_inf);
  // (..., T) index into padded of each window's maximum, from a monotonic queue per row
  // (O(T) per row; LibTorch's pooling and argmax over unfolded windows are both far slower).
  const torch::Tensor values = padded.detach().contiguous();
  torch::Tensor where_max = torch::empty(x.sizes(), torch::kInt64);
  const std::int64_t rows = values.numel() / values.size(-1), Lp = values.size(-1);
  std::int64_t* out = where_max.data_ptr<std::int64_t>();
  AT_DISPATCH_FLOATING_TYPES(values.scalar_type(), "sliding_max_same", [&] {
    const scalar_t* v = values.data_ptr<scalar_t>();
    at::parallel_for(0, rows, 16, [&](std::int64_t begin, std::int64_t end) {
      std::vector<std::int64_t> queue(static_cast<std::size_t>(Lp));
      for (std::int64_t r = begin; r < end; ++r) {
        const scalar_t* row = v + r * Lp;
        std::int64_t head = 0, tail = 0;  // queue[head..tail): indices, values decreasing
        for (std::int64_t i = 0; i < Lp; ++i) {
          // Strict '<' keeps the earlier of equal values: the first maximum, as MaxPool1d.
          while (tail > head && row[queue[static_cast<std::size_t>(tail - 1)]] < row[i]) --tail;
          queue[static_cast<std::size_t>(tail++)] = i;
          const std::int64_t t = i - (k - 1);  // window [t, t + k) complete
          if (t < 0) continue;
          while (queue[static_cast<std::size_t>(head)] < t) ++head;
          out[r * T + t] = queue[static_cast<std::size_t>(head)];
        }
      }
    });
  });
  // One gather: its gradient is a single scatter-add to the winners.
  return padded.gather(-1, where_max);
}

std::int64_t fft_friendly_length(std::int64_t n) {
  for (std::int64_t m = std::max<std::int64_t>(n, 1);; ++m) {
    std::int64_t r = m;
    for (std::int64_t p : {2, 3, 5})
      while (r % p == 0) r /= p;
    if (r == 1) return m;
  }
}

std::int64_t same_conv_length(std::int64_t samples, const std::vector<std::int64_t>& kernel_sizes) {
  std::int64_t need = samples;
  for (std::int64_t k : kernel_sizes) {
    const std::int64_t left = (k - 1) / 2, right = k - 1 - left;
    need = std::max({need, samples + std::max(left, right), k});
  }
  return need;
}

namespace {

constexpr double kTwoPi = 6.283185307179586476925286766559;

// (K, 2 Fq): [Re | Im] of V[f] = sum_j w[j] exp(+2 pi i f (j - left) / L) for a 'same'
// kernel of length K: with it y = IDFT(X V) is the 'same' cross-correlation.
torch::Tensor kernel_dft(std::int64_t K, std::int64_t L, const torch::TensorOptions& o) {
  const std::int64_t Fq = L / 2 + 1, left = (K - 1) / 2;
  auto d = torch::empty({K, 2 * Fq}, torch::kFloat64);
  auto a = d.accessor<double, 2>();
  for (std::int64_t j = 0; j < K; ++j)
    for (std::int64_t f = 0; f < Fq; ++f) {
      const std::int64_t m = ((f * (j - left)) % L + L) % L;
      const double angle = kTwoPi * static_cast<double>(m) / static_cast<double>(L);
      a[j][f] = std::cos(angle);
      a[j][Fq + f] = std::sin(angle);
    }
  return d.to(o);
}

// The DFT matrices are fixed per (sizes, dtype): built once per thread and reused.
const torch::Tensor& cached(const std::string& key, const std::function<torch::Tensor()>& make) {
  thread_local std::map<std::string, torch::Tensor> cache;
  auto it = cache.find(key);
  if (it == cache.end()) it = cache.emplace(key, make()).first;
  return it->second;
}

}  // namespace

torch::Tensor same_conv_bank_spectral(const torch::Tensor& x, const std::vector<torch::Tensor>& weights,
                                 const std::vector<torch::Tensor>& biases) {
  TORCH_CHECK(x.dim() == 3, "same_conv_bank_spectral: x must be (N, I, T), got ", x.sizes());
  TORCH_CHECK(!weights.empty(), "same_conv_bank_spectral: no kernels");
  TORCH_CHECK(biases.empty() || biases.size() == weights.size(), "same_conv_bank_spectral: one bias per kernel");
  const std::int64_t N = x.size(0), I = x.size(1), T = x.size(2);
  std::vector<std::int64_t> lengths;
  for (const auto& w : weights) {
    TORCH_CHECK(w.dim() == 3 && w.size(1) == I, "same_conv_bank_spectral: kernels must be (O, ", I, ", K), got ", w.sizes());
    lengths.push_back(w.size(2));
  }
  // The input goes through rfft and the output through irfft (L FFT-friendly); the kernels,
  // mostly zeros in an L-long buffer, are transformed by a (K, 2Fq) DFT matrix product.
  const std::int64_t L = fft_friendly_length(same_conv_length(T, lengths)), Fq = L / 2 + 1;
  const auto opts = x.options().requires_grad(false);
  const std::string tag = std::string(c10::toString(x.scalar_type())) + "/" + std::to_string(T) + "/" + std::to_string(L);
  // Kernel spectra V (O, I, 2Fq), all kernels stacked on O.
  std::vector<torch::Tensor> spectra;
  for (const auto& w : weights) {
    const std::int64_t K = w.size(2);
    const torch::Tensor& dk = cached("k" + tag + "/" + std::to_string(K), [&] { return kernel_dft(K, L, opts); });
    spectra.push_back(torch::matmul(w, dk));  // (O_k, I, 2Fq)
  }
  const torch::Tensor v = torch::cat(spectra, 0);  // (O, I, 2Fq)
  const std::int64_t O = v.size(0);
  const torch::Tensor vr = v.narrow(2, 0, Fq).permute({2, 1, 0}), vi = v.narrow(2, Fq, Fq).permute({2, 1, 0});  // (Fq, I, O)
  // [Yr | Yi] = [Xr | Xi] [[Vr, Vi], [-Vi, Vr]]: the complex product X V per frequency.
  const torch::Tensor m = torch::cat({torch::cat({vr, vi}, 2), torch::cat({-vi, vr}, 2)}, 1);  // (Fq, 2I, 2O)
  const torch::Tensor xr = torch::view_as_real(torch::fft::rfft(x, L, 2));  // (N, I, Fq, 2), zero-padded to L
  const torch::Tensor x2 = xr.permute({2, 0, 3, 1}).reshape({Fq, N, 2 * I});   // (Fq, N, [Xr | Xi])
  const torch::Tensor y2 = torch::bmm(x2, m);                                          // (Fq, N, [Yr | Yi])
  const torch::Tensor yf = torch::view_as_complex(y2.view({Fq, N, 2, O}).permute({1, 3, 0, 2}).contiguous());  // (N, O, Fq)
  torch::Tensor y = torch::fft::irfft(yf, L, 2).narrow(2, 0, T);                       // (N, O, T)
  if (!biases.empty()) {
    std::vector<torch::Tensor> b;
    for (std::size_t k = 0; k < weights.size(); ++k)
      b.push_back(biases[k].defined() ? biases[k] : torch::zeros({weights[k].size(0)}, weights[k].options()));
    y = y + torch::cat(b, 0).view({1, -1, 1});
  }
  return y;
}

}  // namespace bla::train
