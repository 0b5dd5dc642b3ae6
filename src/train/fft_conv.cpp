// 'Same' convolution banks as frequency-domain products and the sliding maximum, channels-last
// (see fft_conv.h).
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

#include <Eigen/Core>

#include <algorithm>
#include <functional>
#include <limits>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

namespace bla::train {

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

namespace {

struct BankSizes {
  std::int64_t L = 0, Fq = 0;  // DFT length, rfft bins
  std::string tag;             // dtype / samples / L: the key of the cached DFT matrices
};

BankSizes bank_sizes(const torch::Tensor& x, std::int64_t samples, std::int64_t in_channels,
                     const std::vector<torch::Tensor>& weights, const std::vector<torch::Tensor>& biases,
                     const char* what) {
  TORCH_CHECK(x.dim() == 3, what, ": x must be 3-D, got ", x.sizes());
  TORCH_CHECK(!weights.empty(), what, ": no kernels");
  TORCH_CHECK(biases.empty() || biases.size() == weights.size(), what, ": one bias per kernel");
  std::vector<std::int64_t> lengths;
  for (const auto& w : weights) {
    TORCH_CHECK(w.dim() == 3 && w.size(1) == in_channels, what, ": kernels must be (O, ", in_channels, ", K), got ",
                w.sizes());
    lengths.push_back(w.size(2));
  }
  BankSizes s;
  s.L = fft_friendly_length(same_conv_length(samples, lengths));
  s.Fq = s.L / 2 + 1;
  s.tag = std::string(c10::toString(x.scalar_type())) + "/" + std::to_string(samples) + "/" + std::to_string(s.L);
  return s;
}

// (O, I, 2 Fq) kernel spectra [Re | Im] of every kernel, stacked on O. The kernels, mostly
// zeros in an L-long buffer, are transformed by a (K, 2 Fq) DFT matrix product.
torch::Tensor kernel_spectra(const std::vector<torch::Tensor>& weights, const BankSizes& s,
                             const torch::TensorOptions& opts) {
  std::vector<torch::Tensor> spectra;
  for (const auto& w : weights) {
    const std::int64_t K = w.size(2);
    const torch::Tensor& dk = cached("k" + s.tag + "/" + std::to_string(K), [&] { return kernel_dft(K, s.L, opts); });
    spectra.push_back(torch::matmul(w, dk));  // (O_k, I, 2Fq)
  }
  return torch::cat(spectra, 0);
}

// (sum O_k) biases, zeros for the kernels without one; undefined when none has any.
torch::Tensor bank_bias(const std::vector<torch::Tensor>& weights, const std::vector<torch::Tensor>& biases) {
  if (biases.empty()) return {};
  std::vector<torch::Tensor> b;
  for (std::size_t k = 0; k < weights.size(); ++k)
    b.push_back(biases[k].defined() ? biases[k] : torch::zeros({weights[k].size(0)}, weights[k].options()));
  return torch::cat(b, 0);
}

}  // namespace

namespace {

// Y_f = X_f M_f for every frequency f, where X_f is row f of each of the N sequences of
// a (N, Fq, A) tensor and M_f a (A, B) matrix: out (N, Fq, B). transpose_m uses M_f^T
// (M then (Fq, B, A)). Rows are read and written in place through strides, frequencies
// in parallel.
template <typename scalar_t>
void per_frequency_product(const torch::Tensor& x, const torch::Tensor& m, bool transpose_m, torch::Tensor& out) {
  using Mat = Eigen::Matrix<scalar_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  using Strided = Eigen::Map<const Mat, 0, Eigen::OuterStride<>>;
  using StridedOut = Eigen::Map<Mat, 0, Eigen::OuterStride<>>;
  const std::int64_t N = x.size(0), Fq = x.size(1), A = x.size(2), B = out.size(2);
  const scalar_t* xp = x.data_ptr<scalar_t>();
  const scalar_t* mp = m.data_ptr<scalar_t>();
  scalar_t* op = out.data_ptr<scalar_t>();
  at::parallel_for(0, Fq, 1, [&](std::int64_t begin, std::int64_t end) {
    for (std::int64_t f = begin; f < end; ++f) {
      const Strided xf(xp + f * A, N, A, Eigen::OuterStride<>(Fq * A));
      StridedOut of(op + f * B, N, B, Eigen::OuterStride<>(Fq * B));
      if (transpose_m) {
        const Eigen::Map<const Mat> mf(mp + f * A * B, B, A);
        of.noalias() = xf * mf.transpose();
      } else {
        const Eigen::Map<const Mat> mf(mp + f * A * B, A, B);
        of.noalias() = xf * mf;
      }
    }
  });
}

// G_f = w_f X_f^T Y_f: (Fq, A, B) from x (N, Fq, A) and y (N, Fq, B); w_f = 2 / L for the
// bins an rfft stores once for two (1 < f < L/2), 1 / L for DC and Nyquist.
template <typename scalar_t>
void per_frequency_outer(const torch::Tensor& x, const torch::Tensor& y, std::int64_t L, torch::Tensor& out) {
  using Mat = Eigen::Matrix<scalar_t, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  using Strided = Eigen::Map<const Mat, 0, Eigen::OuterStride<>>;
  const std::int64_t N = x.size(0), Fq = x.size(1), A = x.size(2), B = y.size(2);
  const scalar_t* xp = x.data_ptr<scalar_t>();
  const scalar_t* yp = y.data_ptr<scalar_t>();
  scalar_t* op = out.data_ptr<scalar_t>();
  at::parallel_for(0, Fq, 1, [&](std::int64_t begin, std::int64_t end) {
    for (std::int64_t f = begin; f < end; ++f) {
      const Strided xf(xp + f * A, N, A, Eigen::OuterStride<>(Fq * A));
      const Strided yf(yp + f * B, N, B, Eigen::OuterStride<>(Fq * B));
      Eigen::Map<Mat> of(op + f * A * B, A, B);
      const bool once = f == 0 || 2 * f == L;
      of.noalias() = (static_cast<scalar_t>(once ? 1.0 : 2.0) / static_cast<scalar_t>(L)) * (xf.transpose() * yf);
    }
  });
}

// The complex product Y = X V per frequency in real arithmetic on the parts interleaved as
// view_as_real lays them out: rows (i, re | im) of X, columns (o, re | im) of Y, so
// (xr, xi) -> (xr vr - xi vi, xr vi + xi vr) is the real matrix
//   M_f[(i, re), (o, re)] = vr   M_f[(i, re), (o, im)] = vi
//   M_f[(i, im), (o, re)] = -vi  M_f[(i, im), (o, im)] = vr.
// interleaved_product_matrix: v (O, I, 2 Fq) [Re | Im] -> M (Fq, 2I, 2O);
// kernel_spectra_gradient: gM -> gv, the adjoint (gvr = g[re,re] + g[im,im],
// gvi = g[re,im] - g[im,re]). One pass each, without autograd's copies.
template <typename scalar_t>
void interleaved_product_matrix(const torch::Tensor& v, torch::Tensor& m) {
  const std::int64_t O = v.size(0), I = v.size(1), Fq = v.size(2) / 2;
  const scalar_t* vp = v.data_ptr<scalar_t>();
  scalar_t* mp = m.data_ptr<scalar_t>();
  for (std::int64_t f = 0; f < Fq; ++f)
    for (std::int64_t i = 0; i < I; ++i) {
      scalar_t* re_row = mp + (f * 2 * I + 2 * i) * 2 * O;  // row (i, re)
      scalar_t* im_row = re_row + 2 * O;                    // row (i, im)
      for (std::int64_t o = 0; o < O; ++o) {
        const scalar_t vr = vp[(o * I + i) * 2 * Fq + f], vi = vp[(o * I + i) * 2 * Fq + Fq + f];
        re_row[2 * o] = vr;
        re_row[2 * o + 1] = vi;
        im_row[2 * o] = -vi;
        im_row[2 * o + 1] = vr;
      }
    }
}

template <typename scalar_t>
void kernel_spectra_gradient(const torch::Tensor& gm, torch::Tensor& gv) {
  const std::int64_t O = gv.size(0), I = gv.size(1), Fq = gv.size(2) / 2;
  const scalar_t* g = gm.data_ptr<scalar_t>();
  scalar_t* out = gv.data_ptr<scalar_t>();
  for (std::int64_t f = 0; f < Fq; ++f)
    for (std::int64_t i = 0; i < I; ++i) {
      const scalar_t* re_row = g + (f * 2 * I + 2 * i) * 2 * O;
      const scalar_t* im_row = re_row + 2 * O;
      for (std::int64_t o = 0; o < O; ++o) {
        out[(o * I + i) * 2 * Fq + f] = re_row[2 * o] + im_row[2 * o + 1];
        out[(o * I + i) * 2 * Fq + Fq + f] = re_row[2 * o + 1] - im_row[2 * o];
      }
    }
}

// y = irfft(rfft(x, L) * V, L)[:T] along dim 1 of x (N, T, I) for the kernel spectra v
// (O, I, 2 Fq) [Re | Im]: (N, T, O). The per-frequency products run on the interleaved
// parts (M above). The backward needs no autograd of the FFTs: with G = rfft(gy, L) (gy
// zero past T),
//   gx = irfft(G M^T, L)[:T]   (the DFT weights of the two transforms cancel), and
//   gM_f = w_f X_f^T G_f       (w_f as in per_frequency_outer), folded into gv,
// which test_torch_fft_conv checks against the direct convolution's gradients.
struct SpectralProduct : torch::autograd::Function<SpectralProduct> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x, const torch::Tensor& v,
                               std::int64_t L) {
    const std::int64_t N = x.size(0), T = x.size(1), I = x.size(2), Fq = v.size(2) / 2, O = v.size(0);
    const torch::Tensor xf = torch::view_as_real(torch::fft::rfft(x, L, 1)).reshape({N, Fq, 2 * I}).contiguous();
    const torch::Tensor vc = v.contiguous();
    torch::Tensor mc = torch::empty({Fq, 2 * I, 2 * O}, x.options());
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "spectral_matrix", [&] { interleaved_product_matrix<scalar_t>(vc, mc); });
    torch::Tensor yf = torch::empty({N, Fq, 2 * O}, x.options());
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "spectral_product", [&] {
      per_frequency_product<scalar_t>(xf, mc, false, yf);
    });
    ctx->save_for_backward({xf, mc});
    ctx->saved_data["L"] = L;
    ctx->saved_data["T"] = T;
    return torch::fft::irfft(torch::view_as_complex(yf.view({N, Fq, O, 2})), L, 1).narrow(1, 0, T);
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const torch::Tensor& xf = saved[0];  // (N, Fq, 2I)
    const torch::Tensor& m = saved[1];   // (Fq, 2I, 2O)
    const std::int64_t L = ctx->saved_data["L"].toInt(), T = ctx->saved_data["T"].toInt();
    const std::int64_t N = xf.size(0), Fq = xf.size(1), I = xf.size(2) / 2, O = m.size(2) / 2;
    const torch::Tensor g = torch::view_as_real(torch::fft::rfft(grads[0], L, 1)).reshape({N, Fq, 2 * O}).contiguous();
    torch::Tensor gxf = torch::empty({N, Fq, 2 * I}, g.options());
    torch::Tensor gm = torch::empty_like(m);
    torch::Tensor gv = torch::empty({O, I, 2 * Fq}, g.options());
    AT_DISPATCH_FLOATING_TYPES(g.scalar_type(), "spectral_product_backward", [&] {
      per_frequency_product<scalar_t>(g, m, true, gxf);
      per_frequency_outer<scalar_t>(xf, g, L, gm);
      kernel_spectra_gradient<scalar_t>(gm, gv);
    });
    torch::Tensor gx = torch::fft::irfft(torch::view_as_complex(gxf.view({N, Fq, I, 2})), L, 1).narrow(1, 0, T);
    return {gx, gv, torch::Tensor()};
  }
};

}  // namespace

torch::Tensor same_conv_bank_channels_last(const torch::Tensor& x, const std::vector<torch::Tensor>& weights,
                                           const std::vector<torch::Tensor>& biases) {
  const BankSizes s = bank_sizes(x, x.dim() == 3 ? x.size(1) : -1, x.dim() == 3 ? x.size(2) : -1, weights, biases,
                                 "same_conv_bank_channels_last");
  const torch::Tensor v = kernel_spectra(weights, s, x.options().requires_grad(false));  // (O, I, 2Fq)
  torch::Tensor y = SpectralProduct::apply(x.contiguous(), v, s.L);  // (N, T, O)
  const torch::Tensor b = bank_bias(weights, biases);
  return b.defined() ? y + b : y;
}

namespace {

// Forward: the maximum of each channel over the window [t - pad, t + pad] clipped to the
// signal (the -inf padding never wins) and where it is; backward: each gradient to its
// window's maximum. (N, T, C) contiguous, the loops run across the contiguous channels.
//
// The forward costs O(T C) whatever k (van Herk / Gil-Werman): on the signal extended by
// pad samples of -inf each side, cut into blocks of k samples, every window [e, e + k) is
// the suffix of one block from e plus the prefix of the next up to e + k - 1, so
//   max = larger of suffix_max[e] and prefix_max[e + k - 1],
// each found in one pass. Ties go to the earlier sample (the suffix part lies to the left,
// and both scans keep the leftmost of equal values): the first maximum, as MaxPool1d.
template <typename scalar_t>
void sliding_max_sequence(const scalar_t* __restrict in, std::int64_t T, std::int64_t C, std::int64_t k,
                          scalar_t* __restrict best, std::int32_t* __restrict at,
                          std::vector<scalar_t>& prefix, std::vector<std::int32_t>& prefix_at,
                          std::vector<scalar_t>& suffix, std::vector<std::int32_t>& suffix_at) {
  const std::int64_t pad = (k - 1) / 2, E = T + 2 * pad;  // extended samples e = t + pad
  prefix.resize(static_cast<std::size_t>(E * C));
  suffix.resize(prefix.size());
  prefix_at.resize(prefix.size());
  suffix_at.resize(prefix.size());
  scalar_t* __restrict pv = prefix.data();
  scalar_t* __restrict sv = suffix.data();
  std::int32_t* __restrict pi = prefix_at.data();
  std::int32_t* __restrict si = suffix_at.data();
  const scalar_t lowest = -std::numeric_limits<scalar_t>::infinity();
  // Sample e of the extended signal: its value (-inf in the padding) and its time index. A
  // padding sample takes the index of the nearest real one, so that even a window of NaNs
  // (no comparison true) points into the signal.
  const auto value = [&](std::int64_t e, std::int64_t c) {
    const std::int64_t t = e - pad;
    return t >= 0 && t < T ? in[t * C + c] : lowest;
  };
  const auto index = [&](std::int64_t e) { return static_cast<std::int32_t>(std::clamp<std::int64_t>(e - pad, 0, T - 1)); };
  for (std::int64_t start = 0; start < E; start += k) {
    const std::int64_t stop = std::min(E, start + k);
    for (std::int64_t c = 0; c < C; ++c) {
      pv[start * C + c] = value(start, c);
      pi[start * C + c] = index(start);
    }
    for (std::int64_t e = start + 1; e < stop; ++e) {
      const bool inside = e - pad >= 0 && e - pad < T;
      const scalar_t* row = in + (inside ? e - pad : 0) * C;
      const std::int32_t te = index(e);
      for (std::int64_t c = 0; c < C; ++c) {
        const scalar_t v = inside ? row[c] : lowest;
        const bool higher = v > pv[(e - 1) * C + c];  // strict: the earlier of equal values stays
        pv[e * C + c] = higher ? v : pv[(e - 1) * C + c];
        pi[e * C + c] = higher ? te : pi[(e - 1) * C + c];
      }
    }
    for (std::int64_t c = 0; c < C; ++c) {
      sv[(stop - 1) * C + c] = value(stop - 1, c);
      si[(stop - 1) * C + c] = index(stop - 1);
    }
    for (std::int64_t e = stop - 2; e >= start; --e) {
      const bool inside = e - pad >= 0 && e - pad < T;
      const scalar_t* row = in + (inside ? e - pad : 0) * C;
      const std::int32_t te = index(e);
      for (std::int64_t c = 0; c < C; ++c) {
        const scalar_t v = inside ? row[c] : lowest;
        const bool keep = v < sv[(e + 1) * C + c];  // '>=' takes the new one: the leftmost of equal values
        sv[e * C + c] = keep ? sv[(e + 1) * C + c] : v;
        si[e * C + c] = keep ? si[(e + 1) * C + c] : te;
      }
    }
  }
  for (std::int64_t t = 0; t < T; ++t) {
    const scalar_t* s = sv + t * C;                // window start e = t
    const scalar_t* p = pv + (t + k - 1) * C;      // window end e = t + k - 1
    const std::int32_t* s_at = si + t * C;
    const std::int32_t* p_at = pi + (t + k - 1) * C;
    for (std::int64_t c = 0; c < C; ++c) {
      const bool right = p[c] > s[c];
      best[t * C + c] = right ? p[c] : s[c];
      at[t * C + c] = right ? p_at[c] : s_at[c];
    }
  }
}

struct SlidingMaxChannelsLast : torch::autograd::Function<SlidingMaxChannelsLast> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& input, std::int64_t k) {
    const torch::Tensor x = input.contiguous();
    const std::int64_t N = x.size(0), T = x.size(1), C = x.size(2);
    torch::Tensor out = torch::empty_like(x);
    torch::Tensor where = torch::empty({N, T, C}, x.options().dtype(torch::kInt32));  // time index of the maximum
    std::int32_t* w = where.data_ptr<std::int32_t>();
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "sliding_max_channels_last", [&] {
      const scalar_t* in = x.data_ptr<scalar_t>();
      scalar_t* o = out.data_ptr<scalar_t>();
      at::parallel_for(0, N, 1, [&](std::int64_t begin, std::int64_t end) {
        std::vector<scalar_t> prefix, suffix;
        std::vector<std::int32_t> prefix_at, suffix_at;
        for (std::int64_t n = begin; n < end; ++n)
          sliding_max_sequence(in + n * T * C, T, C, k, o + n * T * C, w + n * T * C, prefix, prefix_at, suffix,
                               suffix_at);
      });
    });
    ctx->save_for_backward({where});
    return out;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const torch::Tensor where = ctx->get_saved_variables()[0];
    const torch::Tensor g = grads[0].contiguous();
    const std::int64_t N = g.size(0), T = g.size(1), C = g.size(2);
    torch::Tensor gx = torch::zeros_like(g);
    const std::int32_t* w = where.data_ptr<std::int32_t>();
    AT_DISPATCH_FLOATING_TYPES(g.scalar_type(), "sliding_max_channels_last_backward", [&] {
      const scalar_t* gy = g.data_ptr<scalar_t>();
      scalar_t* out = gx.data_ptr<scalar_t>();
      // Windows of one sequence only reach into that sequence: sequences in parallel.
      at::parallel_for(0, N, 1, [&](std::int64_t begin, std::int64_t end) {
        for (std::int64_t n = begin; n < end; ++n)
          for (std::int64_t t = 0; t < T; ++t) {
            const std::int64_t r = (n * T + t) * C;
            for (std::int64_t c = 0; c < C; ++c) out[(n * T + w[r + c]) * C + c] += gy[r + c];
          }
      });
    });
    return {gx, torch::Tensor()};
  }
};

}  // namespace

torch::Tensor sliding_max_channels_last(const torch::Tensor& x, std::int64_t k) {
  TORCH_CHECK(k >= 1 && k % 2 == 1, "sliding_max_channels_last: the window must be odd, got ", k);
  TORCH_CHECK(x.dim() == 3, "sliding_max_channels_last: x must be (N, T, C), got ", x.sizes());
  TORCH_CHECK(x.size(1) < (std::int64_t{1} << 31), "sliding_max_channels_last: too many samples");
  if (k == 1) return x;
  return SlidingMaxChannelsLast::apply(x, k);
}

}  // namespace bla::train
