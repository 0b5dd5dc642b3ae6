// Euclidean alignment of a session (He & Wu, IEEE TBME 2019): the session's reference
// R = mean over its trials of X_i^T X_i / T (X_i: samples x channels, already band-passed)
// and every window mapped to X_i R^(-1/2), which whitens the session's mean spatial
// covariance. It uses no labels, so it may be fitted on an evaluation session's own
// unlabelled trials (offline: all of them; online: the running mean of those seen so far).
#pragma once

#include <Eigen/Core>
#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

// (channels, channels) mean spatial covariance of the windows (each (samples, channels)).
// Throws EegError for no windows or differing channel counts.
Eigen::MatrixXd session_reference(const std::vector<SampleMatrix>& windows);

// R^(-1/2) of a symmetric positive-definite matrix (eigen-decomposition). Eigenvalues under
// `floor` x the largest are raised to it (a flat or duplicated channel makes R singular).
// Throws EegError when R is not finite or has no positive eigenvalue.
Eigen::MatrixXd inverse_square_root(const Eigen::MatrixXd& spd, double floor = 1e-8);

// The whole alignment transform, defined once for the trainer and the runtime:
// A = diag(scale) ((1 - shrinkage) R + shrinkage tr(R)/C I)^(-1/2). The shrinkage keeps
// whitening from amplifying the weakest spatial directions (mostly noise under smooth volume
// conduction) without bound; an empty scale means ones.
Eigen::MatrixXd alignment_transform(const Eigen::MatrixXd& reference, double shrinkage,
                                    const Eigen::VectorXd& scale = {});

// The online form: the reference as the running mean of the windows seen so far.
class RunningAlignment {
 public:
  explicit RunningAlignment(int channels);
  void add(const SampleMatrix& window);
  long count() const { return count_; }
  // (channels, channels) the running reference R (mean covariance of the windows added);
  // EegError before any window.
  Eigen::MatrixXd reference() const;
  // R^(-1/2) of the running reference; the identity before any window.
  Eigen::MatrixXd matrix() const;

 private:
  Eigen::MatrixXd sum_;
  long count_ = 0;
};

// Applies a (channels, channels) spatial transform A to each sample: X <- X A^T.
void apply_spatial_transform(SampleMatrix& window, const Eigen::MatrixXd& transform);

}  // namespace bla::eeg
