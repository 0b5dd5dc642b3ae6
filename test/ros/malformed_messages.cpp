// rostest malformed_messages (malformed_messages.test: eeg_encoder, bla_policy with its actions
// on policy/action, mapping_server, dashboard and quadrotor_sim; no replay). For each kind of
// message a seeded set of malformed ones, then good ones:
//   EegChunk   (eeg_encoder, dashboard): lying sizes, no channels, n_samples 2^31, rates 0,
//              NaN, negative, infinite and another than the stream's, a channel set without
//              C3, 5,000 channels, first_sample beyond 2^62 or 2^63; tolerated by design: a
//              zero and a backwards stamp, samples going back and jumping (the stream starts
//              afresh). Then a good stream with a trial yields its brain tokens.
//   EegEvent   (eeg_encoder): samples beyond 2^62 and 2^63, a trial start far ahead of the
//              stream (dropped); codes no paradigm has, a cue without its trial with a NaN
//              duration and a binary label (ignored).
//   BrainTokens (bla_policy, dashboard): wrong n_tokens/dim/embeddings, NaN and infinite
//              embeddings, class probabilities of the wrong length, NaN or outside [0, 1],
//              predicted/true class out of range; tolerated: a zero stamp (answered with a
//              hover, counted stale). Then good tokens get their bla/action.
//   DroneAction (quadrotor_sim, dashboard): 0, 2 and 300 tokens, values 3 and 255, unknown
//              and disagreeing action names, mapping_index 840 and 65535, an unknown class;
//              the drone does not move. Then a good action flies it forward.
//   String     (mapping_server on bla/instruction): empty, blank, 1 MB, 1,001 characters,
//              random bytes, invalid UTF-8, an embedded NUL, DEL, unknown words; each
//              answered on bla/instruction_error as one printable line. Then a good one changes
//              the mapping, which bla_policy decides with.
// Every node must still be the process it was at the start (none crashed or was restarted),
// its resident memory must not have grown by more than 256 MB, and the drop counters on
// /diagnostics must have counted every rejected message. Prints one summary line: cases
// tried, rejected (counted), tolerated, crashed nodes.
#include <diagnostic_msgs/DiagnosticArray.h>
#include <gtest/gtest.h>
#include <nav_msgs/Odometry.h>
#include <ros/network.h>
#include <ros/ros.h>
#include <std_msgs/String.h>
#include <xmlrpcpp/XmlRpcClient.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <mutex>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "bla_drone/BrainTokens.h"
#include "bla_drone/DroneAction.h"
#include "bla_drone/EegChunk.h"
#include "bla_drone/EegEvent.h"
#include "bla_drone/GetMapping.h"
#include "bla_drone/Mapping.h"
#include "bla_drone/actions/actions.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/ros/graph.h"
#include "test_processes.h"

namespace {

namespace bci2a = bla::eeg::bci2a;
const float kNaN = std::numeric_limits<float>::quiet_NaN();
const float kInf = std::numeric_limits<float>::infinity();
const std::vector<std::string> kNodes = {"/eeg_encoder", "/bla_policy", "/mapping_server", "/dashboard",
                                         "/quadrotor_sim"};

struct Tally {
  int tried = 0, rejected = 0, tolerated = 0, crashed = 0;
} tally;

using bla_test::wait_for;

void sleep_s(double s) { ros::WallDuration(s).sleep(); }

using bla::ros_graph::node_pid;

// Resident memory of a process in kB (VmRSS), -1 when it is gone.
long rss_kb(int pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stol(line.substr(6));
  return -1;
}

// Everything the nodes publish that the test reads, kept by the AsyncSpinner's callbacks.
struct Received {
  std::mutex mutex;
  std::map<std::string, std::map<std::string, std::string>> diagnostics;  // status -> key -> value
  std::vector<bla_drone::BrainTokens> tokens;
  std::vector<bla_drone::DroneAction> actions;  // bla_policy's, on policy/action
  std::vector<bla_drone::Mapping> mappings;
  std::vector<std::string> errors;
  nav_msgs::Odometry odom;
  int n_odom = 0;

  void on_diagnostics(const diagnostic_msgs::DiagnosticArray::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    for (const auto& s : m->status)
      for (const auto& kv : s.values) diagnostics[s.name][kv.key] = kv.value;
  }
  void on_tokens(const bla_drone::BrainTokens::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    tokens.push_back(*m);
  }
  void on_action(const bla_drone::DroneAction::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    actions.push_back(*m);
  }
  void on_mapping(const bla_drone::Mapping::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    mappings.push_back(*m);
  }
  void on_error(const std_msgs::String::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    errors.push_back(m->data);
  }
  void on_odom(const nav_msgs::Odometry::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex);
    odom = *m;
    ++n_odom;
  }

  // A counter's total on /diagnostics, -1 before it was reported.
  long long counter(const std::string& status, const std::string& key) {
    std::lock_guard<std::mutex> lock(mutex);
    const auto s = diagnostics.find(status);
    if (s == diagnostics.end()) return -1;
    const auto v = s->second.find(key);
    return v == s->second.end() ? -1 : std::stoll(v->second);
  }
  const bla_drone::DroneAction* action_for(std::uint64_t window) {
    for (const auto& a : actions)
      if (a.window_end_sample == window) return &a;
    return nullptr;
  }
  geometry_msgs::Point position() {
    std::lock_guard<std::mutex> lock(mutex);
    return odom.pose.pose.position;
  }
};

struct Harness {
  ros::NodeHandle nh;
  Received rx;
  ros::Publisher chunk_pub, event_pub, tokens_pub, action_pub, instruction_pub;
  std::vector<ros::Subscriber> subs;
  std::map<std::string, int> pids;
  std::map<std::string, long> rss;
  std::mt19937 rng;

  Harness() {
    int seed = 16;
    ros::param::param("~seed", seed, seed);
    rng.seed(static_cast<unsigned>(seed));
    chunk_pub = nh.advertise<bla_drone::EegChunk>("eeg/raw", 1000);
    event_pub = nh.advertise<bla_drone::EegEvent>("eeg/events", 100);
    tokens_pub = nh.advertise<bla_drone::BrainTokens>("bla/brain_tokens", 100);
    action_pub = nh.advertise<bla_drone::DroneAction>("bla/action", 100);
    instruction_pub = nh.advertise<std_msgs::String>("bla/instruction", 100);
    subs.push_back(nh.subscribe("/diagnostics", 100, &Received::on_diagnostics, &rx));
    subs.push_back(nh.subscribe("bla/brain_tokens", 100, &Received::on_tokens, &rx));
    subs.push_back(nh.subscribe("policy/action", 100, &Received::on_action, &rx));
    subs.push_back(nh.subscribe("bla/mapping", 10, &Received::on_mapping, &rx));
    subs.push_back(nh.subscribe("bla/instruction_error", 100, &Received::on_error, &rx));
    subs.push_back(nh.subscribe("odom", 10, &Received::on_odom, &rx));
  }

  // Waits until a counter has grown by `expected` over `base` (up to `seconds`); adds the
  // growth seen, at most `expected`, to the rejected tally.
  long long expect_counted(const std::string& status, const std::string& key, long long base, int expected,
                           double seconds = 8) {
    wait_for([&] { return rx.counter(status, key) >= base + expected; }, seconds);
    const long long grown = rx.counter(status, key) - base;
    EXPECT_EQ(grown, expected) << status << " / " << key;
    return grown;
  }

  // A good chunk: `n` samples of the 22 BCI IV 2a channels, noise of 10 uV.
  bla_drone::EegChunk chunk(std::uint64_t first, std::uint32_t n, ros::Time stamp) {
    bla_drone::EegChunk c;
    c.header.stamp = stamp;
    c.first_sample = first;
    c.sample_rate = 250.0f;
    for (const char* ch : bci2a::kEegChannels) c.channels.push_back(ch);
    c.n_samples = n;
    std::normal_distribution<float> noise(0.0f, 10.0f);
    c.data.resize(static_cast<std::size_t>(n) * c.channels.size());
    for (float& v : c.data) v = noise(rng);
    return c;
  }

  bla_drone::BrainTokens tokens(std::uint64_t window) {
    bla_drone::BrainTokens t;
    t.header.stamp = ros::Time::now();
    t.window_end_sample = window;
    t.n_tokens = 5;
    t.dim = 128;
    std::normal_distribution<float> noise(0.0f, 1.0f);
    t.embeddings.resize(640);
    for (float& v : t.embeddings) v = noise(rng);
    t.class_probabilities = {0.7f, 0.1f, 0.1f, 0.1f};
    t.predicted_class = 0;
    t.true_class = -1;
    t.window_kind = "cue";
    t.encode_ms = 1.0f;
    return t;
  }
};

Harness* h = nullptr;

template <class Pub>
void wait_subscribers(const Pub& pub, std::uint32_t n) {
  ASSERT_TRUE(wait_for([&] { return pub.getNumSubscribers() >= n; }, 30))
      << pub.getTopic() << " has " << pub.getNumSubscribers() << " subscribers, expected " << n;
  sleep_s(0.3);
}

TEST(MalformedMessages, NodesComeUp) {
  for (const std::string& node : kNodes) {
    ASSERT_TRUE(wait_for([&] { return node_pid(node) > 0; }, 60)) << node << " did not start";
    h->pids[node] = node_pid(node);
    h->rss[node] = rss_kb(h->pids[node]);
  }
  // Each node's status is on /diagnostics, with its drop counters.
  const std::vector<std::pair<std::string, std::string>> statuses = {
      {"eeg_encoder: windows", "chunks dropped"},          {"bla_policy: decisions", "inputs dropped"},
      {"mapping_server: instructions", "instructions rejected"}, {"dashboard: inputs", "chunks dropped"},
      {"quadrotor_sim: flight", "commands ignored"}};
  for (const auto& sk : statuses)
    EXPECT_TRUE(wait_for([&] { return h->rx.counter(sk.first, sk.second) == 0; }, 30))
        << sk.first << " / " << sk.second << " not reported";
  ASSERT_TRUE(wait_for([&] {
    std::lock_guard<std::mutex> lock(h->rx.mutex);
    return !h->rx.mappings.empty() && h->rx.n_odom > 0;
  }, 30)) << "no bla/mapping or odom";
}

TEST(MalformedMessages, EegChunksAndEvents) {
  Harness& t = *h;
  wait_subscribers(t.chunk_pub, 2);  // eeg_encoder, dashboard
  wait_subscribers(t.event_pub, 1);
  const long long enc_base = t.rx.counter("eeg_encoder: windows", "chunks dropped");
  const long long dash_base = t.rx.counter("dashboard: inputs", "chunks dropped");
  const long long ev_base = t.rx.counter("eeg_encoder: windows", "events dropped");
  const long long ign_base = t.rx.counter("eeg_encoder: windows", "events ignored");
  const long long skip_base = t.rx.counter("eeg_encoder: windows", "windows skipped");
  const ros::Time now = ros::Time::now();

  // Tolerated by design: stamps the stream paces around, samples that go back or jump.
  std::uint64_t s = 1000;
  std::vector<bla_drone::EegChunk> tolerated;
  tolerated.push_back(t.chunk(s, 25, now));
  tolerated.push_back(t.chunk(s + 25, 25, ros::Time(0, 0)));               // zero stamp
  tolerated.push_back(t.chunk(s + 50, 25, now - ros::Duration(100.0)));   // stamp going back
  tolerated.push_back(t.chunk(s + 10, 25, now));                          // samples going back
  tolerated.push_back(t.chunk(s + 1000000000ull, 25, now));               // a jump of 10^9 samples
  for (const auto& c : tolerated) {
    t.chunk_pub.publish(c);
    sleep_s(0.02);
  }
  // Rejected by both (conversions::check_chunk).
  std::vector<bla_drone::EegChunk> bad;
  {
    auto c = t.chunk(s, 25, now);
    c.data.resize(24 * 22);  // n_samples x channels != data
    bad.push_back(c);
    c = t.chunk(s, 25, now);
    c.channels.clear();
    c.data.clear();
    bad.push_back(c);
    c = t.chunk(s, 25, now);
    c.n_samples = 1u << 31;  // with 550 values
    bad.push_back(c);
    c.n_samples = 0xffffffffu;
    c.data.clear();
    bad.push_back(c);
    for (const float rate : {0.0f, kNaN, -250.0f, kInf, 1e9f}) {
      c = t.chunk(s, 25, now);
      c.sample_rate = rate;
      bad.push_back(c);
    }
    c = t.chunk(s, 25, now);
    c.first_sample = (1ull << 63) + 5;
    bad.push_back(c);
    c.first_sample = (1ull << 62) + 1;
    bad.push_back(c);
    c = t.chunk(s, 1, now);
    c.channels.assign(5000, "C3");
    c.data.assign(5000, 1.0f);
    bad.push_back(c);
    c = t.chunk(s, 25, now);
    c.n_samples = 0;
    c.data.clear();
    bad.push_back(c);
  }
  const int both = static_cast<int>(bad.size());
  // Rejected by the encoder's stream only (the dashboard draws them): another rate, no C3.
  {
    auto c = t.chunk(s, 25, now);
    c.sample_rate = 500.0f;
    bad.push_back(c);
    c = t.chunk(s, 25, now);
    c.channels[7] = "T7";  // C3
    bad.push_back(c);
  }
  for (const auto& c : bad) {
    t.chunk_pub.publish(c);
    sleep_s(0.02);
  }
  // Events: dropped (out of reach), ignored (unused).
  std::vector<bla_drone::EegEvent> events(6);
  events[0].sample = (1ull << 63) + 1;
  events[0].code = 768;
  events[1].sample = (1ull << 62) + 7;
  events[1].code = 768;
  events[2].sample = s + 1000000000ull + 10000000ull;  // 10^7 samples ahead of the stream
  events[2].code = 768;
  events[3].sample = s + 1000000000ull;
  events[3].code = 65535;
  events[4].sample = s + 1000000000ull;
  events[4].code = 0;
  events[5].sample = s + 1000000000ull + 5;
  events[5].code = 769;  // a cue without its trial start
  events[5].duration = kNaN;
  events[5].label.assign(10000, '\0');
  for (std::size_t i = 0; i < events[5].label.size(); ++i) events[5].label[i] = static_cast<char>(t.rng() & 0xff);
  for (const auto& e : events) {
    t.event_pub.publish(e);
    sleep_s(0.02);
  }
  tally.tried += static_cast<int>(tolerated.size() + bad.size() + events.size());
  tally.tolerated += static_cast<int>(tolerated.size());
  tally.rejected += static_cast<int>(t.expect_counted("eeg_encoder: windows", "chunks dropped", enc_base,
                                                      static_cast<int>(bad.size())));
  t.expect_counted("dashboard: inputs", "chunks dropped", dash_base, both);
  tally.rejected += static_cast<int>(t.expect_counted("eeg_encoder: windows", "events dropped", ev_base, 3));
  tally.rejected += static_cast<int>(t.expect_counted("eeg_encoder: windows", "events ignored", ign_base, 3));
  // The going back and the jump each started the stream afresh, reported as a skipped window.
  EXPECT_TRUE(wait_for([&] { return t.rx.counter("eeg_encoder: windows", "windows skipped") >= skip_base + 2; }, 5));

  // A good stream after all that: a trial, and its window's brain tokens.
  const std::uint64_t g = 5000000, trial = g + 250;
  std::size_t tokens_before;
  {
    std::lock_guard<std::mutex> lock(t.rx.mutex);
    tokens_before = t.rx.tokens.size();
  }
  const ros::Time t0 = ros::Time::now();
  const auto stamp = [&](std::uint64_t sample) { return t0 + ros::Duration(static_cast<double>(sample - g) / 250.0); };
  std::uint64_t next = g;
  for (; next < trial; next += 25) t.chunk_pub.publish(t.chunk(next, 25, stamp(next)));
  sleep_s(0.5);  // the stream has begun at g before the trial's events come
  bla_drone::EegEvent start, cue;
  start.sample = trial;
  start.code = 768;
  cue.sample = trial + 500;
  cue.code = 770;  // right hand
  t.event_pub.publish(start);
  t.event_pub.publish(cue);
  sleep_s(0.3);
  for (; next < trial + 1600; next += 25) {
    t.chunk_pub.publish(t.chunk(next, 25, stamp(next)));
    sleep_s(0.002);
  }
  const std::uint64_t window_end = trial + 625 + 875 - 1;
  ASSERT_TRUE(wait_for([&] {
    std::lock_guard<std::mutex> lock(t.rx.mutex);
    for (std::size_t i = tokens_before; i < t.rx.tokens.size(); ++i)
      if (t.rx.tokens[i].window_end_sample == window_end) return true;
    return false;
  }, 20)) << "no brain tokens for the good trial after the malformed chunks";
  {
    std::lock_guard<std::mutex> lock(t.rx.mutex);
    for (std::size_t i = tokens_before; i < t.rx.tokens.size(); ++i)
      if (t.rx.tokens[i].window_end_sample == window_end) {
        EXPECT_EQ(t.rx.tokens[i].true_class, 1);
        EXPECT_EQ(t.rx.tokens[i].n_tokens, 5);
        EXPECT_EQ(t.rx.tokens[i].embeddings.size(), 640u);
      }
  }
  EXPECT_EQ(t.rx.counter("eeg_encoder: windows", "chunks dropped"), enc_base + static_cast<long long>(bad.size()))
      << "a good chunk was dropped";
}

TEST(MalformedMessages, BrainTokens) {
  Harness& t = *h;
  wait_subscribers(t.tokens_pub, 2);  // bla_policy, dashboard (and this test)
  const long long pol_base = t.rx.counter("bla_policy: decisions", "inputs dropped");
  const long long stale_base = t.rx.counter("bla_policy: decisions", "stale inputs");
  const long long dash_base = t.rx.counter("dashboard: inputs", "brain tokens dropped");
  std::vector<bla_drone::BrainTokens> bad;
  std::uint64_t w = 900000;
  auto add = [&](const std::function<void(bla_drone::BrainTokens&)>& spoil) {
    bla_drone::BrainTokens m = t.tokens(++w);
    spoil(m);
    bad.push_back(m);
  };
  add([](auto& m) { m.embeddings.resize(639); });
  add([](auto& m) { m.n_tokens = 65535; m.dim = 65535; m.embeddings.clear(); });
  add([](auto& m) { m.n_tokens = 4; m.dim = 160; });  // 640 values, not the policy's 5 x 128 (dashboard: fine)
  add([](auto& m) { m.embeddings[17] = kNaN; });
  add([](auto& m) { m.embeddings[639] = -kInf; });
  add([](auto& m) { m.class_probabilities.resize(3); });  // not the policy's 4 (dashboard: fine)
  add([](auto& m) { m.class_probabilities.assign(1000, 0.001f); });
  add([](auto& m) { m.class_probabilities[2] = kNaN; });
  add([](auto& m) { m.class_probabilities = {1.5f, -0.5f, 0.0f, 0.0f}; });
  add([](auto& m) { m.predicted_class = 4; });
  add([](auto& m) { m.predicted_class = -7; });
  add([](auto& m) { m = bla_drone::BrainTokens(); m.window_end_sample = 900100; });
  for (const auto& m : bad) {
    t.tokens_pub.publish(m);
    sleep_s(0.05);
  }
  // Tolerated: a zero stamp is an input older than stale_after, answered with hover.
  bla_drone::BrainTokens stale = t.tokens(900200);
  stale.header.stamp = ros::Time(0, 0);
  t.tokens_pub.publish(stale);
  sleep_s(0.05);
  const bla_drone::BrainTokens good = t.tokens(900300);
  t.tokens_pub.publish(good);
  tally.tried += static_cast<int>(bad.size()) + 1;
  tally.tolerated += 1;
  tally.rejected += static_cast<int>(
      t.expect_counted("bla_policy: decisions", "inputs dropped", pol_base, static_cast<int>(bad.size())));
  t.expect_counted("dashboard: inputs", "brain tokens dropped", dash_base, static_cast<int>(bad.size()) - 2);
  t.expect_counted("bla_policy: decisions", "stale inputs", stale_base, 1);
  ASSERT_TRUE(wait_for([&] {
    std::lock_guard<std::mutex> lock(t.rx.mutex);
    return t.rx.action_for(good.window_end_sample) != nullptr;
  }, 10)) << "no bla/action for the good brain tokens";
  std::lock_guard<std::mutex> lock(t.rx.mutex);
  const auto* a = t.rx.action_for(good.window_end_sample);
  EXPECT_EQ(a->tokens.size(), 3u);
  EXPECT_NE(a->action, "");
  ASSERT_FALSE(t.rx.mappings.empty());
  EXPECT_EQ(a->mapping_index, t.rx.mappings.back().index);
  const auto* s = t.rx.action_for(stale.window_end_sample);
  ASSERT_NE(s, nullptr) << "the stale input got no hover";
  EXPECT_EQ(s->action, "hover");
  for (const auto& m : bad) EXPECT_EQ(t.rx.action_for(m.window_end_sample), nullptr) << m.window_end_sample;
}

TEST(MalformedMessages, DroneActions) {
  Harness& t = *h;
  wait_subscribers(t.action_pub, 2);  // quadrotor_sim, dashboard
  const long long sim_base = t.rx.counter("quadrotor_sim: flight", "commands ignored");
  const long long dash_base = t.rx.counter("dashboard: inputs", "actions dropped");
  const geometry_msgs::Point p0 = t.rx.position();
  std::vector<bla_drone::DroneAction> bad;
  auto add = [&](std::vector<std::uint8_t> tokens, const std::string& name,
                 const std::function<void(bla_drone::DroneAction&)>& spoil = {}) {
    bla_drone::DroneAction a;
    a.header.stamp = ros::Time::now();
    a.tokens = std::move(tokens);
    a.action = name;
    if (spoil) spoil(a);
    bad.push_back(a);
  };
  add({2, 1}, "forward");
  add({}, "");
  add(std::vector<std::uint8_t>(300, 2), "forward");
  add({2, 3, 1}, "");
  add({255, 1, 1}, "forward");
  add({2, 1, 1}, "backflip");
  add({0, 1, 1}, "forward");    // the tokens are backward
  add({2, 1, 1}, "unlisted");   // the tokens are a listed action
  add({2, 1, 1}, "forward", [](auto& a) { a.mapping_index = 840; });
  add({2, 1, 1}, "forward", [](auto& a) { a.mapping_index = 65535; });
  add({2, 1, 1}, "forward", [](auto& a) { a.mi_class = "elbow"; });
  add({2, 1, 1}, "", [&](auto& a) {
    a.action.resize(10000);
    for (char& c : a.action) c = static_cast<char>(t.rng() & 0xff);
  });
  for (const auto& a : bad) {
    t.action_pub.publish(a);
    sleep_s(0.05);
  }
  tally.tried += static_cast<int>(bad.size());
  tally.rejected += static_cast<int>(
      t.expect_counted("quadrotor_sim: flight", "commands ignored", sim_base, static_cast<int>(bad.size())));
  t.expect_counted("dashboard: inputs", "actions dropped", dash_base, static_cast<int>(bad.size()));
  // None of them moved the drone (the valid-looking forward ones included).
  const geometry_msgs::Point p1 = t.rx.position();
  EXPECT_LT(std::hypot(p1.x - p0.x, p1.y - p0.y), 0.1) << "a rejected action moved the drone";
  // A good action flies it forward (+x at yaw 0), as a policy sends it: at 10 Hz.
  bla_drone::DroneAction good;
  good.tokens = {2, 1, 1};
  good.action = "forward";
  for (int i = 0; i < 20; ++i) {
    good.header.stamp = ros::Time::now();
    t.action_pub.publish(good);
    sleep_s(0.1);
  }
  const geometry_msgs::Point p2 = t.rx.position();
  EXPECT_GT(p2.x - p1.x, 0.5) << "the good action did not fly the drone forward";
  EXPECT_EQ(t.rx.counter("quadrotor_sim: flight", "commands ignored"), sim_base + static_cast<long long>(bad.size()));
}

TEST(MalformedMessages, Instructions) {
  Harness& t = *h;
  wait_subscribers(t.instruction_pub, 1);
  const long long base = t.rx.counter("mapping_server: instructions", "instructions rejected");
  std::size_t errors_before;
  std::uint16_t index_before;
  {
    std::lock_guard<std::mutex> lock(t.rx.mutex);
    errors_before = t.rx.errors.size();
    index_before = t.rx.mappings.back().index;
  }
  std::vector<std::string> bad = {"", "   \t ", std::string(1000000, 'a')};
  {
    std::string long_one;
    while (long_one.size() <= 1000) long_one += "left hand: fly forward; ";
    bad.push_back(long_one.substr(0, 1001));
    std::string bytes(200, '\0');
    for (char& c : bytes) c = static_cast<char>(t.rng() & 0xff);
    bad.push_back(bytes);
    bad.push_back("\xff\xfe left hand: forward; right hand: up; feet: hover; tongue: turn left");
    bad.push_back(std::string("left hand: forward\0right hand: up; feet: hover; tongue: turn left", 65));
    bad.push_back("left hand: forward; right hand: up; feet: hover; tongue: turn left\x7f");
    bad.push_back("do a backflip");
  }
  for (const auto& text : bad) {
    std_msgs::String m;
    m.data = text;
    t.instruction_pub.publish(m);
    sleep_s(0.25);  // below max_changes_per_second: each is parsed
  }
  tally.tried += static_cast<int>(bad.size());
  tally.rejected += static_cast<int>(t.expect_counted("mapping_server: instructions", "instructions rejected", base,
                                                      static_cast<int>(bad.size())));
  ASSERT_TRUE(wait_for([&] {
    std::lock_guard<std::mutex> lock(t.rx.mutex);
    return t.rx.errors.size() >= errors_before + bad.size();
  }, 5)) << "not every rejection was answered on bla/instruction_error";
  {
    std::lock_guard<std::mutex> lock(t.rx.mutex);
    for (std::size_t i = errors_before; i < t.rx.errors.size(); ++i) {
      const std::string& e = t.rx.errors[i];
      EXPECT_LT(e.size(), 1500u) << "an error line of " << e.size() << " bytes";
      bool printable = true;
      for (const char c : e) printable = printable && static_cast<unsigned char>(c) >= 0x20 && c != 0x7f;
      EXPECT_TRUE(printable) << "error line with control or non-ASCII bytes: " << e.substr(0, 80);
    }
    EXPECT_EQ(t.rx.mappings.back().index, index_before) << "a rejected instruction changed the mapping";
  }
  // A good instruction afterwards (past the rate limit's second) changes the mapping, and
  // bla_policy decides with it.
  sleep_s(1.2);
  const bla::actions::Mapping want = {bla::actions::Action::Backward, bla::actions::Action::TurnRight,
                                      bla::actions::Action::Ascend, bla::actions::Action::Forward};
  const std::uint16_t index = bla::actions::mapping_index(want);
  ASSERT_NE(index, index_before);
  std_msgs::String m;
  m.data = "left hand means fly backward, right hand turn right, feet go up and tongue fly forward";
  t.instruction_pub.publish(m);
  ASSERT_TRUE(wait_for([&] {
    std::lock_guard<std::mutex> lock(t.rx.mutex);
    return t.rx.mappings.back().index == index;
  }, 5)) << "the good instruction did not change the mapping";
  bla_drone::GetMapping get;
  ASSERT_TRUE(ros::service::call("bla/get_mapping", get));
  EXPECT_EQ(get.response.mapping.index, index);
  sleep_s(0.3);
  const bla_drone::BrainTokens tokens = t.tokens(900400);
  t.tokens_pub.publish(tokens);
  ASSERT_TRUE(wait_for([&] {
    std::lock_guard<std::mutex> lock(t.rx.mutex);
    return t.rx.action_for(tokens.window_end_sample) != nullptr;
  }, 10));
  std::lock_guard<std::mutex> lock(t.rx.mutex);
  EXPECT_EQ(t.rx.action_for(tokens.window_end_sample)->mapping_index, index);
}

TEST(MalformedMessages, EveryNodeSurvived) {
  for (const std::string& node : kNodes) {
    const int pid = node_pid(node);
    const long rss = rss_kb(h->pids[node]);
    if (pid != h->pids[node] || rss < 0) ++tally.crashed;
    EXPECT_EQ(pid, h->pids[node]) << node << " is not the process it was (crashed or restarted)";
    if (rss >= 0) {
      EXPECT_LT(rss - h->rss[node], 256 * 1024) << node << " grew from " << h->rss[node] << " to " << rss << " kB";
      std::printf("malformed_messages: %s resident %ld -> %ld kB\n", node.c_str(), h->rss[node], rss);
    }
  }
  // Still producing: odometry, dashboard frames, the services.
  int odom_before;
  {
    std::lock_guard<std::mutex> lock(h->rx.mutex);
    odom_before = h->rx.n_odom;
  }
  const long long frames = h->rx.counter("dashboard: inputs", "frames rendered");
  EXPECT_TRUE(wait_for([&] {
    std::lock_guard<std::mutex> lock(h->rx.mutex);
    return h->rx.n_odom > odom_before + 5;
  }, 5));
  EXPECT_TRUE(wait_for([&] { return h->rx.counter("dashboard: inputs", "frames rendered") > frames; }, 5));
  bla_drone::GetMapping get;
  EXPECT_TRUE(ros::service::call("bla/get_mapping", get));
}

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "malformed_messages_rostest");
  ros::AsyncSpinner spinner(2);
  spinner.start();
  Harness harness;
  h = &harness;
  const int rc = RUN_ALL_TESTS();
  std::printf("malformed_messages: %d cases tried, %d rejected (counted), %d tolerated by design, %d crashed\n",
              tally.tried, tally.rejected, tally.tolerated, tally.crashed);
  std::fflush(stdout);
  spinner.stop();
  ros::shutdown();
  return rc;
}
