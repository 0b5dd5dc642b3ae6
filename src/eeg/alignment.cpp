#include "bla_drone/eeg/alignment.h"

#include <Eigen/Eigenvalues>
#include <cmath>
#include <string>

namespace bla::eeg {

namespace {

Eigen::MatrixXd window_covariance(const SampleMatrix& w) {
  const Eigen::MatrixXd x = w.cast<double>();  // (samples, channels)
  return (x.transpose() * x) / static_cast<double>(std::max<Eigen::Index>(1, x.rows()));
}

}  // namespace

Eigen::MatrixXd session_reference(const std::vector<SampleMatrix>& windows) {
  if (windows.empty()) throw EegError("Euclidean alignment: no windows to fit the session reference on");
  const Eigen::Index c = windows.front().cols();
  Eigen::MatrixXd sum = Eigen::MatrixXd::Zero(c, c);
  for (const auto& w : windows) {
    if (w.cols() != c)
      throw EegError("Euclidean alignment: windows have " + std::to_string(w.cols()) + " and " +
                     std::to_string(c) + " channels");
    sum += window_covariance(w);
  }
  return sum / static_cast<double>(windows.size());
}

Eigen::MatrixXd inverse_square_root(const Eigen::MatrixXd& spd, double floor) {
  if (spd.rows() != spd.cols() || spd.rows() == 0) throw EegError("Euclidean alignment: reference is not square");
  if (!spd.allFinite()) throw EegError("Euclidean alignment: reference holds NaN or Inf");
  const Eigen::MatrixXd sym = 0.5 * (spd + spd.transpose());
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(sym);
  Eigen::VectorXd values = eig.eigenvalues();
  const double largest = values.maxCoeff();
  if (!(largest > 0)) throw EegError("Euclidean alignment: reference has no positive eigenvalue (all channels flat?)");
  for (Eigen::Index i = 0; i < values.size(); ++i) values[i] = 1.0 / std::sqrt(std::max(values[i], floor * largest));
  return eig.eigenvectors() * values.asDiagonal() * eig.eigenvectors().transpose();
}

Eigen::MatrixXd alignment_transform(const Eigen::MatrixXd& reference, double shrinkage, const Eigen::VectorXd& scale) {
  const Eigen::Index c = reference.rows();
  if (shrinkage < 0 || shrinkage > 1) throw EegError("Euclidean alignment: shrinkage must be in [0, 1]");
  if (scale.size() != 0 && scale.size() != c)
    throw EegError("Euclidean alignment: " + std::to_string(scale.size()) + " scales for " + std::to_string(c) + " channels");
  const Eigen::MatrixXd shrunk = (1 - shrinkage) * reference +
                                 shrinkage * (reference.trace() / static_cast<double>(c)) * Eigen::MatrixXd::Identity(c, c);
  const Eigen::MatrixXd a = inverse_square_root(shrunk);
  return scale.size() == 0 ? a : Eigen::MatrixXd(scale.asDiagonal() * a);
}

RunningAlignment::RunningAlignment(int channels) : sum_(Eigen::MatrixXd::Zero(channels, channels)) {}

void RunningAlignment::add(const SampleMatrix& window) {
  if (window.cols() != sum_.cols())
    throw EegError("Euclidean alignment: window has " + std::to_string(window.cols()) + " channels, expected " +
                   std::to_string(sum_.cols()));
  sum_ += window_covariance(window);
  ++count_;
}

Eigen::MatrixXd RunningAlignment::reference() const {
  if (count_ == 0) throw EegError("Euclidean alignment: no window seen yet");
  return sum_ / static_cast<double>(count_);
}

Eigen::MatrixXd RunningAlignment::matrix() const {
  if (count_ == 0) return Eigen::MatrixXd::Identity(sum_.rows(), sum_.cols());
  return inverse_square_root(reference());
}

void apply_spatial_transform(SampleMatrix& window, const Eigen::MatrixXd& transform) {
  if (transform.rows() != window.cols() || transform.cols() != window.cols())
    throw EegError("spatial transform is " + std::to_string(transform.rows()) + " x " +
                   std::to_string(transform.cols()) + ", the window has " + std::to_string(window.cols()) +
                   " channels");
  window = window * transform.transpose().cast<float>();
}

}  // namespace bla::eeg
