// CSP + LDA: the classical motor-imagery baseline (Ramoser et al. 2000; Blankertz et al. 2008),
// used to calibrate the synthetic subjects and as a reference decoder.
#include "bla_drone/eeg/csp_lda.h"

#include <Eigen/Dense>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace bla::eeg {

namespace {

// Shrinkage towards the scaled identity: (1 - a) C + a tr(C)/p I.
Eigen::MatrixXd shrink(const Eigen::MatrixXd& c, double a) {
  const double mu = c.trace() / static_cast<double>(c.rows());
  Eigen::MatrixXd out = (1.0 - a) * c;
  out.diagonal().array() += a * mu;
  return out;
}

}  // namespace

struct CspLda::Binary {
  Eigen::MatrixXd filters;  // (n_channels, 2 * filters_per_side) CSP spatial filters
  Eigen::VectorXd weights;  // (2 * filters_per_side) LDA weights, scaled to unit within-class sd
  double bias = 0.0;
};

CspLda::CspLda(CspLdaOptions options) : options_(options) {
  if (!(options_.sample_rate > 0)) throw std::invalid_argument("CspLda: sample_rate must be positive");
  if (options_.filters_per_side < 1) throw std::invalid_argument("CspLda: filters_per_side must be >= 1");
  band_ = BandPass(options_.band_low_hz, options_.band_high_hz, options_.sample_rate);
}

CspLda::~CspLda() = default;
CspLda::CspLda(const CspLda&) = default;
CspLda& CspLda::operator=(const CspLda&) = default;

SampleMatrix CspLda::bandpass(const SampleMatrix& window) const { return band_.apply(window); }

namespace {

// (n_channels, n_channels) sample covariance of a filtered window, mean removed.
Eigen::MatrixXd covariance(const SampleMatrix& x) {
  const Eigen::MatrixXd xd = x.cast<double>();
  const Eigen::MatrixXd centred = xd.rowwise() - xd.colwise().mean();
  return centred.transpose() * centred / std::max<double>(1.0, static_cast<double>(x.rows() - 1));
}

// Log of the relative variance of each CSP component, diag(W' C W) / tr(W' C W) (Ramoser et
// al. 2000): invariant to an overall gain, which changes between sessions.
Eigen::VectorXd log_variance(const Eigen::MatrixXd& filters, const Eigen::MatrixXd& cov) {
  const Eigen::MatrixXd wcw = filters.transpose() * cov * filters;
  const double total = std::max(wcw.trace(), 1e-12);
  Eigen::VectorXd f(filters.cols());
  for (Eigen::Index i = 0; i < f.size(); ++i) f[i] = std::log(std::max(wcw(i, i) / total, 1e-12));
  return f;
}

}  // namespace

Eigen::MatrixXd CspLda::features(const Binary& b, const SampleMatrix& filtered) const {
  return log_variance(b.filters, covariance(filtered));
}

void CspLda::fit(const std::vector<SampleMatrix>& windows, const std::vector<int>& labels) {
  if (windows.empty()) throw std::invalid_argument("CspLda::fit: no training windows");
  if (windows.size() != labels.size())
    throw std::invalid_argument("CspLda::fit: " + std::to_string(windows.size()) + " windows but " +
                                std::to_string(labels.size()) + " labels");
  const Eigen::Index ch = windows.front().cols();
  int max_label = -1;
  for (std::size_t i = 0; i < labels.size(); ++i) {
    if (labels[i] < 0) throw std::invalid_argument("CspLda::fit: negative label at window " + std::to_string(i));
    if (windows[i].cols() != ch || windows[i].rows() < 2)
      throw std::invalid_argument("CspLda::fit: window " + std::to_string(i) + " has a different shape");
    max_label = std::max(max_label, labels[i]);
  }
  n_classes_ = max_label + 1;
  if (n_classes_ < 2) throw std::invalid_argument("CspLda::fit: need at least two classes");
  std::vector<int> counts(n_classes_, 0);
  for (int l : labels) ++counts[l];
  for (int c = 0; c < n_classes_; ++c)
    if (counts[c] < 2) throw std::invalid_argument("CspLda::fit: class " + std::to_string(c) + " has fewer than 2 windows");

  // Band-pass once; every binary model works from the trial covariances.
  std::vector<Eigen::MatrixXd> covs;  // each (ch, ch)
  std::vector<Eigen::MatrixXd> normed;
  covs.reserve(windows.size());
  for (const SampleMatrix& w : windows) {
    covs.push_back(covariance(bandpass(w)));
    const double tr = covs.back().trace();
    normed.push_back(covs.back() / (tr > 0 ? tr : 1.0));  // trace-normalised for CSP
  }

  pairs_.clear();
  if (options_.scheme == CspLdaOptions::Scheme::OneVsRest && n_classes_ > 2) {
    for (int c = 0; c < n_classes_; ++c) pairs_.emplace_back(c, -1);
  } else if (options_.scheme == CspLdaOptions::Scheme::Pairwise && n_classes_ > 2) {
    for (int a = 0; a < n_classes_; ++a)
      for (int b = a + 1; b < n_classes_; ++b) pairs_.emplace_back(a, b);
  } else {
    pairs_.emplace_back(0, 1);  // two classes: one model, positive = class 0
  }

  const int k = std::max(1, std::min<int>(options_.filters_per_side, static_cast<int>(ch) / 2));
  models_.clear();
  for (const auto& [a, b] : pairs_) {
    // Membership: +1 = the positive group (class a), 0 = the negative group, -1 = unused.
    auto group = [&, a = a, b = b](int label) { return label == a ? 1 : ((b < 0 || label == b) ? 0 : -1); };
    Eigen::MatrixXd ca = Eigen::MatrixXd::Zero(ch, ch), cb = Eigen::MatrixXd::Zero(ch, ch);
    int na = 0, nb = 0;
    for (std::size_t i = 0; i < labels.size(); ++i) {
      const int g = group(labels[i]);
      if (g == 1) { ca += normed[i]; ++na; }
      if (g == 0) { cb += normed[i]; ++nb; }
    }
    ca = shrink(ca / na, options_.covariance_shrinkage);
    cb = shrink(cb / nb, options_.covariance_shrinkage);

    // Generalised eigenproblem Ca w = l (Ca + Cb) w: eigenvalues ascending in (0, 1); both ends
    // hold the filters whose variance differs most between the groups.
    Eigen::GeneralizedSelfAdjointEigenSolver<Eigen::MatrixXd> solver(ca, ca + cb);
    if (solver.info() != Eigen::Success) throw std::runtime_error("CspLda::fit: CSP eigen-decomposition failed");
    const Eigen::MatrixXd& vecs = solver.eigenvectors();  // (ch, ch), columns by ascending eigenvalue
    Binary model;
    model.filters.resize(ch, 2 * k);  // (ch, 2k)
    for (int j = 0; j < k; ++j) {
      model.filters.col(j) = vecs.col(j);
      model.filters.col(k + j) = vecs.col(ch - 1 - j);
    }

    // LDA on the log-variance features with a shrunk pooled covariance.
    const int m = 2 * k;
    Eigen::VectorXd mean_a = Eigen::VectorXd::Zero(m), mean_b = Eigen::VectorXd::Zero(m);
    std::vector<std::pair<int, Eigen::VectorXd>> feats;
    for (std::size_t i = 0; i < labels.size(); ++i) {
      const int g = group(labels[i]);
      if (g < 0) continue;
      feats.emplace_back(g, log_variance(model.filters, covs[i]));
      (g == 1 ? mean_a : mean_b) += feats.back().second;
    }
    mean_a /= na;
    mean_b /= nb;
    Eigen::MatrixXd scatter = Eigen::MatrixXd::Zero(m, m);
    for (const auto& [g, f] : feats) {
      const Eigen::VectorXd d = f - (g == 1 ? mean_a : mean_b);
      scatter += d * d.transpose();
    }
    scatter /= std::max(1, na + nb - 2);
    scatter = shrink(scatter, options_.lda_shrinkage);
    Eigen::VectorXd w = scatter.ldlt().solve(mean_a - mean_b);
    // Unit within-class standard deviation of the decision value, so that the decision values
    // of the one-vs-rest models are comparable when the largest one wins.
    const double sd = std::sqrt(std::max(1e-12, w.dot(scatter * w)));
    model.weights = w / sd;
    model.bias = -model.weights.dot(0.5 * (mean_a + mean_b));
    models_.push_back(std::move(model));
  }
}

int CspLda::predict(const SampleMatrix& window) const {
  if (models_.empty()) throw std::logic_error("CspLda::predict before fit");
  if (window.cols() != models_.front().filters.rows())
    throw std::invalid_argument("CspLda::predict: window has " + std::to_string(window.cols()) +
                                " channels, the model " + std::to_string(models_.front().filters.rows()));
  const Eigen::MatrixXd cov = covariance(bandpass(window));
  std::vector<double> score(n_classes_, 0.0);
  std::vector<int> votes(n_classes_, 0);
  for (std::size_t i = 0; i < models_.size(); ++i) {
    const double d = models_[i].weights.dot(log_variance(models_[i].filters, cov)) + models_[i].bias;
    const auto [a, b] = pairs_[i];
    if (b < 0) {  // one-vs-rest: the decision value of class a
      score[a] = d;
      continue;
    }
    // Pairwise (or the two-class model): a vote for the winner, the margin as tie-break.
    ++votes[d > 0 ? a : b];
    score[a] += d;
    score[b] -= d;
  }
  int best = 0;
  for (int c = 1; c < n_classes_; ++c) {
    if (votes[c] > votes[best] || (votes[c] == votes[best] && score[c] > score[best])) best = c;
  }
  return best;
}

std::vector<int> CspLda::predict(const std::vector<SampleMatrix>& windows) const {
  std::vector<int> out;
  out.reserve(windows.size());
  for (const SampleMatrix& w : windows) out.push_back(predict(w));
  return out;
}

double CspLda::accuracy(const std::vector<SampleMatrix>& windows, const std::vector<int>& labels) const {
  if (windows.size() != labels.size() || windows.empty())
    throw std::invalid_argument("CspLda::accuracy: windows and labels differ in number or are empty");
  int correct = 0;
  for (std::size_t i = 0; i < windows.size(); ++i) correct += predict(windows[i]) == labels[i] ? 1 : 0;
  return static_cast<double>(correct) / static_cast<double>(windows.size());
}

}  // namespace bla::eeg
