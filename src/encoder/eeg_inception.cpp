// EEG-Inception inference without LibTorch.
//
// Cost: by direct convolution the five long 'same' convolutions of every module dominate
// (F*F*T*sum(k) = 48*48*175*451 = 182 M multiply-adds per module and patch, 11 GFLOP per
// window). They are done in the frequency domain instead, as matrix products:
//   1. the bottleneck output b (F, T) of every patch is zero-padded to N >= T + max pad and
//      transformed by one real DFT matrix: S = b * D, D (T, 2Kp), K = N/2 + 1 bins
//      (the re parts in columns [0, Kp), the im parts in [Kp, 2Kp), Kp = K rounded up to 8);
//   2. per bin, the spectra of the five kernels (BatchNorm scale folded in, the 'same'
//      offset folded in as a phase) mix the F input spectra into 5F output spectra:
//      Y[o, f] = sum_c W[o, c, f] S[c, f]  (complex, AVX2, register-blocked over patches);
//   3. one inverse real DFT matrix G (2Kp, T) gives the T 'same' outputs: y = Y * G.
// With N = 262 for the paper's kernels the circular convolution equals the linear one on
// the T outputs (no wrap-around reaches them), and a module costs about 20 M multiply-adds
// per patch instead of 182 M. The 1x1 convs, the residuals, the projection and the head are
// plain matrix products (Eigen). BatchNorm and every conv bias are folded at load time.
#include <immintrin.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <exception>
#include <filesystem>
#include <functional>
#include <limits>
#include <mutex>
#include <set>
#include <thread>

#include "bla_drone/encoder/eeg_inception.h"

#include "bla_drone/common/thread_pool.h"
#include "bla_drone/eeg/alignment.h"

namespace bla::encoder {

namespace fs = std::filesystem;

namespace {

using MatD = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MapM = Eigen::Map<RowMatrix>;
using CMapM = Eigen::Map<const RowMatrix>;

constexpr int kMaxWindowsPerChunk = 4;  // windows encoded together (reuses the mixing weights)


struct Module {
  int cin = 0;
  RowMatrix wb;              // bottleneck (F, cin)
  Eigen::VectorXf bb;        // (F)
  std::vector<float> wf;     // kernel spectra [Kp/8][5F][F][8 re | 8 im], BN scale folded
  RowMatrix wp;              // pool conv (F, cin), BN folded
  Eigen::VectorXf bias;      // (6F): folded bias of every output channel, added before ReLU
};

struct Residual {
  RowMatrix w;               // (6F, cin), BN folded
  Eigen::VectorXf b;         // (6F)
};

// y = max over [t - h, t + h] of x, positions outside [0, T) ignored (-inf padding).
// Sliding maximum by doubling: m_q[t] = max x[t, t + q); the window of `size` is
// max(m_q[t], m_q[t + size - q]) with q the largest power of two <= size.
void maxpool_row(const float* x, float* y, int T, int size, float* buf) {
  const int h = size / 2, L = T + 2 * h;
  const float ninf = -std::numeric_limits<float>::infinity();
  std::fill(buf, buf + h, ninf);
  std::copy(x, x + T, buf + h);
  std::fill(buf + h + T, buf + L, ninf);
  int q = 1, len = L;
  while (2 * q <= size) {
    len -= q;
    for (int t = 0; t < len; ++t) buf[t] = std::max(buf[t], buf[t + q]);
    q *= 2;
  }
  const int off = size - q;
  for (int t = 0; t < T; ++t) y[t] = std::max(buf[t], buf[t + off]);
}

// Complex mixing of one block of 8 bins (at column fb of the spectra) for Q patches starting
// at p0 and every output channel. wfb: this block's kernel spectra [outs][F][8 re | 8 im],
// streamed once in order; s: input spectra [(c*P + p)][2Kp] (the block's slice of it stays in
// L1); y: output spectra [(o*P + p)][2Kp].
template <int Q>
void mix_patches(const float* wfb, const float* s, float* y, int F, int P, int Kp, int outs, int fb, int p0) {
  const int stride = 2 * Kp;
  for (int o = 0; o < outs; ++o) {
    const float* wo = wfb + static_cast<std::ptrdiff_t>(o) * F * 16;
    __m256 ar[Q], ai[Q];
    for (int q = 0; q < Q; ++q) ar[q] = ai[q] = _mm256_setzero_ps();
    for (int c = 0; c < F; ++c) {
      const __m256 wr = _mm256_loadu_ps(wo + c * 16), wi = _mm256_loadu_ps(wo + c * 16 + 8);
      const float* sc = s + static_cast<std::ptrdiff_t>(c * P + p0) * stride + fb;
      for (int q = 0; q < Q; ++q) {
        const __m256 sr = _mm256_loadu_ps(sc + q * stride), si = _mm256_loadu_ps(sc + q * stride + Kp);
        ar[q] = _mm256_fmadd_ps(wr, sr, ar[q]);
        ar[q] = _mm256_fnmadd_ps(wi, si, ar[q]);
        ai[q] = _mm256_fmadd_ps(wr, si, ai[q]);
        ai[q] = _mm256_fmadd_ps(wi, sr, ai[q]);
      }
    }
    float* yo = y + static_cast<std::ptrdiff_t>(o * P + p0) * stride + fb;
    for (int q = 0; q < Q; ++q) {
      _mm256_storeu_ps(yo + q * stride, ar[q]);
      _mm256_storeu_ps(yo + q * stride + Kp, ai[q]);
    }
  }
}

void mix_bins(const float* wfb, const float* s, float* y, int F, int P, int Kp, int outs, int fb) {
  int p = 0;
  for (; p + 5 <= P; p += 5) mix_patches<5>(wfb, s, y, F, P, Kp, outs, fb, p);
  switch (P - p) {
    case 4: mix_patches<4>(wfb, s, y, F, P, Kp, outs, fb, p); break;
    case 3: mix_patches<3>(wfb, s, y, F, P, Kp, outs, fb, p); break;
    case 2: mix_patches<2>(wfb, s, y, F, P, Kp, outs, fb, p); break;
    case 1: mix_patches<1>(wfb, s, y, F, P, Kp, outs, fb, p); break;
    default: break;
  }
}

float gelu(float x) { return 0.5f * x * (1.f + std::erf(x * static_cast<float>(M_SQRT1_2))); }

}  // namespace

struct EegInceptionEncoder::Impl {
  EegInceptionConfig cfg;
  // (C, C) spatial input transform, row-major as float, empty when the config has none.
  RowMatrix input_transform;
  void set_input_transform(const Eigen::MatrixXd& a) {
    input_transform = cfg.has_input_transform() ? RowMatrix(a.cast<float>()) : RowMatrix();
  }
  int T = 0, N = 0, K = 0, Kp = 0, F = 0, M = 0, nk = 0;
  RowMatrix dft;     // (T, 2Kp)
  RowMatrix idft;    // (2Kp, T), 1/N and the Hermitian factor 2 folded
  // Even/odd split of the inverse: with R = min(T - 1, N/2) + 1 < T, y[t] = E[t] + O[t] and
  // y[N - t] = E[t] - O[t] (E from the re parts, O from the im parts), so only R of the T
  // columns are computed: 2 x (Kp, R) instead of (2Kp, T), a quarter less work at N = 262.
  int R = 0;
  RowMatrix idft_re, idft_im;  // (Kp, R) each
  std::vector<Module> modules;
  std::vector<Residual> residuals;
  RowMatrix proj;    // (token_dim, 6F)
  Eigen::VectorXf proj_b;
  RowMatrix fc1;     // (hidden, token_dim)
  Eigen::VectorXf fc1_b;
  RowMatrix fc2;     // (classes, patches * hidden)
  Eigen::VectorXf fc2_b;

  mutable std::mutex mu;
  mutable bla::common::ThreadPool team{1};  // the encoder's rows split across threads
  // Workspace for one chunk of windows (sized on first use).
  mutable std::vector<RowMatrix> act;  // 4 x (6F, P*T)
  mutable RowMatrix bott, pooled, spec_in, spec_out;

  void build(const std::function<std::vector<float>(const TensorSpec&)>& get);
  void run_module(const Module& m, const RowMatrix& in, RowMatrix& out, int P) const;
  void encode_chunk(const float* windows, int nw, float* tokens, float* probs, float* logits) const;

  // out.rows [0, rows) = a * b, rows split across the team.
  void gemm(const float* a, std::int64_t rows, std::int64_t inner, const float* b, std::int64_t cols,
            float* out) const {
    team.parallel_for(rows, 1, [&](std::int64_t r0, std::int64_t r1) {
      CMapM A(a + r0 * inner, r1 - r0, inner);
      CMapM B(b, inner, cols);
      MapM C(out + r0 * cols, r1 - r0, cols);
      C.noalias() = A * B;
    });
  }
};

void EegInceptionEncoder::Impl::build(const std::function<std::vector<float>(const TensorSpec&)>& get) {
  T = cfg.patch_samples;
  F = cfg.filters;
  M = cfg.module_channels();
  nk = static_cast<int>(cfg.kernel_sizes.size());
  int max_pad = 0;
  for (int k : cfg.kernel_sizes) max_pad = std::max(max_pad, std::max((k - 1) / 2, k - 1 - (k - 1) / 2));
  // No wrap-around reaches the T wanted outputs when N >= T + max pad (t - m spans
  // [-(T-1), T-1], the kernel offsets [-right, left]). Even N keeps the Nyquist bin real.
  N = T + max_pad;
  if (N % 2) ++N;
  K = N / 2 + 1;
  Kp = (K + 7) / 8 * 8;
  const double two_pi = 2.0 * M_PI;
  std::vector<double> cos_t(N), sin_t(N);
  for (int m = 0; m < N; ++m) {
    cos_t[m] = std::cos(two_pi * m / N);
    sin_t[m] = std::sin(two_pi * m / N);
  }
  auto idx = [&](std::int64_t a) { return static_cast<int>(((a % N) + N) % N); };
  dft = RowMatrix::Zero(T, 2 * Kp);
  idft = RowMatrix::Zero(2 * Kp, T);
  for (int t = 0; t < T; ++t)
    for (int f = 0; f < K; ++f) {
      const int i = idx(static_cast<std::int64_t>(f) * t);
      const double c = (f == 0 || 2 * f == N) ? 1.0 : 2.0;
      dft(t, f) = static_cast<float>(cos_t[i]);
      dft(t, Kp + f) = static_cast<float>(-sin_t[i]);
      idft(f, t) = static_cast<float>(c * cos_t[i] / N);
      idft(Kp + f, t) = static_cast<float>(-c * sin_t[i] / N);
    }

  R = std::min(T - 1, N / 2) + 1;
  if (R < T) {
    idft_re = idft.topRows(Kp).leftCols(R);
    idft_im = idft.bottomRows(Kp).leftCols(R);
  }

  const auto specs = eeg_inception_tensors(cfg);
  std::map<std::string, const TensorSpec*> by_name;
  for (const auto& s : specs) by_name[s.name] = &s;
  auto tensor = [&](const std::string& name) { return get(*by_name.at(name)); };
  auto fold_bn = [&](const std::string& prefix, std::vector<double>& scale, std::vector<double>& shift) {
    const auto g = tensor(prefix + ".weight"), b = tensor(prefix + ".bias");
    const auto mean = tensor(prefix + ".running_mean"), var = tensor(prefix + ".running_var");
    scale.assign(M, 0);
    shift.assign(M, 0);
    for (int o = 0; o < M; ++o) {
      scale[o] = g[o] / std::sqrt(static_cast<double>(var[o]) + cfg.bn_eps);
      shift[o] = b[o] - mean[o] * scale[o];
    }
  };

  modules.clear();
  for (int i = 0; i < cfg.num_modules(); ++i) {
    const std::string p = "inception." + std::to_string(i);
    Module m;
    m.cin = i == 0 ? cfg.in_channels : M;
    std::vector<double> scale, shift;
    fold_bn(p + ".bn", scale, shift);
    m.wb = CMapM(tensor(p + ".bottleneck.weight").data(), F, m.cin);
    m.bb = Eigen::Map<const Eigen::VectorXf>(tensor(p + ".bottleneck.bias").data(), F);
    m.bias.resize(M);
    const int outs = nk * F;
    m.wf.assign(static_cast<std::size_t>(outs) * F * 2 * Kp, 0.f);
    for (int j = 0; j < nk; ++j) {
      const int k = cfg.kernel_sizes[j], left = (k - 1) / 2;
      const auto w = tensor(p + ".convs." + std::to_string(j) + ".weight");  // (F, F, k)
      const auto b = tensor(p + ".convs." + std::to_string(j) + ".bias");
      // E (k, 2K): spectrum of a tap at offset left - i, so that y[t] = sum_i w[i] x[t + i - left].
      MatD E(k, 2 * K);
      for (int i = 0; i < k; ++i)
        for (int f = 0; f < K; ++f) {
          const int a = idx(static_cast<std::int64_t>(f) * (left - i));
          E(i, f) = cos_t[a];
          E(i, K + f) = -sin_t[a];
        }
      const MatD W = Eigen::Map<const RowMatrix>(w.data(), F * F, k).cast<double>();
      const MatD H = W * E;  // (F*F, 2K): row o*F + c
      for (int o = 0; o < F; ++o) {
        const int oc = j * F + o;
        m.bias[oc] = static_cast<float>(scale[oc] * b[o] + shift[oc]);
        for (int c = 0; c < F; ++c)
          for (int f = 0; f < K; ++f) {
            float* dst = m.wf.data() + ((static_cast<std::size_t>(f / 8) * outs + oc) * F + c) * 16 + f % 8;
            dst[0] = static_cast<float>(scale[oc] * H(o * F + c, f));
            dst[8] = static_cast<float>(scale[oc] * H(o * F + c, K + f));
          }
      }
    }
    const auto wp = tensor(p + ".pool_conv.weight");
    const auto bp = tensor(p + ".pool_conv.bias");
    m.wp.resize(F, m.cin);
    for (int o = 0; o < F; ++o) {
      const int oc = nk * F + o;
      for (int c = 0; c < m.cin; ++c) m.wp(o, c) = static_cast<float>(scale[oc] * wp[o * m.cin + c]);
      m.bias[oc] = static_cast<float>(scale[oc] * bp[o] + shift[oc]);
    }
    modules.push_back(std::move(m));
  }
  residuals.clear();
  for (int r = 0; r < cfg.blocks; ++r) {
    const std::string p = "residual." + std::to_string(r);
    const int cin = r == 0 ? cfg.in_channels : M;
    std::vector<double> scale, shift;
    fold_bn(p + ".bn", scale, shift);
    const auto w = tensor(p + ".conv.weight"), b = tensor(p + ".conv.bias");
    Residual res;
    res.w.resize(M, cin);
    res.b.resize(M);
    for (int o = 0; o < M; ++o) {
      for (int c = 0; c < cin; ++c) res.w(o, c) = static_cast<float>(scale[o] * w[o * cin + c]);
      res.b[o] = static_cast<float>(scale[o] * b[o] + shift[o]);
    }
    residuals.push_back(std::move(res));
  }
  proj = CMapM(tensor("proj.weight").data(), cfg.token_dim, M);
  proj_b = Eigen::Map<const Eigen::VectorXf>(tensor("proj.bias").data(), cfg.token_dim);
  fc1 = CMapM(tensor("head.fc1.weight").data(), cfg.head_hidden, cfg.token_dim);
  fc1_b = Eigen::Map<const Eigen::VectorXf>(tensor("head.fc1.bias").data(), cfg.head_hidden);
  fc2 = CMapM(tensor("head.fc2.weight").data(), cfg.num_classes, cfg.patches * cfg.head_hidden);
  fc2_b = Eigen::Map<const Eigen::VectorXf>(tensor("head.fc2.bias").data(), cfg.num_classes);
}

// in (cin, P*T) -> out (6F, P*T), rows = channels, each row P patches of T samples.
void EegInceptionEncoder::Impl::run_module(const Module& m, const RowMatrix& in, RowMatrix& out, int P) const {
  const std::int64_t PT = static_cast<std::int64_t>(P) * T;
  // 1. bottleneck (F, P*T) = wb (F, cin) * in + bb; viewed as (F*P, T) signals.
  gemm(m.wb.data(), F, m.cin, in.data(), PT, bott.data());
  team.parallel_for(F, 1, [&](std::int64_t r0, std::int64_t r1) {
    for (std::int64_t r = r0; r < r1; ++r) bott.row(r).array() += m.bb[r];
  });
  // 2. spectra (F*P, 2Kp) = signals (F*P, T) * dft (T, 2Kp).
  gemm(bott.data(), static_cast<std::int64_t>(F) * P, T, dft.data(), 2 * Kp, spec_in.data());
  // 3. mixing: spec_out (5F*P, 2Kp).
  const int outs = nk * F;
  team.parallel_for(Kp / 8, 1, [&](std::int64_t b0, std::int64_t b1) {
    for (std::int64_t b = b0; b < b1; ++b)
      mix_bins(m.wf.data() + static_cast<std::size_t>(b) * outs * F * 16, spec_in.data(), spec_out.data(), F, P, Kp,
               outs, static_cast<int>(b) * 8);
  });
  // 4. time convs (5F*P, T) = spec_out * idft: the first 5F rows of out, as (5F, P*T).
  const std::int64_t rows = static_cast<std::int64_t>(outs) * P;
  if (R >= T) {
    gemm(spec_out.data(), rows, 2 * Kp, idft.data(), T, out.data());
  } else {
    using StridedMap = Eigen::Map<const RowMatrix, 0, Eigen::OuterStride<>>;
    team.parallel_for(rows, 1, [&](std::int64_t r0, std::int64_t r1) {
      const StridedMap re(spec_out.data() + r0 * 2 * Kp, r1 - r0, Kp, Eigen::OuterStride<>(2 * Kp));
      const StridedMap im(spec_out.data() + r0 * 2 * Kp + Kp, r1 - r0, Kp, Eigen::OuterStride<>(2 * Kp));
      RowMatrix e(r1 - r0, R), od(r1 - r0, R);  // (rows, R)
      e.noalias() = re * idft_re;
      od.noalias() = im * idft_im;
      for (std::int64_t r = r0; r < r1; ++r) {
        float* y = out.data() + r * T;
        const float* er = e.data() + (r - r0) * R;
        const float* orow = od.data() + (r - r0) * R;
        for (int t = 0; t < R; ++t) y[t] = er[t] + orow[t];
        for (int t = R; t < T; ++t) y[t] = er[N - t] - orow[N - t];
      }
    });
  }
  // 5. max-pool of the input per patch, then the pool conv into the last F rows.
  const int ps = cfg.pool_size;
  const std::size_t buf_len = static_cast<std::size_t>(T + ps);
  team.parallel_for(m.cin, 1, [&](std::int64_t c0, std::int64_t c1) {
    std::vector<float> buf(buf_len);
    for (std::int64_t c = c0; c < c1; ++c)
      for (int p = 0; p < P; ++p)
        maxpool_row(in.data() + c * PT + static_cast<std::int64_t>(p) * T,
                    pooled.data() + c * PT + static_cast<std::int64_t>(p) * T, T, ps, buf.data());
  });
  gemm(m.wp.data(), F, m.cin, pooled.data(), PT, out.data() + static_cast<std::int64_t>(outs) * PT);
  // 6. folded BN bias + ReLU on all 6F channels.
  team.parallel_for(M, 1, [&](std::int64_t r0, std::int64_t r1) {
    for (std::int64_t r = r0; r < r1; ++r) out.row(r) = (out.row(r).array() + m.bias[r]).max(0.f);
  });
}

void EegInceptionEncoder::Impl::encode_chunk(const float* windows, int nw, float* tokens, float* probs,
                                             float* logits) const {
  const int C = cfg.in_channels, W = cfg.window_samples();
  const int P = nw * cfg.patches;
  const std::int64_t PT = static_cast<std::int64_t>(P) * T;
  // Workspace: activations (6F, P*T) x 4, bottleneck (F, P*T), pooled (6F, P*T),
  // spectra (F*P, 2Kp) and (5F*P, 2Kp).
  if (act.size() != 4 || act[0].cols() != PT) {
    act.assign(4, RowMatrix(M, PT));
    bott.resize(F, PT);
    pooled.resize(M, PT);
    spec_in.resize(static_cast<std::int64_t>(F) * P, 2 * Kp);
    spec_out.resize(static_cast<std::int64_t>(nk) * F * P, 2 * Kp);
  }
  // Input (C, P*T): column w*W + s is sample s of window w (patch p = s / T).
  RowMatrix x(C, PT);
  for (int w = 0; w < nw; ++w)
    for (int s = 0; s < W; ++s)
      for (int c = 0; c < C; ++c)
        x(c, static_cast<std::int64_t>(w) * W + s) = windows[(static_cast<std::int64_t>(w) * W + s) * C + c];

  const RowMatrix* block_in = &x;
  int block_in_slot = -1;
  for (int r = 0; r < cfg.blocks; ++r) {
    // Ping-pong between two slots that differ from the block input's slot.
    int slots[3], ns = 0;
    for (int s = 0; s < 4 && ns < 3; ++s)
      if (s != block_in_slot) slots[ns++] = s;
    const RowMatrix* cur = block_in;
    int out_slot = slots[0];
    for (int mi = 0; mi < cfg.modules_per_block; ++mi) {
      out_slot = slots[mi % 2];
      run_module(modules[r * cfg.modules_per_block + mi], *cur, act[out_slot], P);
      cur = &act[out_slot];
    }
    // Residual: ReLU(BN(1x1 conv(block input))) added to the modules' output.
    RowMatrix& res = act[slots[2]];
    const Residual& rr = residuals[r];
    gemm(rr.w.data(), M, rr.w.cols(), block_in->data(), PT, res.data());
    RowMatrix& sum = act[out_slot];
    team.parallel_for(M, 1, [&](std::int64_t r0, std::int64_t r1) {
      for (std::int64_t row = r0; row < r1; ++row)
        sum.row(row).array() += (res.row(row).array() + rr.b[row]).max(0.f);
    });
    block_in = &sum;
    block_in_slot = out_slot;
  }
  // Mean over time per patch: (P, 6F); tokens (P, token_dim).
  RowMatrix mean(P, M);
  for (int ch = 0; ch < M; ++ch)
    for (int p = 0; p < P; ++p)
      mean(p, ch) = block_in->row(ch).segment(static_cast<std::int64_t>(p) * T, T).sum() / static_cast<float>(T);
  RowMatrix tok = mean * proj.transpose();
  tok.rowwise() += proj_b.transpose();
  if (tokens) std::copy(tok.data(), tok.data() + tok.size(), tokens);
  // Head: per patch GELU(fc1), flatten patch-major, fc2, softmax.
  RowMatrix hid = tok * fc1.transpose();  // (P, hidden)
  hid.rowwise() += fc1_b.transpose();
  hid = hid.unaryExpr([](float v) { return gelu(v); });
  const int flat = cfg.patches * cfg.head_hidden;
  for (int w = 0; w < nw; ++w) {
    const Eigen::Map<const Eigen::VectorXf> h(hid.data() + static_cast<std::int64_t>(w) * flat, flat);
    Eigen::VectorXf lg = fc2 * h + fc2_b;
    if (logits) std::copy(lg.data(), lg.data() + lg.size(), logits + static_cast<std::int64_t>(w) * cfg.num_classes);
    softmax_inplace(lg.data(), cfg.num_classes);
    if (probs) std::copy(lg.data(), lg.data() + lg.size(), probs + static_cast<std::int64_t>(w) * cfg.num_classes);
  }
}

// ------------------------------------------------------------------------ public API

EegInceptionEncoder::EegInceptionEncoder(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
EegInceptionEncoder::EegInceptionEncoder(EegInceptionEncoder&&) noexcept = default;
EegInceptionEncoder& EegInceptionEncoder::operator=(EegInceptionEncoder&&) noexcept = default;
EegInceptionEncoder::~EegInceptionEncoder() = default;

const EegInceptionConfig& EegInceptionEncoder::config() const { return impl_->cfg; }

void EegInceptionEncoder::set_threads(int threads) {
  std::lock_guard<std::mutex> lock(impl_->mu);
  impl_->team.resize(std::max(1, threads));
}

int EegInceptionEncoder::threads() const { return impl_->team.size(); }

EegInceptionEncoder EegInceptionEncoder::from_weights(const EegInceptionConfig& config,
                                                      const bla::io::ModelWeights& weights, int threads) {
  config.validate(weights.source());
  std::set<std::string> expected;
  for (const auto& s : eeg_inception_tensors(config)) expected.insert(s.name);
  for (const auto& name : weights.names()) {
    const std::string suffix = ".num_batches_tracked";
    const bool counter = name.size() > suffix.size() &&
                         name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0;
    if (!expected.count(name) && !counter)
      throw EncoderError(weights.source() + ": unexpected tensor " + name + " (not part of this EEG-Inception config)");
  }
  auto impl = std::make_unique<Impl>();
  impl->cfg = config;
  impl->set_input_transform(config.input_transform());
  impl->build([&](const TensorSpec& spec) {
    const bla::io::TensorView& t = weights.require(spec.name, spec.shape);
    if (t.dtype != bla::io::DType::F32 && t.dtype != bla::io::DType::F16 && t.dtype != bla::io::DType::BF16)
      throw EncoderError(t.file + ": tensor " + spec.name + " has dtype " + bla::io::to_string(t.dtype) +
                    ", expected F32, F16 or BF16");
    return bla::io::to_float(t);
  });
  impl->team.resize(threads);
  return EegInceptionEncoder(std::move(impl));
}

EegInceptionEncoder EegInceptionEncoder::from_tensors(const EegInceptionConfig& config, const TensorMap& tensors,
                                                      int threads, const std::string& where) {
  config.validate(where);
  auto impl = std::make_unique<Impl>();
  impl->cfg = config;
  impl->set_input_transform(config.input_transform());
  impl->build([&](const TensorSpec& spec) {
    const auto it = tensors.find(spec.name);
    if (it == tensors.end()) throw EncoderError(where + ": missing tensor " + spec.name);
    std::int64_t n = 1;
    for (auto d : spec.shape) n *= d;
    if (static_cast<std::int64_t>(it->second.size()) != n)
      throw EncoderError(where + ": tensor " + spec.name + " has " + std::to_string(it->second.size()) +
                    " values, expected shape " + bla::io::shape_to_string(spec.shape));
    return it->second;
  });
  impl->team.resize(threads);
  return EegInceptionEncoder(std::move(impl));
}

EegInceptionEncoder EegInceptionEncoder::load(const std::string& dir, int threads) {
  const fs::path cfg_path = fs::path(dir) / "config.json";
  if (!fs::is_directory(dir)) throw EncoderError(dir + ": not a model folder (config.json + model.safetensors)");
  if (!fs::exists(cfg_path)) throw EncoderError(cfg_path.string() + ": missing (EEG-Inception model config)");
  const EegInceptionConfig config = read_eeg_inception_config(cfg_path.string());
  const bla::io::ModelWeights weights = bla::io::ModelWeights::open(dir);
  return from_weights(config, weights, threads);
}

EncodeResult EegInceptionEncoder::encode(const float* window) const {
  const auto& c = impl_->cfg;
  EncodeResult r;
  r.tokens.resize(c.patches, c.token_dim);
  r.logits.resize(c.num_classes);
  r.probabilities.resize(c.num_classes);
  encode_batch(window, 1, r.tokens.data(), r.probabilities.data(), r.logits.data());
  r.probabilities.maxCoeff(&r.predicted_class);
  return r;
}

EncodeResult EegInceptionEncoder::encode(const RowMatrix& window) const {
  const auto& c = impl_->cfg;
  if (window.rows() != c.window_samples() || window.cols() != c.in_channels)
    throw EncoderError("EEG-Inception encode: window is " + std::to_string(window.rows()) + " x " +
                  std::to_string(window.cols()) + ", expected " + std::to_string(c.window_samples()) + " x " +
                  std::to_string(c.in_channels) + " (samples x channels)");
  return encode(window.data());
}

Eigen::MatrixXd session_reference(const EegInceptionConfig& config, const std::vector<RowMatrix>& windows) {
  std::vector<RowMatrix> filtered;
  filtered.reserve(windows.size());
  for (const auto& w : windows) {
    if (w.rows() != config.window_samples() || w.cols() != config.in_channels)
      throw EncoderError("EEG-Inception session reference: window is " + std::to_string(w.rows()) + " x " +
                    std::to_string(w.cols()) + ", expected " + std::to_string(config.window_samples()) + " x " +
                    std::to_string(config.in_channels));
    filtered.push_back(w);
    config.filter_window(filtered.back().data());
  }
  try {
    return bla::eeg::session_reference(filtered);
  } catch (const bla::eeg::EegError& e) {
    throw EncoderError(std::string("EEG-Inception session reference: ") + e.what());
  }
}

OnlineAlignment::OnlineAlignment(const EegInceptionConfig& config, int min_windows)
    : config_(config), min_windows_(std::max(1, min_windows)), running_(config.in_channels) {}

bool OnlineAlignment::observe(const RowMatrix& window) {
  if (window.rows() != config_.window_samples() || window.cols() != config_.in_channels)
    throw EncoderError("EEG-Inception online alignment: window is " + std::to_string(window.rows()) + " x " +
                  std::to_string(window.cols()) + ", expected " + std::to_string(config_.window_samples()) + " x " +
                  std::to_string(config_.in_channels));
  RowMatrix filtered = window;
  config_.filter_window(filtered.data());
  running_.add(filtered);
  return running_.count() >= min_windows_;
}

Eigen::MatrixXd OnlineAlignment::reference() const {
  if (running_.count() == 0) throw EncoderError("EEG-Inception online alignment: no window seen yet");
  return running_.reference();
}

void EegInceptionEncoder::set_session_reference(const Eigen::MatrixXd& reference) {
  std::lock_guard<std::mutex> lock(impl_->mu);
  impl_->set_input_transform(impl_->cfg.input_transform(&reference));
}

void EegInceptionEncoder::encode_batch(const float* windows, std::int64_t n, float* tokens, float* probabilities,
                                       float* logits) const {
  const auto& c = impl_->cfg;
  std::lock_guard<std::mutex> lock(impl_->mu);
  const std::int64_t in_stride = static_cast<std::int64_t>(c.window_samples()) * c.in_channels;
  const std::int64_t tok_stride = static_cast<std::int64_t>(c.patches) * c.token_dim;
  std::vector<float> filtered;  // the windows band-passed, when the config asks for it
  for (std::int64_t w = 0; w < n; w += kMaxWindowsPerChunk) {
    const int nw = static_cast<int>(std::min<std::int64_t>(kMaxWindowsPerChunk, n - w));
    const float* input = windows + w * in_stride;
    if (c.has_input_band() || impl_->input_transform.size() > 0) {
      filtered.assign(input, input + nw * in_stride);
      for (int k = 0; k < nw; ++k) {
        float* window = filtered.data() + k * in_stride;
        c.filter_window(window);
        if (impl_->input_transform.size() > 0) {
          Eigen::Map<RowMatrix> x(window, c.window_samples(), c.in_channels);  // (875, 22)
          x = (x * impl_->input_transform.transpose()).eval();
        }
      }
      input = filtered.data();
    }
    impl_->encode_chunk(input, nw, tokens ? tokens + w * tok_stride : nullptr,
                        probabilities ? probabilities + w * c.num_classes : nullptr,
                        logits ? logits + w * c.num_classes : nullptr);
  }
}

}  // namespace bla::encoder
