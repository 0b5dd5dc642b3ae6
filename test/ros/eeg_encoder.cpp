// rostest of eeg_encoder. The node launched by eeg_encoder.test loads its model and waits;
// this test then starts the eeg_replay binary (BLA_EEG_REPLAY) on a synthetic session at a
// fast speed, a few seconds before a run's first trial, lets it stream a dozen trials and
// stops it. Every non-rejected trial whose window was streamed must come back as exactly one
// BrainTokens message with the trial's cue and the right window, stamp and shapes. Malformed
// chunks sent first must be dropped without harm.
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <mutex>
#include <numeric>
#include <string>
#include <vector>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/EegChunk.h"
#include "bla_drone/eeg/replay.h"
#include "bla_drone/eeg/trials.h"
#include "bla_drone/ros/brain_tokens.h"

namespace {

using bla_drone::BrainTokens;
using bla_drone::EegChunk;

struct Received {
  std::mutex mutex;
  std::vector<BrainTokens::ConstPtr> tokens, sliding;
  ros::WallTime last_sliding;
  void on_sliding(const BrainTokens::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    sliding.push_back(m);
    last_sliding = ros::WallTime::now();
  }
  std::vector<EegChunk::ConstPtr> chunks;
  void on_tokens(const BrainTokens::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    tokens.push_back(m);
  }
  void on_chunk(const EegChunk::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    chunks.push_back(m);
  }
  std::int64_t covered_end() {
    std::lock_guard<std::mutex> lock(mutex);
    return chunks.empty() ? -1
                          : static_cast<std::int64_t>(chunks.back()->first_sample + chunks.back()->n_samples);
  }
};

// The replay binary in our namespace; its stdout and stderr go to ours (the test log).
pid_t start_replay(const std::vector<std::string>& ros_args) {
  const pid_t pid = fork();
  if (pid == 0) {
    std::vector<std::string> args = {BLA_EEG_REPLAY};
    args.insert(args.end(), ros_args.begin(), ros_args.end());
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    _exit(127);
  }
  return pid;
}

void stop(pid_t pid) {
  if (pid <= 0) return;
  kill(pid, SIGINT);
  for (int i = 0; i < 100; ++i) {
    if (waitpid(pid, nullptr, WNOHANG) == pid) return;
    ros::WallDuration(0.05).sleep();
  }
  kill(pid, SIGKILL);
  waitpid(pid, nullptr, 0);
}

TEST(BrainTokensConversion, RoundTripAndSizeErrors) {
  bla::encoder::EncodeResult r;
  r.tokens.resize(5, 128);  // (5, 128)
  for (Eigen::Index i = 0; i < r.tokens.size(); ++i) r.tokens.data()[i] = static_cast<float>(i) * 0.5f;
  r.probabilities = Eigen::Vector4f(0.1f, 0.2f, 0.6f, 0.1f);
  r.predicted_class = 2;
  bla::conversions::WindowInfo info;
  info.stamp = ros::Time(12, 500);
  info.window_end_sample = 4242;
  info.true_class = 3;
  info.window_kind = "sliding";
  info.encode_ms = 1.25;
  const BrainTokens m = bla::conversions::to_msg(r, info);
  EXPECT_EQ(m.header.stamp, info.stamp);
  EXPECT_EQ(m.window_end_sample, 4242u);
  EXPECT_EQ(m.n_tokens, 5);
  EXPECT_EQ(m.dim, 128);
  EXPECT_EQ(m.true_class, 3);
  EXPECT_EQ(m.predicted_class, 2);
  EXPECT_EQ(m.window_kind, "sliding");
  EXPECT_FLOAT_EQ(m.encode_ms, 1.25f);
  // Row-major: token 1, feature 3 is value 128 + 3.
  const std::vector<float> v = bla::conversions::brain_tokens_from_msg(m, 5, 128);
  ASSERT_EQ(v.size(), 640u);
  EXPECT_FLOAT_EQ(v[128 + 3], (128 + 3) * 0.5f);
  const bla::encoder::EncodeResult back = bla::conversions::encode_result_from_msg(m);
  EXPECT_TRUE(back.tokens == r.tokens);
  EXPECT_TRUE(back.probabilities == r.probabilities);

  BrainTokens bad = m;
  bad.embeddings.pop_back();
  try {
    bla::conversions::brain_tokens_from_msg(bad);
    FAIL() << "no error for 639 values";
  } catch (const bla::conversions::BrainTokensError& e) {
    EXPECT_NE(std::string(e.what()).find("n_tokens 5 x dim 128 = 640 but embeddings has 639"),
              std::string::npos)
        << e.what();
  }
  EXPECT_THROW(bla::conversions::brain_tokens_from_msg(m, 4, 128), bla::conversions::BrainTokensError);
  EXPECT_NO_THROW(bla::conversions::brain_tokens_from_msg(m, -1, 128));
}

TEST(EegEncoder, OneBrainTokenMessagePerStreamedTrial) {
  ros::NodeHandle nh;  // the namespace of the encoder (eeg_encoder.test)
  ros::NodeHandle pnh("~");
  std::string source = "synthetic:A02T";
  double speed = 20;
  int n_trials = 12, first_trial = 0;
  double hop = 2.0;
  pnh.param("sliding_hop", hop, hop);
  pnh.param("source", source, source);
  pnh.param("speed", speed, speed);
  pnh.param("trials", n_trials, n_trials);
  pnh.param("first_trial", first_trial, first_trial);

  Received rx;
  ros::Subscriber tokens_sub = nh.subscribe("bla/brain_tokens", 1000, &Received::on_tokens, &rx);
  ros::Subscriber sliding_sub = nh.subscribe("bla/brain_tokens_sliding", 1000, &Received::on_sliding, &rx);
  ros::Subscriber raw_sub = nh.subscribe("eeg/raw", 20000, &Received::on_chunk, &rx);
  ros::Publisher bad_pub = nh.advertise<EegChunk>("eeg/raw", 10);
  ros::AsyncSpinner spinner(2);
  spinner.start();

  // The encoder is up once it advertises (after loading its model) and listens to eeg/raw.
  const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(60.0);
  while ((tokens_sub.getNumPublishers() == 0 || sliding_sub.getNumPublishers() == 0) &&
         ros::WallTime::now() < give_up && ros::ok())
    ros::WallDuration(0.05).sleep();
  ASSERT_GT(tokens_sub.getNumPublishers(), 0u) << "eeg_encoder did not come up (model not found?)";
  ros::WallDuration(1.0).sleep();  // its subscriptions follow the advertisement

  // Malformed chunks: data of the wrong size, and a channel set without C3. Dropped, logged.
  EegChunk bad;
  bad.first_sample = 0;
  bad.sample_rate = 250;
  bad.channels = {"C3", "Cz", "C4"};
  bad.n_samples = 10;
  bad.data.assign(29, 1.f);
  bad_pub.publish(bad);
  bad.channels = {"Fz", "Cz", "C4"};
  bad.data.assign(30, 1.f);
  bad_pub.publish(bad);
  ros::WallDuration(0.3).sleep();
  {
    std::lock_guard<std::mutex> lock(rx.mutex);
    rx.chunks.clear();  // ours, delivered to this test as well
  }

  // The session as the replay plays it, and where the chosen run's trials lie.
  const bla::eeg::Recording rec = bla::eeg::load_source(bla::eeg::ReplaySource::parse(source));
  bla::eeg::TrialOptions all_trials;
  all_trials.include_rejected = true;
  const std::vector<bla::eeg::Trial> trials = bla::eeg::extract_trials(rec, all_trials);
  const std::size_t first = static_cast<std::size_t>(first_trial);
  ASSERT_LT(first + n_trials, trials.size());
  // 10 s before the first trial (0.5 s at 20x): the replay starts once one subscriber of
  // each topic is connected, and the others connect within that lead-in.
  const std::int64_t start_sample = trials[first].start_sample - 2500;
  ASSERT_TRUE(first == 0 || trials[first - 1].start_sample + 1500 < start_sample)
      << "another trial lies in the lead-in: choose first_trial at the start of a run";
  const std::int64_t want_end = trials[first + n_trials - 1].start_sample + 1500 + 250;

  const pid_t replay =
      start_replay({"__name:=eeg_replay_for_test", "_source:=" + source, "_speed:=" + std::to_string(speed),
                    "_start_offset:=" + std::to_string(start_sample / rec.sample_rate),
                    "_wait_for_subscribers:=10.0", "_chunk_size:=10"});
  const double wall = static_cast<double>(want_end - start_sample) / rec.sample_rate / speed;
  const ros::WallTime stream_limit = ros::WallTime::now() + ros::WallDuration(20.0 + 3 * wall);
  while (rx.covered_end() < want_end && ros::WallTime::now() < stream_limit && ros::ok())
    ros::WallDuration(0.02).sleep();
  stop(replay);
  ros::WallDuration(1.5).sleep();  // the encoders work through their queues
  for (int i = 0; i < 100; ++i) {  // the sliding one has more to do: until it is quiet for 1 s
    {
      std::lock_guard<std::mutex> lock(rx.mutex);
      if (!rx.sliding.empty() && (ros::WallTime::now() - rx.last_sliding).toSec() > 1.0) break;
    }
    ros::WallDuration(0.1).sleep();
  }
  spinner.stop();

  std::lock_guard<std::mutex> lock(rx.mutex);
  ASSERT_FALSE(rx.chunks.empty()) << "the replay streamed nothing";
  const std::int64_t streamed_begin = static_cast<std::int64_t>(rx.chunks.front()->first_sample);
  const std::int64_t streamed_end =
      static_cast<std::int64_t>(rx.chunks.back()->first_sample + rx.chunks.back()->n_samples);
  ASSERT_GE(streamed_end, want_end) << "the replay did not stream " << n_trials << " trials in time";
  EXPECT_GE(streamed_begin, start_sample);
  EXPECT_LT(streamed_begin, trials[first].start_sample - 250) << "the test joined the stream too late";

  // Required: trials whose window ended at least 1 s before the last streamed sample (the
  // last chunks may still be on the wire when the replay stops); optional: the rest.
  std::vector<const bla::eeg::Trial*> required, optional;
  for (const bla::eeg::Trial& t : trials) {
    if (t.rejected || t.start_sample < start_sample) continue;
    const std::int64_t end = t.start_sample + 1500;
    if (end + 250 <= streamed_end)
      required.push_back(&t);
    else if (end <= streamed_end)
      optional.push_back(&t);
  }
  ASSERT_GE(required.size(), static_cast<std::size_t>(n_trials) - 2);
  const auto& got = rx.tokens;
  ASSERT_GE(got.size(), required.size());
  EXPECT_LE(got.size(), required.size() + optional.size());
  std::printf("eeg_encoder: %zu BrainTokens for %zu required trials (+%zu optional); encode_ms", got.size(),
              required.size(), optional.size());

  std::int64_t previous = -1;
  for (std::size_t i = 0; i < got.size(); ++i) {
    const BrainTokens& m = *got[i];
    const bla::eeg::Trial* t = i < required.size() ? required[i] : optional[i - required.size()];
    ASSERT_EQ(static_cast<std::int64_t>(m.window_end_sample), t->start_sample + 625 + 874) << "message " << i;
    EXPECT_GT(static_cast<std::int64_t>(m.window_end_sample), previous);
    previous = static_cast<std::int64_t>(m.window_end_sample);
    EXPECT_EQ(m.true_class, t->label) << "message " << i;
    EXPECT_EQ(m.window_kind, "cue");
    EXPECT_EQ(m.n_tokens, 5);
    EXPECT_EQ(m.dim, 128);
    const std::vector<float> tokens = bla::conversions::brain_tokens_from_msg(m, 5, 128);
    EXPECT_TRUE(std::all_of(tokens.begin(), tokens.end(), [](float v) { return std::isfinite(v); }));
    ASSERT_EQ(m.class_probabilities.size(), 4u);
    const float sum = std::accumulate(m.class_probabilities.begin(), m.class_probabilities.end(), 0.f);
    EXPECT_NEAR(sum, 1.0f, 1e-4f);
    const auto argmax = std::max_element(m.class_probabilities.begin(), m.class_probabilities.end()) -
                        m.class_probabilities.begin();
    EXPECT_EQ(m.predicted_class, argmax);
    EXPECT_GT(m.encode_ms, 0.f);
    std::printf(" %.2f", m.encode_ms);
    // Stamp: the acquisition time of the window's last sample, from the chunk that holds it.
    for (std::size_t c = 1; c < rx.chunks.size(); ++c) {
      const EegChunk& k = *rx.chunks[c];
      if (m.window_end_sample < k.first_sample || m.window_end_sample >= k.first_sample + k.n_samples)
        continue;
      const EegChunk& prev = *rx.chunks[c - 1];
      const double pace = (k.header.stamp - prev.header.stamp).toSec() /
                          static_cast<double>(k.first_sample - prev.first_sample);
      const double expect =
          k.header.stamp.toSec() + pace * static_cast<double>(m.window_end_sample - k.first_sample);
      EXPECT_NEAR(m.header.stamp.toSec(), expect, 1e-6) << "message " << i;
    }
  }
  std::printf("\n");

  // Sliding: one window every hop from the first sample the encoder saw (in the lead-in: the
  // replay may start before that encoder's connection is up), up to the end.
  const std::int64_t h = std::llround(hop * rec.sample_rate);
  const auto& sl = rx.sliding;
  ASSERT_FALSE(sl.empty()) << "no sliding windows";
  const std::int64_t first_end = static_cast<std::int64_t>(sl.front()->window_end_sample);
  EXPECT_GE(first_end, start_sample + 874);
  EXPECT_LT(first_end, start_sample + 874 + 2500);
  const std::int64_t expect = (streamed_end - 250 - first_end) / h + 1;  // the last second may be on the wire
  EXPECT_GE(static_cast<std::int64_t>(sl.size()), expect);
  // (+1: the encoder may have got a last chunk that this test did not)
  EXPECT_LE(static_cast<std::int64_t>(sl.size()), (streamed_end - first_end) / h + 2);
  for (std::size_t i = 0; i < sl.size(); ++i) {
    EXPECT_EQ(static_cast<std::int64_t>(sl[i]->window_end_sample),
              first_end + static_cast<std::int64_t>(i) * h);
    EXPECT_EQ(sl[i]->window_kind, "sliding");
    EXPECT_EQ(sl[i]->n_tokens * sl[i]->dim, 640);
  }
  std::printf("eeg_encoder sliding: %zu windows every %.1f s (at least %lld expected)\n", sl.size(), hop,
              static_cast<long long>(expect));
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "eeg_encoder_test");
  return RUN_ALL_TESTS();
}
