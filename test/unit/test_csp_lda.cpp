// CSP + LDA: learns variance differences, stays at chance on noise, decodes an easy synthetic
// subject across sessions with both multi-class schemes.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <random>

#include "bla_drone/eeg/csp_lda.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/eeg/trials.h"

using namespace bla::eeg;

namespace {

// Gaussian noise from mt19937_64 (whose output the standard fixes) through Box-Muller, so the
// test data are the same with every standard library.
class Noise {
 public:
  explicit Noise(std::uint64_t seed) : gen_(seed) {}
  double uniform() { return static_cast<double>(gen_() >> 11) * 0x1.0p-53; }
  double normal() {
    double u1 = uniform();
    while (u1 <= 0) u1 = uniform();
    return std::sqrt(-2 * std::log(u1)) * std::cos(2 * M_PI * uniform());
  }
  int below(int n) { return static_cast<int>(uniform() * n); }

 private:
  std::mt19937_64 gen_;
};

// (samples, channels) white noise with per-channel standard deviations.
SampleMatrix noise_window(Noise& rng, int samples, const std::vector<double>& sd) {
  SampleMatrix w(samples, static_cast<Eigen::Index>(sd.size()));
  for (int i = 0; i < samples; ++i)
    for (std::size_t c = 0; c < sd.size(); ++c) w(i, static_cast<Eigen::Index>(c)) = static_cast<float>(sd[c] * rng.normal());
  return w;
}

struct Data {
  std::vector<SampleMatrix> train, test;
  std::vector<int> train_y, test_y;
};

// T -> E windows of one synthetic subject (2.5-6.0 s, 875 x 22), rejected trials left out.
Data subject_data(int subject) {
  Data d;
  SyntheticOptions opt;
  const Recording t = synthesize_session(subject, 'T', opt);
  std::vector<int> labels;
  const Recording e = synthesize_session(subject, 'E', opt, &labels);
  for (const Trial& tr : extract_trials(t)) {
    d.train.push_back(trial_window(t, tr));
    d.train_y.push_back(tr.label);
  }
  TrialOptions to;
  to.true_labels = labels;
  for (const Trial& tr : extract_trials(e, to)) {
    d.test.push_back(trial_window(e, tr));
    d.test_y.push_back(tr.label);
  }
  return d;
}

const Data& easy_subject() {
  static const Data data = [] {
    int best = 1;
    for (int s = 2; s <= 9; ++s)
      if (synthetic_subject(s).erd_depth > synthetic_subject(best).erd_depth) best = s;
    return subject_data(best);
  }();
  return data;
}

}  // namespace

TEST(CspLda, LearnsAVarianceDifference) {
  Noise rng(1);
  std::vector<SampleMatrix> train, test;
  std::vector<int> ytrain, ytest;
  for (int i = 0; i < 200; ++i) {
    const int y = i % 2;
    std::vector<double> sd(8, 1.0);
    sd[y] = 2.0;  // class 0: channel 0 louder, class 1: channel 1 louder
    (i < 100 ? train : test).push_back(noise_window(rng, 300, sd));
    (i < 100 ? ytrain : ytest).push_back(y);
  }
  CspLda model;
  model.fit(train, ytrain);
  EXPECT_EQ(model.n_classes(), 2);
  EXPECT_GT(model.accuracy(test, ytest), 0.95);
  // Copies predict alike; fitting is deterministic.
  CspLda copy = model;
  EXPECT_EQ(copy.predict(test), model.predict(test));
  CspLda again;
  again.fit(train, ytrain);
  EXPECT_EQ(again.predict(test), model.predict(test));
}

TEST(CspLda, ChanceOnNoiseWithRandomLabels) {
  Noise rng(7);
  const std::vector<double> sd(22, 10.0);
  std::vector<SampleMatrix> train, test;
  std::vector<int> ytrain, ytest;
  for (int i = 0; i < 240; ++i) {
    train.push_back(noise_window(rng, 875, sd));
    ytrain.push_back(i % 4);
  }
  for (int i = 0; i < 400; ++i) {
    test.push_back(noise_window(rng, 875, sd));
    ytest.push_back(rng.below(4));
  }
  for (auto scheme : {CspLdaOptions::Scheme::OneVsRest, CspLdaOptions::Scheme::Pairwise}) {
    CspLdaOptions opt;
    opt.scheme = scheme;
    CspLda model(opt);
    model.fit(train, ytrain);
    EXPECT_EQ(model.n_classes(), 4);
    EXPECT_LT(model.accuracy(test, ytest), 0.35);
  }
}

TEST(CspLda, DecodesAnEasySyntheticSubjectAcrossSessions) {
  const Data& d = easy_subject();
  ASSERT_GT(d.train.size(), 250u);
  ASSERT_GT(d.test.size(), 250u);
  CspLda ovr;
  ovr.fit(d.train, d.train_y);
  const double acc_ovr = ovr.accuracy(d.test, d.test_y);
  EXPECT_GT(acc_ovr, 0.6);

  CspLdaOptions opt;
  opt.scheme = CspLdaOptions::Scheme::Pairwise;
  CspLda pairwise(opt);
  pairwise.fit(d.train, d.train_y);
  EXPECT_GT(pairwise.accuracy(d.test, d.test_y), 0.6);
  // Every class gets predicted.
  std::vector<int> counts(4, 0);
  for (int p : pairwise.predict(d.test)) ++counts[p];
  for (int c = 0; c < 4; ++c) EXPECT_GT(counts[c], 10);
}

TEST(CspLda, RejectsBadInput) {
  CspLda model;
  SampleMatrix w = SampleMatrix::Zero(100, 4);
  EXPECT_THROW(model.predict(w), std::logic_error);
  EXPECT_THROW(model.fit({w, w}, {0}), std::invalid_argument);
  EXPECT_THROW(model.fit({w, w}, {0, 0}), std::invalid_argument);  // one class only
  EXPECT_THROW(CspLda(CspLdaOptions{CspLdaOptions::Scheme::OneVsRest, 0}), std::invalid_argument);
}
