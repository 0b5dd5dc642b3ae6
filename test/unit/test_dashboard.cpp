// Dashboard rendering: the frame is read back pixel by pixel, so every check is about what a
// person would see (a trace that moves, a bar that is taller, text that is there).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "bla_drone/dashboard/cue_view.h"
#include "bla_drone/dashboard/dashboard.h"

namespace {

using namespace bla::dashboard;

const std::vector<std::string> kLabels{"Fz", "C3", "Cz", "C4", "EOG-left"};

// n samples of 5 channels: a 10 Hz sine of `amplitude` uV on the shown channels, phase by time.
std::vector<float> chunk(std::size_t n, std::int64_t t0, double amplitude = 20.0) {
  std::vector<float> out(n * kLabels.size());
  for (std::size_t r = 0; r < n; ++r)
    for (std::size_t c = 0; c < kLabels.size(); ++c)
      out[r * kLabels.size() + c] = static_cast<float>(
          amplitude *
          std::sin(2 * M_PI * 10.0 * static_cast<double>(t0 + static_cast<std::int64_t>(r)) / 250.0 + c));
  return out;
}

int differing_pixels(const cv::Mat& a, const cv::Mat& b, const cv::Rect& r) {
  cv::Mat diff;
  cv::absdiff(a(r), b(r), diff);
  cv::Mat gray;
  cv::cvtColor(diff, gray, cv::COLOR_BGR2GRAY);
  return cv::countNonZero(gray);
}

// Pixels of the centre column of a probability slot that are not the empty slot's grey.
int bar_height(const cv::Mat& frame, const cv::Rect& slot) {
  const int x = slot.x + slot.width / 2;
  int filled = 0;
  for (int y = slot.y; y < slot.y + slot.height; ++y) {
    const cv::Vec3b p = frame.at<cv::Vec3b>(y, x);
    if (!(p[0] == 60 && p[1] == 60 && p[2] == 60)) ++filled;
  }
  return filled;
}

// Pixels clearly brighter than the panels: text and drawn marks.
int bright_pixels(const cv::Mat& frame, const cv::Rect& r) {
  cv::Mat gray;
  cv::cvtColor(frame(r), gray, cv::COLOR_BGR2GRAY);
  cv::Mat mask = gray > 120;
  return cv::countNonZero(mask);
}

// Pixels of the trace colour (green well above red and blue) and their vertical extent.
struct TracePixels {
  int count = 0, top = 1 << 30, bottom = -1;
};
TracePixels trace_pixels(const cv::Mat& frame, const cv::Rect& r) {
  TracePixels t;
  for (int y = r.y; y < r.y + r.height; ++y)
    for (int x = r.x; x < r.x + r.width; ++x) {
      const cv::Vec3b p = frame.at<cv::Vec3b>(y, x);
      if (p[1] > 120 && p[1] > p[0] + 50 && p[1] > p[2] + 50) {
        ++t.count;
        t.top = std::min(t.top, y);
        t.bottom = std::max(t.bottom, y);
      }
    }
  return t;
}

TEST(Dashboard, RendersAFrameOfTheRequestedSize) {
  DashboardOptions o;
  o.width = 960;
  o.height = 540;
  Dashboard d(o);
  const cv::Mat frame = d.render();
  EXPECT_EQ(frame.cols, 960);
  EXPECT_EQ(frame.rows, 540);
  EXPECT_EQ(frame.type(), CV_8UC3);
  const cv::Rect all(0, 0, 960, 540);
  for (const cv::Rect& r : {d.eeg_rect(), d.band_rect(), d.mapping_rect(), d.action_rect(),
                            d.probability_slot(0), d.probability_slot(3)})
    EXPECT_EQ((r & all), r) << "a panel leaves the frame";
  EXPECT_THROW(Dashboard(DashboardOptions{100, 100}), DashboardError);
}

TEST(Dashboard, TraceRegionChangesWhenSamplesArrive) {
  Dashboard d;
  const cv::Mat empty = d.render();
  d.add_samples(chunk(250, 0), 250, kLabels, 250.0);
  const cv::Mat one = d.render();
  EXPECT_GT(differing_pixels(empty, one, d.eeg_rect()), 500);
  d.add_samples(chunk(50, 250), 50, kLabels, 250.0);
  const cv::Mat two = d.render();
  EXPECT_GT(differing_pixels(one, two, d.eeg_rect()), 100) << "the trace did not scroll";
  EXPECT_EQ(d.samples_seen(), 300);
  EXPECT_THROW(d.add_samples(chunk(10, 0), 11, kLabels, 250.0), DashboardError);
}

TEST(Dashboard, BandPowerFollowsTheSignal) {
  Dashboard d;
  d.add_samples(chunk(500, 0, 20.0), 500, kLabels, 250.0);
  const std::vector<BandPower> bp = d.band_powers();
  ASSERT_EQ(bp.size(), 3u);
  for (const BandPower& b : bp) {
    ASSERT_TRUE(b.valid) << b.channel;
    // A 10 Hz sine of 20 uV: mean power 200 uV^2, all of it in the mu band.
    EXPECT_NEAR(b.mu, 200.0, 20.0) << b.channel;
    EXPECT_LT(b.beta, 2.0) << b.channel;
  }
}

TEST(Dashboard, ProbabilityBarHeightFollowsTheProbability) {
  Dashboard d;
  TokensView t;
  t.probabilities = {0.1f, 0.6f, 0.2f, 0.1f};
  t.predicted_class = 1;
  t.true_class = 2;
  t.window_kind = "cue";
  d.set_tokens(t);
  const cv::Mat a = d.render();
  const int h0 = bar_height(a, d.probability_slot(0)), h1 = bar_height(a, d.probability_slot(1));
  const int h2 = bar_height(a, d.probability_slot(2));
  EXPECT_GT(h1, h2);
  EXPECT_GT(h2, h0);
  EXPECT_NEAR(h1, 0.6 * d.probability_slot(1).height, 2.0);
  // Class 0 more likely now: its bar grows.
  t.probabilities = {0.7f, 0.1f, 0.1f, 0.1f};
  t.predicted_class = 0;
  d.set_tokens(t);
  const cv::Mat b = d.render();
  EXPECT_GT(bar_height(b, d.probability_slot(0)), h0 + 50);
  EXPECT_LT(bar_height(b, d.probability_slot(1)), h1);
}

TEST(Dashboard, MappingAndActionTextIsShown) {
  Dashboard d;
  const cv::Mat before = d.render();
  MappingView m;
  m.classes = {"left_hand", "right_hand", "feet", "tongue"};
  m.actions = {"forward", "backward", "ascend", "descend"};
  m.index = 17;
  d.set_mapping(m);
  ActionView a;
  a.action = "forward";
  a.tokens = {2, 1, 1};
  a.mi_class = "left_hand";
  a.policy_ms = 42.0;
  a.end_to_end_ms = 80.0;
  d.set_action(a);
  const cv::Mat after = d.render();
  EXPECT_GT(bright_pixels(after, d.mapping_rect()), bright_pixels(before, d.mapping_rect()) + 200);
  EXPECT_GT(bright_pixels(after, d.action_rect()), bright_pixels(before, d.action_rect()) + 100);
  EXPECT_GT(differing_pixels(before, after, d.action_rect()), 100);
}

TEST(Dashboard, NanSampleNeitherCrashesNorPoisonsThePlot) {
  Dashboard clean, dirty;
  std::vector<float> data = chunk(500, 0);
  clean.add_samples(data, 500, kLabels, 250.0);
  // One NaN and one Inf on Cz (column 2), far from the end of the trace.
  data[100 * kLabels.size() + 2] = std::numeric_limits<float>::quiet_NaN();
  data[101 * kLabels.size() + 2] = std::numeric_limits<float>::infinity();
  dirty.add_samples(data, 500, kLabels, 250.0);
  const cv::Mat a = clean.render(), b = dirty.render();
  // The traces still fill their lanes (the scale ignores the bad values): as many trace
  // pixels, over the same vertical extent. A poisoned scale would blank or flatten Cz's lane.
  const cv::Rect eeg = clean.eeg_rect();
  const TracePixels pa = trace_pixels(a, eeg), pb = trace_pixels(b, eeg);
  ASSERT_GT(pa.count, 1000);
  EXPECT_GT(pb.count, pa.count * 9 / 10);
  EXPECT_NEAR(pb.top, pa.top, 3);
  EXPECT_NEAR(pb.bottom, pa.bottom, 3);
  const std::vector<BandPower> bp = dirty.band_powers();
  ASSERT_TRUE(bp[1].valid);
  EXPECT_TRUE(std::isfinite(bp[1].mu));
  EXPECT_NEAR(bp[1].mu, clean.band_powers()[1].mu, 0.2 * clean.band_powers()[1].mu);
  // A chunk of nothing but NaN: still renders.
  std::vector<float> nan(50 * kLabels.size(), std::numeric_limits<float>::quiet_NaN());
  dirty.add_samples(nan, 50, kLabels, 250.0);
  EXPECT_NO_THROW(dirty.render());
}

// The cue screen: blank is black; the cross is white at the centre; each arrow's red lies on
// its side of the centre (left hand left, right hand right, feet below, tongue above).
TEST(CueView, CrossAndArrowsPointTheirWay) {
  using bla::eeg::CueFrame;
  CueFrame f;
  const cv::Mat blank = render_cue(f, 240);
  ASSERT_EQ(blank.rows, 240);
  EXPECT_EQ(cv::countNonZero(blank.reshape(1)), 0);
  f.display = CueFrame::Display::Fixation;
  const cv::Mat cross = render_cue(f, 240);
  EXPECT_EQ(cross.at<cv::Vec3b>(120, 120), cv::Vec3b(255, 255, 255));
  f.display = CueFrame::Display::Arrow;
  for (int c = 0; c < 4; ++c) {
    f.class_index = c;
    const cv::Mat img = render_cue(f, 240);
    double sx = 0, sy = 0, n = 0;
    for (int y = 0; y < img.rows; ++y)
      for (int x = 0; x < img.cols; ++x) {
        const cv::Vec3b p = img.at<cv::Vec3b>(y, x);
        if (p[2] > 200 && p[1] < 60) {  // red
          sx += x - 120;
          sy += y - 120;
          ++n;
        }
      }
    ASSERT_GT(n, 100) << c;
    sx /= n;
    sy /= n;
    const double want_x[4] = {-1, 1, 0, 0}, want_y[4] = {0, 0, 1, -1};
    // The arrow head carries more red than its tail: the centroid leans its way.
    EXPECT_GT(sx * want_x[c] + sy * want_y[c], 3) << c;
    EXPECT_LT(std::abs(sx * want_y[c]) + std::abs(sy * want_x[c]), 3) << c;  // and not sideways
  }
}

}  // namespace
