#include "bla_drone/train/sync_batch_norm.h"

#include <ATen/Dispatch.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <utility>

namespace bla::train {

ReplicaAllReduce::ReplicaAllReduce(int parties) : parties_(parties) {
  if (parties < 1) throw std::invalid_argument("replica all-reduce needs >= 1 party, got " + std::to_string(parties));
}

void ReplicaAllReduce::sum(std::uint64_t key, int party, double* values, std::size_t n) {
  if (party < 0 || party >= parties_) throw std::invalid_argument("replica all-reduce: no party " + std::to_string(party));
  if (parties_ == 1) return;
  std::unique_lock<std::mutex> lock(mutex_);
  if (aborted_) throw ReplicaAborted("another replica failed");
  Slot& slot = slots_[key];
  if (slot.contributions.empty()) slot.contributions.resize(static_cast<std::size_t>(parties_));
  auto& mine = slot.contributions[static_cast<std::size_t>(party)];
  if (!mine.empty()) throw std::invalid_argument("replica all-reduce: party " + std::to_string(party) + " gave key " + std::to_string(key) + " twice");
  for (const auto& other : slot.contributions)
    if (!other.empty() && other.size() != n)
      throw std::invalid_argument("replica all-reduce: key " + std::to_string(key) + " has " + std::to_string(other.size()) +
                                  " values from one party and " + std::to_string(n) + " from another");
  mine.assign(values, values + n);
  if (++slot.arrived == parties_) {
    slot.total.assign(n, 0.0);
    for (const auto& c : slot.contributions)  // party order: the same sum whoever came last
      for (std::size_t i = 0; i < n; ++i) slot.total[i] += c[i];
    done_.notify_all();
  } else {
    done_.wait(lock, [&] { return aborted_ || slot.arrived == parties_; });
    if (aborted_) throw ReplicaAborted("another replica failed");
  }
  std::copy(slot.total.begin(), slot.total.end(), values);
  if (++slot.collected == parties_) slots_.erase(key);
}

void ReplicaAllReduce::abort() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    aborted_ = true;
  }
  done_.notify_all();
}

namespace {

struct CurrentScope {
  ReplicaAllReduce* group = nullptr;
  int party = 0;
  std::uint64_t calls = 0;  // batch_norm_relu forwards so far in this scope
};
thread_local CurrentScope current_scope;

}  // namespace

ReplicaScope::ReplicaScope(ReplicaAllReduce& group, int party) {
  if (current_scope.group) throw std::logic_error("ReplicaScope: scopes do not nest");
  current_scope = {&group, party, 0};
}

ReplicaScope::~ReplicaScope() { current_scope = {}; }

namespace {

// What the function needs besides its differentiable inputs.
struct BatchNormCall {
  torch::nn::BatchNorm1dImpl* bn = nullptr;
  ReplicaAllReduce* group = nullptr;  // null: the rows' own statistics
  int party = 0;
  std::uint64_t call = 0;  // ordinal in the scope: forward key 2 call, backward 2 call + 1
};

// Column offsets of the parts in the concatenated rows.
std::vector<std::int64_t> part_offsets(const torch::autograd::variable_list& parts) {
  std::vector<std::int64_t> offsets{0};
  for (const auto& p : parts) offsets.push_back(offsets.back() + p.size(1));
  return offsets;
}

// Row loops across the contiguous channels. Sums run in the data's type over blocks of
// kBlockRows rows (so that the inner loops vectorise) and are added up in double.
constexpr std::int64_t kBlockRows = 64;

// first[c] += u, second[c] += v over the rows r of a (R, Ci) block, where (u, v) =
// terms(r, c): two per-channel sums in one pass.
template <typename scalar_t, typename Terms>
void add_channel_sums(std::int64_t R, std::int64_t Ci, double* first, double* second, const Terms& terms) {
  std::vector<scalar_t> s(static_cast<std::size_t>(Ci)), q(s.size());
  for (std::int64_t r0 = 0; r0 < R; r0 += kBlockRows) {
    std::fill(s.begin(), s.end(), scalar_t(0));
    std::fill(q.begin(), q.end(), scalar_t(0));
    scalar_t* __restrict sp = s.data();
    scalar_t* __restrict qp = q.data();
    for (std::int64_t r = r0; r < std::min(R, r0 + kBlockRows); ++r)
      for (std::int64_t c = 0; c < Ci; ++c) {
        const auto [u, v] = terms(r, c);
        sp[c] += u;
        qp[c] += v;
      }
    for (std::int64_t c = 0; c < Ci; ++c) {
      first[c] += s[static_cast<std::size_t>(c)];
      second[c] += q[static_cast<std::size_t>(c)];
    }
  }
}

// sum[c] += x[r, c], square[c] += x[r, c]^2 over the rows of x (R, Ci).
template <typename scalar_t>
void add_sums(const scalar_t* __restrict x, std::int64_t R, std::int64_t Ci, double* sum, double* square) {
  add_channel_sums<scalar_t>(R, Ci, sum, square, [&](std::int64_t r, std::int64_t c) {
    const scalar_t v = x[r * Ci + c];
    return std::pair<scalar_t, scalar_t>(v, v * v);
  });
}

// With the ReLU mask m = (x a + b > 0) and g the output gradient (stride ldg):
// sum_g[c] += m g, sum_gx[c] += m g x.
template <typename scalar_t>
void add_masked_gradient_sums(const scalar_t* __restrict x, const scalar_t* __restrict g, std::int64_t ldg,
                              std::int64_t R, std::int64_t Ci, const scalar_t* __restrict a,
                              const scalar_t* __restrict b, double* sum_g, double* sum_gx) {
  add_channel_sums<scalar_t>(R, Ci, sum_g, sum_gx, [&](std::int64_t r, std::int64_t c) {
    const scalar_t v = x[r * Ci + c];
    const scalar_t gm = v * a[c] + b[c] > scalar_t(0) ? g[r * ldg + c] : scalar_t(0);
    return std::pair<scalar_t, scalar_t>(gm, gm * v);
  });
}

struct BatchNormRelu : torch::autograd::Function<BatchNormRelu> {
  // parts: (R, C_i) each; gamma, beta (C); -> (R, C).
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, at::TensorList parts_in,
                               const torch::Tensor& gamma, const torch::Tensor& beta, const BatchNormCall& call) {
    torch::nn::BatchNorm1dImpl& bn = *call.bn;
    const bool training = bn.is_training();
    torch::autograd::variable_list parts;
    for (const auto& p : parts_in) parts.push_back(p.contiguous());
    const auto offsets = part_offsets(parts);
    const std::int64_t R = parts.front().size(0), C = offsets.back();
    // Per channel: mean, 1 / sqrt(var + eps) (double, C each), from the batch or the running statistics.
    torch::Tensor mean = torch::empty({C}, torch::kFloat64), invstd = torch::empty({C}, torch::kFloat64);
    double rows = static_cast<double>(R);
    if (training) {
      std::vector<double> sums(static_cast<std::size_t>(2 * C + 1), 0.0);  // sum x (C), sum x^2 (C), rows
      AT_DISPATCH_FLOATING_TYPES(parts.front().scalar_type(), "batch_norm_relu_statistics", [&] {
        for (std::size_t i = 0; i < parts.size(); ++i)
          add_sums(parts[i].data_ptr<scalar_t>(), R, parts[i].size(1), sums.data() + offsets[i],
                   sums.data() + C + offsets[i]);
      });
      sums[static_cast<std::size_t>(2 * C)] = rows;
      if (call.group) call.group->sum(2 * call.call, call.party, sums.data(), sums.size());
      rows = sums[static_cast<std::size_t>(2 * C)];
      TORCH_CHECK(rows > 1, "batch_norm_relu: training needs more than one value per channel, got ", rows);
      torch::NoGradGuard no_grad;
      torch::Tensor batch_var = torch::empty({C}, torch::kFloat64);
      double* m = mean.data_ptr<double>();
      double* v = batch_var.data_ptr<double>();
      for (std::int64_t c = 0; c < C; ++c) {
        m[c] = sums[static_cast<std::size_t>(c)] / rows;
        v[c] = std::max(0.0, sums[static_cast<std::size_t>(C + c)] / rows - m[c] * m[c]);
      }
      invstd = (batch_var + bn.options.eps()).rsqrt();
      if (bn.options.track_running_stats()) {  // as torch: momentum, or the cumulative mean without one
        bn.num_batches_tracked.add_(1);
        const double factor = bn.options.momentum() ? *bn.options.momentum()
                                                    : 1.0 / bn.num_batches_tracked.item<double>();
        bn.running_mean.mul_(1 - factor).add_(mean.to(bn.running_mean.scalar_type()), factor);
        bn.running_var.mul_(1 - factor).add_((batch_var * (rows / (rows - 1))).to(bn.running_var.scalar_type()), factor);
      }
    } else {
      mean = bn.running_mean.to(torch::kFloat64);
      invstd = (bn.running_var.to(torch::kFloat64) + bn.options.eps()).rsqrt();
    }
    // y = max(0, x a + b) with a = gamma invstd, b = beta - mean a (in the parts' type).
    const torch::Tensor g64 = gamma.detach().to(torch::kFloat64), b64 = beta.detach().to(torch::kFloat64);
    const torch::Tensor scale = (g64 * invstd).to(parts.front().scalar_type());
    const torch::Tensor shift = (b64 - mean * g64 * invstd).to(parts.front().scalar_type());
    torch::Tensor out = torch::empty({R, C}, parts.front().options());
    AT_DISPATCH_FLOATING_TYPES(out.scalar_type(), "batch_norm_relu", [&] {
      scalar_t* y = out.data_ptr<scalar_t>();
      for (std::size_t i = 0; i < parts.size(); ++i) {
        const std::int64_t Ci = parts[i].size(1), o = offsets[i];
        const scalar_t* __restrict a = scale.data_ptr<scalar_t>() + o;
        const scalar_t* __restrict b = shift.data_ptr<scalar_t>() + o;
        const scalar_t* x = parts[i].data_ptr<scalar_t>();
        for (std::int64_t r = 0; r < R; ++r) {
          scalar_t* __restrict yr = y + r * C + o;
          const scalar_t* __restrict xr = x + r * Ci;
          for (std::int64_t c = 0; c < Ci; ++c) yr[c] = std::max(scalar_t(0), xr[c] * a[c] + b[c]);
        }
      }
    });
    torch::autograd::variable_list saved = parts;
    saved.push_back(mean);
    saved.push_back(invstd);
    saved.push_back(scale);
    saved.push_back(shift);
    ctx->save_for_backward(saved);
    ctx->saved_data["training"] = training;
    ctx->saved_data["rows"] = rows;
    ctx->saved_data["group"] = static_cast<std::int64_t>(reinterpret_cast<std::intptr_t>(call.group));
    ctx->saved_data["party"] = static_cast<std::int64_t>(call.party);
    ctx->saved_data["call"] = static_cast<std::int64_t>(call.call);
    return out;
  }

  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const std::size_t P = saved.size() - 4;
    const torch::autograd::variable_list parts(saved.begin(), saved.begin() + static_cast<std::ptrdiff_t>(P));
    const torch::Tensor mean = saved[P], invstd = saved[P + 1], scale = saved[P + 2], shift = saved[P + 3];
    const bool training = ctx->saved_data["training"].toBool();
    const double rows = ctx->saved_data["rows"].toDouble();
    auto* group = reinterpret_cast<ReplicaAllReduce*>(static_cast<std::intptr_t>(ctx->saved_data["group"].toInt()));
    const int party = static_cast<int>(ctx->saved_data["party"].toInt());
    const auto call = static_cast<std::uint64_t>(ctx->saved_data["call"].toInt());
    const auto offsets = part_offsets(parts);
    const std::int64_t R = parts.front().size(0), C = offsets.back();
    const torch::Tensor gy = grads[0].contiguous();
    const double* m = mean.data_ptr<double>();
    const double* is = invstd.data_ptr<double>();
    // Per channel, over the rows where the ReLU passed: sum g, sum g x (this replica's), and
    // from them sum g x-hat = invstd (sum g x - mean sum g).
    std::vector<double> sums(static_cast<std::size_t>(2 * C), 0.0);
    AT_DISPATCH_FLOATING_TYPES(gy.scalar_type(), "batch_norm_relu_backward_sums", [&] {
      const scalar_t* a = scale.data_ptr<scalar_t>();
      const scalar_t* b = shift.data_ptr<scalar_t>();
      for (std::size_t i = 0; i < parts.size(); ++i) {
        const std::int64_t o = offsets[i];
        add_masked_gradient_sums(parts[i].data_ptr<scalar_t>(), gy.data_ptr<scalar_t>() + o, C, R, parts[i].size(1),
                                 a + o, b + o, sums.data() + o, sums.data() + C + o);
      }
    });
    for (std::int64_t c = 0; c < C; ++c) {
      auto& gx = sums[static_cast<std::size_t>(C + c)];
      gx = is[c] * (gx - m[c] * sums[static_cast<std::size_t>(c)]);
    }
    torch::Tensor d_gamma = torch::empty({C}, torch::kFloat64), d_beta = torch::empty({C}, torch::kFloat64);
    std::copy(sums.begin(), sums.begin() + C, d_beta.data_ptr<double>());
    std::copy(sums.begin() + C, sums.end(), d_gamma.data_ptr<double>());
    if (training && group) group->sum(2 * call + 1, party, sums.data(), sums.size());
    // dx = a (m g - [sum g + x-hat sum g x-hat] / rows) in training, a m g otherwise; with
    // x-hat = (x - mean) invstd that is dx = a m g + k1 x + k0 per channel.
    torch::autograd::variable_list out;
    AT_DISPATCH_FLOATING_TYPES(gy.scalar_type(), "batch_norm_relu_backward", [&] {
      const scalar_t* __restrict a = scale.data_ptr<scalar_t>();
      const scalar_t* __restrict b = shift.data_ptr<scalar_t>();
      std::vector<scalar_t> k1(static_cast<std::size_t>(C), scalar_t(0)), k0(k1.size(), scalar_t(0));
      if (training)
        for (std::int64_t c = 0; c < C; ++c) {
          const double mean_g = sums[static_cast<std::size_t>(c)] / rows;
          const double mean_gxhat = sums[static_cast<std::size_t>(C + c)] / rows;
          const double ac = a[c];
          k1[static_cast<std::size_t>(c)] = static_cast<scalar_t>(-ac * is[c] * mean_gxhat);
          k0[static_cast<std::size_t>(c)] = static_cast<scalar_t>(-ac * mean_g + ac * is[c] * mean_gxhat * m[c]);
        }
      for (std::size_t i = 0; i < parts.size(); ++i) {
        const std::int64_t Ci = parts[i].size(1), o = offsets[i];
        const scalar_t* __restrict x = parts[i].data_ptr<scalar_t>();
        const scalar_t* __restrict g = gy.data_ptr<scalar_t>() + o;
        const scalar_t* __restrict ai = a + o;
        const scalar_t* __restrict bi = b + o;
        const scalar_t* __restrict k1i = k1.data() + o;
        const scalar_t* __restrict k0i = k0.data() + o;
        torch::Tensor dx = torch::empty_like(parts[i]);
        scalar_t* __restrict d = dx.data_ptr<scalar_t>();
        for (std::int64_t r = 0; r < R; ++r)
          for (std::int64_t c = 0; c < Ci; ++c) {
            const scalar_t v = x[r * Ci + c];
            const scalar_t gm = v * ai[c] + bi[c] > scalar_t(0) ? g[r * C + c] : scalar_t(0);
            d[r * Ci + c] = ai[c] * gm + k1i[c] * v + k0i[c];
          }
        out.push_back(dx);
      }
    });
    out.push_back(d_gamma.to(gy.scalar_type()));
    out.push_back(d_beta.to(gy.scalar_type()));
    out.push_back(torch::Tensor());  // the call
    return out;
  }
};

}  // namespace

torch::Tensor batch_norm_relu(const std::vector<torch::Tensor>& parts, torch::nn::BatchNorm1dImpl& bn) {
  TORCH_CHECK(!parts.empty(), "batch_norm_relu: no input");
  std::int64_t channels = 0;
  for (const auto& p : parts) {
    TORCH_CHECK(p.dim() == 2 && p.size(0) == parts.front().size(0) && p.scalar_type() == parts.front().scalar_type(),
                "batch_norm_relu: parts must be (rows, channels) of one row count and type, got ", p.sizes());
    channels += p.size(1);
  }
  TORCH_CHECK(bn.options.affine() && channels == bn.options.num_features(), "batch_norm_relu: ", channels,
              " channels for an affine BatchNorm of ", bn.options.num_features());
  BatchNormCall call{&bn, nullptr, 0, 0};
  if (bn.is_training() && current_scope.group) {
    call.group = current_scope.group;
    call.party = current_scope.party;
    call.call = current_scope.calls++;
  }
  return BatchNormRelu::apply(at::TensorList(parts), bn.weight, bn.bias, call);
}

}  // namespace bla::train
