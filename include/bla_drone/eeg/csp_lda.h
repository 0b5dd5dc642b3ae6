// Classical motor-imagery decoder: band-pass, Common Spatial Patterns, log-variance
// features, Linear Discriminant Analysis. Four classes one-vs-rest (default) or pairwise.
#pragma once

#include <Eigen/Core>
#include <vector>

#include "bla_drone/eeg/filters.h"
#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

struct CspLdaOptions {
  enum class Scheme { OneVsRest, Pairwise } scheme = Scheme::OneVsRest;
  int filters_per_side = 3;      // CSP filters taken from each end of the spectrum
  double band_low_hz = 8.0;      // band-pass applied before CSP
  double band_high_hz = 30.0;
  double sample_rate = 250.0;
  double covariance_shrinkage = 0.05;  // towards the scaled identity, for stability
  double lda_shrinkage = 0.01;
};

class CspLda {
 public:
  explicit CspLda(CspLdaOptions options = {});

  // windows: (n_samples, n_channels) per trial; labels 0..n_classes-1.
  void fit(const std::vector<SampleMatrix>& windows, const std::vector<int>& labels);
  int predict(const SampleMatrix& window) const;
  std::vector<int> predict(const std::vector<SampleMatrix>& windows) const;
  // Fraction of windows whose prediction equals the label.
  double accuracy(const std::vector<SampleMatrix>& windows, const std::vector<int>& labels) const;
  int n_classes() const { return n_classes_; }

 private:
  struct Binary;  // one CSP + LDA for a class pair or one-vs-rest
  Eigen::MatrixXd features(const Binary& b, const SampleMatrix& filtered) const;
  SampleMatrix bandpass(const SampleMatrix& window) const;

  CspLdaOptions options_;
  int n_classes_ = 0;
  std::vector<Binary> models_;
  std::vector<std::pair<int, int>> pairs_;  // (a, b) for pairwise, (c, -1) for one-vs-rest
  BandPass band_;                           // applied before CSP
 public:
  ~CspLda();
  CspLda(const CspLda&);
  CspLda& operator=(const CspLda&);
};

}  // namespace bla::eeg
