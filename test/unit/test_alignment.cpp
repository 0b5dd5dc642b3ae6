// Euclidean alignment (eeg/alignment.h): the reference is the mean trial covariance, the
// transform whitens it, the running form equals the offline one, and bad input is named.
#include <gtest/gtest.h>

#include <Eigen/SVD>
#include <cmath>
#include <limits>
#include <random>

#include "bla_drone/eeg/alignment.h"

using namespace bla::eeg;

namespace {

std::vector<SampleMatrix> correlated_windows(int n, unsigned seed) {
  std::mt19937 gen(seed);
  std::normal_distribution<float> g(0.f, 1.f);
  Eigen::MatrixXf mix = Eigen::MatrixXf::Identity(4, 4);
  mix(1, 0) = 3;  // channel 1 carries much of channel 0: an ill-conditioned covariance
  mix(3, 2) = -2;
  std::vector<SampleMatrix> out;
  for (int k = 0; k < n; ++k) {
    SampleMatrix w(200, 4);
    for (int i = 0; i < w.size(); ++i) w.data()[i] = g(gen);
    out.push_back(w * mix.transpose());
  }
  return out;
}

}  // namespace

TEST(EuclideanAlignment, TransformWhitensTheSessionReference) {
  const auto windows = correlated_windows(30, 1);
  const Eigen::MatrixXd r = session_reference(windows);
  Eigen::MatrixXd direct = Eigen::MatrixXd::Zero(4, 4);
  for (const auto& w : windows) direct += w.cast<double>().transpose() * w.cast<double>() / 200.0;
  EXPECT_LT((r - direct / 30.0).cwiseAbs().maxCoeff(), 1e-9);
  const Eigen::MatrixXd a = alignment_transform(r, 0.0);
  EXPECT_LT((a * r * a.transpose() - Eigen::MatrixXd::Identity(4, 4)).cwiseAbs().maxCoeff(), 1e-9);
  // Aligned windows have the identity as their mean covariance.
  std::vector<SampleMatrix> aligned = windows;
  for (auto& w : aligned) apply_spatial_transform(w, a);
  EXPECT_LT((session_reference(aligned) - Eigen::MatrixXd::Identity(4, 4)).cwiseAbs().maxCoeff(), 1e-4);
  // Shrinkage bounds the gain on the weakest direction; a scale multiplies rows.
  const double gain_plain = Eigen::JacobiSVD<Eigen::MatrixXd>(a).singularValues()(0);
  const double gain_shrunk = Eigen::JacobiSVD<Eigen::MatrixXd>(alignment_transform(r, 0.5)).singularValues()(0);
  EXPECT_LT(gain_shrunk, gain_plain);
  Eigen::VectorXd scale(4);
  scale << 1, 2, 3, 4;
  EXPECT_LT((alignment_transform(r, 0.0, scale) - scale.asDiagonal() * a).cwiseAbs().maxCoeff(), 1e-12);
}

TEST(EuclideanAlignment, RunningMeanEqualsOffline) {
  const auto windows = correlated_windows(10, 2);
  RunningAlignment running(4);
  EXPECT_LT((running.matrix() - Eigen::MatrixXd::Identity(4, 4)).cwiseAbs().maxCoeff(), 0.0 + 1e-15);
  for (const auto& w : windows) running.add(w);
  EXPECT_EQ(running.count(), 10);
  EXPECT_LT((running.matrix() - inverse_square_root(session_reference(windows))).cwiseAbs().maxCoeff(), 1e-9);
}

TEST(EuclideanAlignment, BadInputIsNamed) {
  const auto message = [](auto fn) {
    try {
      fn();
    } catch (const EegError& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  EXPECT_NE(message([] { session_reference({}); }).find("no windows"), std::string::npos);
  Eigen::MatrixXd nan = Eigen::MatrixXd::Identity(3, 3);
  nan(1, 1) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_NE(message([&] { inverse_square_root(nan); }).find("NaN"), std::string::npos);
  EXPECT_NE(message([] { inverse_square_root(Eigen::MatrixXd::Zero(3, 3)); }).find("no positive eigenvalue"),
            std::string::npos);
  SampleMatrix w = SampleMatrix::Ones(10, 3);
  EXPECT_NE(message([&] { apply_spatial_transform(w, Eigen::MatrixXd::Identity(4, 4)); }).find("3 channels"),
            std::string::npos);
  EXPECT_NE(message([] { alignment_transform(Eigen::MatrixXd::Identity(2, 2), 1.5); }).find("shrinkage"),
            std::string::npos);
}
