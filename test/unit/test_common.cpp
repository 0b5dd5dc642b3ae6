// The common layer: the Pacer against a fake and the steady clock, the seeded generator's
// fixed sequence, file and string helpers, the thread pool (resizing, errors in workers,
// callers from several threads), the lookup of the package's data.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "bla_drone/common/clock.h"
#include "bla_drone/common/error.h"
#include "bla_drone/common/files.h"
#include "bla_drone/common/health.h"
#include "bla_drone/common/paths.h"
#include "bla_drone/common/random.h"
#include "bla_drone/common/rate_limit.h"
#include "bla_drone/common/stats.h"
#include "bla_drone/common/strings.h"
#include "bla_drone/common/thread_pool.h"

using namespace bla::common;

namespace {

// ---------------------------------------------------------------------------- pacing

// A clock that only moves when told, and records every sleep.
class FakeClock : public Clock {
 public:
  std::int64_t t = 1000;
  std::int64_t oversleep = 0;  // each sleep wakes this much late
  std::vector<std::int64_t> sleeps;
  std::int64_t now_ns() override { return t; }
  bool sleep_until_ns(std::int64_t until) override {
    sleeps.push_back(until);
    if (until > t) t = until;
    t += oversleep;
    return true;
  }
};

TEST(Pacer, AbsoluteDeadlinesAtRealTime) {
  FakeClock clock;
  Pacer pacer(clock, 250.0, 1.0);
  pacer.start();
  EXPECT_EQ(pacer.t0_ns(), 1000);
  EXPECT_EQ(pacer.due_ns(0), 1000);
  EXPECT_EQ(pacer.due_ns(10), 1000 + 40000000);  // 10 samples = 40 ms
  EXPECT_EQ(pacer.due_ns(250 * 3600), 1000 + 3600LL * 1000000000LL);
}

TEST(Pacer, SpeedScalesAndLatenessDoesNotAccumulate) {
  FakeClock clock;
  clock.oversleep = 3000000;  // every wake-up 3 ms late
  Pacer pacer(clock, 250.0, 2.0);
  pacer.start();
  for (int k = 1; k <= 100; ++k) {
    const std::int64_t late = pacer.wait_for(10 * k);
    // Deadlines are absolute: a late wake-up never shifts the next deadline.
    EXPECT_EQ(clock.sleeps.back(), 1000 + k * 20000000LL);
    EXPECT_EQ(late, 3000000);
  }
}

TEST(Pacer, DropsABacklogLongerThanTheLimitOnly) {
  FakeClock clock;
  Pacer pacer(clock, 1000.0, 1.0);  // 1 ms per tick
  pacer.start();
  clock.t += 100000000;  // 100 ms stall: tick 10 is 90 ms overdue
  EXPECT_EQ(pacer.drop_backlog(10, 250000000), 0);
  EXPECT_EQ(pacer.due_ns(10), 1000 + 10000000);
  clock.t += 300000000;  // now 390 ms overdue: dropped, tick 10 due now, later ticks follow
  EXPECT_EQ(pacer.drop_backlog(10, 250000000), 390000000);
  EXPECT_EQ(pacer.due_ns(10), clock.t);
  EXPECT_EQ(pacer.due_ns(11), clock.t + 1000000);
}

TEST(Pacer, SpeedZeroNeverSleeps) {
  FakeClock clock;
  Pacer pacer(clock, 250.0, 0.0);
  pacer.start();
  EXPECT_FALSE(pacer.paced());
  EXPECT_EQ(pacer.wait_for(1000000), 0);
  EXPECT_TRUE(clock.sleeps.empty());
}

TEST(Pacer, RejectsNegativeSpeed) {
  FakeClock clock;
  EXPECT_THROW(Pacer(clock, 250.0, -1.0), CommonError);
  EXPECT_THROW(Pacer(clock, 0.0, 1.0), CommonError);
  EXPECT_THROW(Pacer(clock, 250.0, std::nan("")), CommonError);
}

TEST(Pacer, SteadyClockSleepsToTheDeadline) {
  SteadyClock clock;
  Pacer pacer(clock, 1000.0, 1.0);
  pacer.start();
  const std::int64_t late = pacer.wait_for(20);  // 20 ms
  EXPECT_GE(clock.now_ns() - pacer.t0_ns(), 20000000);
  EXPECT_GE(late, 0);
}

TEST(LogThrottle, NewTextAtOnceTheSameAgainAfterThePeriodNeverMoreThanTheBudget) {
  const std::int64_t s = 1'000'000'000;
  bla::common::LogThrottle log(2 * s, 3);  // the same line every 2 s, at most 3 lines a second
  EXPECT_TRUE(log.allow("2 tokens", 0));
  EXPECT_FALSE(log.allow("2 tokens", s / 10));  // a flood of one problem: once
  EXPECT_FALSE(log.allow("2 tokens", s / 5));
  EXPECT_EQ(log.suppressed(), 2);
  EXPECT_TRUE(log.allow("token 1 is 5", s / 4));  // another problem: at once
  EXPECT_EQ(log.suppressed(), 0);
  EXPECT_TRUE(log.allow("2 tokens", s / 3));
  EXPECT_FALSE(log.allow("NaN", s / 2));  // a fourth line within the second
  EXPECT_TRUE(log.allow("NaN", s + s / 10));
  EXPECT_TRUE(log.allow("NaN", 3 * s + s / 10));  // the same line, 2 s later
  bla::common::LogThrottle every(0, 0);
  for (int i = 0; i < 100; ++i) EXPECT_TRUE(every.allow("same", i));
  EXPECT_THROW(bla::common::LogThrottle(-1, 1), bla::common::CommonError);
  EXPECT_THROW(bla::common::LogThrottle(0, -1), bla::common::CommonError);
}

// ---------------------------------------------------------------------------- thread pool

TEST(RateLimiter, AllowsNPerSlidingWindowAndDoesNotCountRefusals) {
  bla::common::RateLimiter limit(3, 1'000'000'000);  // 3 per second
  EXPECT_TRUE(limit.allow(0));
  EXPECT_TRUE(limit.allow(100'000'000));
  EXPECT_TRUE(limit.allow(200'000'000));
  EXPECT_FALSE(limit.allow(300'000'000));
  EXPECT_FALSE(limit.allow(999'999'999));  // the first event is still inside the window
  EXPECT_TRUE(limit.allow(1'000'000'000));  // it has left: one slot free
  EXPECT_FALSE(limit.allow(1'050'000'000));
  EXPECT_TRUE(limit.allow(1'100'000'000));  // the second one has left too
  // 0 allows everything; bad settings are refused.
  bla::common::RateLimiter none(0, 1);
  for (int i = 0; i < 100; ++i) EXPECT_TRUE(none.allow(0));
  EXPECT_THROW(bla::common::RateLimiter(-1, 1), bla::common::CommonError);
  EXPECT_THROW(bla::common::RateLimiter(3, 0), bla::common::CommonError);
}

TEST(ThreadPool, CoversEveryIndexExactlyOnce) {
  for (int threads : {1, 2, 3, 5}) {
    ThreadPool pool(threads);
    EXPECT_EQ(pool.size(), threads);
    for (std::int64_t n : {0, 1, 2, 7, 64, 100, 1000, 12345}) {
      for (std::int64_t grain : {1, 3, 64, 5000}) {
        std::vector<std::atomic<int>> hits(static_cast<std::size_t>(n));
        for (auto& h : hits) h.store(0);
        std::mutex m;
        std::vector<std::pair<std::int64_t, std::int64_t>> ranges;
        pool.parallel_for(n, grain, [&](std::int64_t b, std::int64_t e) {
          for (std::int64_t i = b; i < e; ++i) hits[static_cast<std::size_t>(i)].fetch_add(1);
          std::lock_guard<std::mutex> lock(m);
          ranges.emplace_back(b, e);
        });
        for (std::int64_t i = 0; i < n; ++i)
          ASSERT_EQ(hits[static_cast<std::size_t>(i)].load(), 1)
              << "index " << i << " n " << n << " grain " << grain << " threads " << threads;
        std::sort(ranges.begin(), ranges.end());
        for (std::size_t k = 0; k < ranges.size(); ++k) {
          EXPECT_LT(ranges[k].first, ranges[k].second);
          // Every range holds at least `grain` items except possibly the last one.
          if (k + 1 < ranges.size()) {
            EXPECT_GE(ranges[k].second - ranges[k].first, grain);
          }
        }
        if (n > 0 && n <= grain) {
          EXPECT_EQ(ranges.size(), 1u);
        }
      }
    }
  }
}

TEST(ThreadPool, RepeatedCallsAndSums) {
  // Many short calls in a row (a decode step makes hundreds), with sleeps between some so
  // the workers also go through their blocking wait; 4 threads on this 2-core machine are
  // oversubscribed, so workers are often descheduled in the middle of a job.
  for (int threads : {2, 4}) {
    ThreadPool pool(threads);
    for (int rep = 0; rep < 3000; ++rep) {
      const std::int64_t n = 1 + rep % 97;
      std::atomic<std::int64_t> sum{0};
      pool.parallel_for(n, 1, [&](std::int64_t b, std::int64_t e) {
        std::int64_t s = 0;
        for (std::int64_t i = b; i < e; ++i) s += i + 1;
        sum.fetch_add(s);
      });
      ASSERT_EQ(sum.load(), n * (n + 1) / 2) << "rep " << rep << " threads " << threads;
      if (rep % 500 == 0) std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  }
}

TEST(ThreadPool, PropagatesExceptions) {
  ThreadPool pool(3);
  EXPECT_THROW(pool.parallel_for(100, 1,
                                 [&](std::int64_t b, std::int64_t e) {
                                   if (b <= 50 && 50 < e) throw std::runtime_error("chunk 50");
                                 }),
               std::runtime_error);
  // The pool is usable afterwards.
  std::atomic<int> count{0};
  pool.parallel_for(10, 1, [&](std::int64_t b, std::int64_t e) { count += int(e - b); });
  EXPECT_EQ(count.load(), 10);
}

// run_per_thread: every index once, each on its own thread, so tasks that wait for each
// other (here: all must arrive before any leaves) finish; parallel_for may run them on one.
TEST(ThreadPool, RunPerThreadGivesEveryTaskItsOwnThread) {
  for (int threads : {1, 2, 3}) {
    ThreadPool pool(threads);
    for (int round = 0; round < 20; ++round) {
      std::atomic<int> arrived{0};
      std::mutex mutex;
      std::vector<int> calls(static_cast<std::size_t>(threads), 0);
      std::vector<std::thread::id> ids;
      pool.run_per_thread([&](int i) {
        arrived.fetch_add(1);
        const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
        while (arrived.load() < threads && std::chrono::steady_clock::now() < deadline) std::this_thread::yield();
        std::lock_guard<std::mutex> lock(mutex);
        ++calls[static_cast<std::size_t>(i)];
        ids.push_back(std::this_thread::get_id());
      });
      EXPECT_EQ(arrived.load(), threads);
      EXPECT_EQ(calls, std::vector<int>(static_cast<std::size_t>(threads), 1));
      std::sort(ids.begin(), ids.end());
      EXPECT_EQ(std::unique(ids.begin(), ids.end()) - ids.begin(), threads) << "threads " << threads;
    }
    // The pool still splits ordinary loops afterwards, and errors reach the caller.
    std::atomic<std::int64_t> sum{0};
    pool.parallel_for(100, 1, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t i = b; i < e; ++i) sum.fetch_add(i);
    });
    EXPECT_EQ(sum.load(), 4950);
    EXPECT_THROW(pool.run_per_thread([&](int i) {
      if (i == threads - 1) throw std::runtime_error("task");
    }), std::runtime_error);
  }
}

TEST(ThreadPool, DefaultSizeIsHardwareConcurrency) {
  ThreadPool pool;
  EXPECT_GE(pool.size(), 1);
}
TEST(ThreadPool, ResizeStartsFreshWorkersThatRunTheNextJob) {
  ThreadPool pool(3);
  std::atomic<std::int64_t> sum{0};
  const auto add = [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t i = b; i < e; ++i) sum.fetch_add(i);
  };
  pool.parallel_for(1000, 1, add);  // a multi-threaded job first: the generation moves on
  for (int threads : {1, 4, 2}) {
    pool.resize(threads);
    EXPECT_EQ(pool.size(), threads);
    sum = 0;
    std::mutex mutex;
    std::vector<std::thread::id> ids;
    pool.parallel_for(1000, 1, [&](std::int64_t b, std::int64_t e) {
      add(b, e);
      std::lock_guard<std::mutex> lock(mutex);
      ids.push_back(std::this_thread::get_id());
    });
    EXPECT_EQ(sum.load(), 999 * 1000 / 2) << "threads " << threads;  // every chunk ran, none twice
    std::sort(ids.begin(), ids.end());
    EXPECT_LE(std::unique(ids.begin(), ids.end()) - ids.begin(), threads);
  }
}

TEST(ThreadPool, WorkerExceptionsReachTheCallerAndThePoolGoesOn) {
  ThreadPool pool(3);
  for (int round = 0; round < 10; ++round) {
    // Every chunk but the caller's first throws: the error comes from a worker's chunk.
    EXPECT_THROW(pool.parallel_for(12, 1, [&](std::int64_t b, std::int64_t) {
      if (b != 0) throw std::out_of_range("chunk " + std::to_string(b));
    }), std::out_of_range);
    std::atomic<int> count{0};
    pool.parallel_for(12, 1, [&](std::int64_t b, std::int64_t e) { count.fetch_add(static_cast<int>(e - b)); });
    EXPECT_EQ(count.load(), 12);
  }
}

TEST(ThreadPool, CallersFromSeveralThreadsTakeTurnsAndNestedCallsRunInline) {
  ThreadPool pool(2);
  std::atomic<std::int64_t> total{0};
  std::vector<std::thread> callers;
  for (int c = 0; c < 4; ++c)
    callers.emplace_back([&] {
      for (int round = 0; round < 50; ++round)
        pool.parallel_for(64, 1, [&](std::int64_t b, std::int64_t e) {
          // A nested loop on the same pool runs inline on this thread instead of deadlocking.
          pool.parallel_for(e - b, 1, [&](std::int64_t nb, std::int64_t ne) { total.fetch_add(ne - nb); });
        });
    });
  for (auto& t : callers) t.join();
  EXPECT_EQ(total.load(), 4 * 50 * 64);
  EXPECT_THROW(pool.parallel_for(4, 1, [&](std::int64_t, std::int64_t) { pool.run_per_thread([](int) {}); }),
               std::logic_error);
}

// ---------------------------------------------------------------------------- files, strings

struct OwnError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

TEST(Files, ReadAndWriteWholeFilesAndNameTheFileOnFailure) {
  const std::string path = ::testing::TempDir() + "bla_common_files.bin";
  const std::string bytes("a\0b\nc\xff", 6);
  write_file(path, bytes);
  EXPECT_EQ(read_file(path), bytes);
  EXPECT_FALSE(std::ifstream(path + ".tmp").good());  // the temporary was renamed away
  write_file(path, "shorter");
  EXPECT_EQ(read_file(path), "shorter");
  const std::string missing = ::testing::TempDir() + "bla_no_such_file.json";
  try {
    read_file<OwnError>(missing, "is this a model folder?");
    ADD_FAILURE() << "no error";
  } catch (const OwnError& e) {  // the caller's own error type
    EXPECT_EQ(std::string(e.what()), missing + ": cannot open: No such file or directory (is this a model folder?)");
  }
  EXPECT_THROW(read_file(missing), CommonError);
  EXPECT_THROW(write_file<OwnError>(::testing::TempDir() + "no_such_dir/x.json", "{}"), OwnError);
  const CommonError base_check("x");
  EXPECT_NE(dynamic_cast<const bla::Error*>(&base_check), nullptr);
}

TEST(Strings, TrimLowerSplitJoin) {
  EXPECT_EQ(trim("  \t left hand \r\n"), "left hand");
  EXPECT_EQ(trim(" \t "), "");
  EXPECT_EQ(lower_ascii("Left HAND: Öst"), "left hand: Öst");  // UTF-8 bytes untouched
  EXPECT_EQ(split(" C3, Cz ,,C4 ,", ','), (std::vector<std::string>{"C3", "Cz", "C4"}));
  EXPECT_TRUE(split("  ", ',').empty());
  EXPECT_EQ(join({"a", "b", "c"}, ", "), "a, b, c");
  EXPECT_EQ(join({}, ", "), "");
}

TEST(Strings, ExcerptForOneLogLine) {
  EXPECT_EQ(excerpt("left hand: up"), "left hand: up");
  EXPECT_EQ(excerpt(std::string("a\0b\n\xff", 5)), "a\\x00b\\x0a\\xff");
  EXPECT_EQ(excerpt("\xc3\x96st"), "\\xc3\\x96st");  // UTF-8 as bytes, never half a character
  EXPECT_EQ(excerpt(std::string(1000000, 'x'), 4), "xxxx... (1000000 bytes)");
  EXPECT_EQ(excerpt(""), "");
}

TEST(Strings, InvalidUtf8At) {
  constexpr auto npos = std::string_view::npos;
  EXPECT_EQ(invalid_utf8_at("left hand \xe2\x86\x92 up, \xc3\x96st, \xf0\x9f\x9a\x81"), npos);  // arrow, O-umlaut, helicopter
  EXPECT_EQ(invalid_utf8_at(""), npos);
  EXPECT_EQ(invalid_utf8_at("ab\xff"), 2u);
  EXPECT_EQ(invalid_utf8_at("\xc0\xaf"), 0u);           // overlong '/'
  EXPECT_EQ(invalid_utf8_at("x\xed\xa0\x80"), 1u);     // a surrogate
  EXPECT_EQ(invalid_utf8_at("\xf4\x90\x80\x80"), 0u);  // past U+10FFFF
  EXPECT_EQ(invalid_utf8_at("ok \xe2\x86"), 3u);        // truncated
  EXPECT_EQ(invalid_utf8_at("\x80"), 0u);                // a lone continuation byte
}

TEST(Strings, JsonNestingBeyondALimit) {
  EXPECT_EQ(json_nesting_beyond("{\"a\": [1, {\"b\": []}]}", 4), std::string::npos);
  EXPECT_EQ(json_nesting_beyond("{\"a\": [1, {\"b\": []}]}", 2), 10u);  // the '{' of level 3
  // Brackets inside strings, escaped quotes included, do not count.
  EXPECT_EQ(json_nesting_beyond(R"(["[[[", "\"[[[", {}])", 1), 17u);
  EXPECT_EQ(json_nesting_beyond(std::string(300, '[') + std::string(300, ']')), 256u);
  EXPECT_EQ(json_nesting_beyond("17"), std::string::npos);
}

// ---------------------------------------------------------------------------- random

TEST(SplitMix64, FixedSequenceOnEveryMachine) {
  // The reference outputs of splitmix64 seeded with 1234567 (Vigna's splitmix64.c).
  SplitMix64 rng(1234567);
  EXPECT_EQ(rng.next(), 6457827717110365317ULL);
  EXPECT_EQ(rng.next(), 3203168211198807973ULL);
  EXPECT_EQ(rng.next(), 9817491932198370423ULL);
  std::uint64_t state = 1234567;  // the step function on an outside state is the same stream
  EXPECT_EQ(SplitMix64::step(state), 6457827717110365317ULL);
  EXPECT_EQ(state, 1234567 + 0x9e3779b97f4a7c15ULL);
}

TEST(SplitMix64, UniformsNormalsAndShuffles) {
  SplitMix64 rng(7);
  double sum = 0, square = 0, lowest = 1;
  const int n = 20000;
  for (int i = 0; i < n; ++i) {
    const double u = rng.uniform_open();
    EXPECT_GT(u, 0.0);
    EXPECT_LT(u, 1.0);
    lowest = std::min(lowest, u);
    const double z = rng.normal();
    sum += z;
    square += z * z;
  }
  EXPECT_NEAR(sum / n, 0.0, 0.03);
  EXPECT_NEAR(square / n, 1.0, 0.05);
  std::vector<int> v{0, 1, 2, 3, 4, 5, 6, 7};
  rng.shuffle(v);
  std::vector<int> sorted = v;
  std::sort(sorted.begin(), sorted.end());
  EXPECT_EQ(sorted, (std::vector<int>{0, 1, 2, 3, 4, 5, 6, 7}));
  EXPECT_NE(v, sorted);  // this seed moves something
  SplitMix64 again(7);   // same seed, same draws
  EXPECT_EQ(again.uniform_open(), SplitMix64(7).uniform_open());
}

// ---------------------------------------------------------------------------- package data

// Sets (or unsets, with nullopt) an environment variable for one test and restores what the
// run was started with, so that a developer's own BLA_DRONE_SHARE does not decide the result.
class ScopedEnv {
 public:
  ScopedEnv(const char* name, const std::optional<std::string>& value) : name_(name) {
    if (const char* old = std::getenv(name)) old_ = old;
    if (value)
      setenv(name, value->c_str(), 1);
    else
      unsetenv(name);
  }
  ~ScopedEnv() {
    if (old_)
      setenv(name_, old_->c_str(), 1);
    else
      unsetenv(name_);
  }
  ScopedEnv(const ScopedEnv&) = delete;
  ScopedEnv& operator=(const ScopedEnv&) = delete;

 private:
  const char* name_;
  std::optional<std::string> old_;
};

std::string error_of(std::string (*lookup)()) {
  try {
    lookup();
  } catch (const CommonError& e) {
    return e.what();
  }
  return "";
}

TEST(PackageShare, TheEnvironmentOverrideWins) {
  const std::filesystem::path dir = std::filesystem::path(::testing::TempDir()) / "bla_share_override";
  std::filesystem::create_directories(dir / "models");
  std::filesystem::create_directories(dir / "urdf");
  const ScopedEnv share(kShareEnv, dir.string());
  const ScopedEnv no_fallback(kNoSourceFallbackEnv, std::nullopt);
  const PackageShare found = find_package_share();
  EXPECT_EQ(found.dir, dir.string());
  EXPECT_EQ(found.origin, ShareOrigin::Environment);
  EXPECT_STREQ(to_string(found.origin), "BLA_DRONE_SHARE");
  EXPECT_EQ(models_dir(), (dir / "models").string());
  EXPECT_EQ(default_urdf_path(), (dir / "urdf" / "quadrotor.urdf").string());
}

TEST(PackageShare, ABadOverrideIsAnErrorThatNamesIt) {
  const std::filesystem::path half = std::filesystem::path(::testing::TempDir()) / "bla_share_no_urdf";
  std::filesystem::create_directories(half / "models");
  for (const std::string& dir : {(std::filesystem::path(::testing::TempDir()) / "bla_no_such_share").string(),
                                 half.string()}) {
    const ScopedEnv share(kShareEnv, dir);
    // Not skipped for the source tree, which holds the data: a typo must not go unnoticed.
    const std::string what = error_of(&package_share_dir);
    EXPECT_NE(what.find("BLA_DRONE_SHARE=" + dir), std::string::npos) << what;
    EXPECT_NE(what.find("models/ and urdf/"), std::string::npos) << what;
    EXPECT_THROW(models_dir(), CommonError);
    EXPECT_THROW(default_urdf_path(), CommonError);
  }
}

TEST(PackageShare, TheDevelBuildFallsBackToTheSourceTree) {
  const ScopedEnv share(kShareEnv, std::nullopt);
  const ScopedEnv no_fallback(kNoSourceFallbackEnv, "0");  // "0" keeps the fallback
  const PackageShare found = find_package_share();
  EXPECT_EQ(found.origin, ShareOrigin::SourceTree);
  EXPECT_TRUE(std::filesystem::equivalent(found.dir, BLA_SOURCE_DIR)) << found.dir;
  EXPECT_TRUE(std::filesystem::is_directory(models_dir() + "/bla_tiny/A01")) << models_dir();
  EXPECT_TRUE(std::filesystem::is_regular_file(default_urdf_path())) << default_urdf_path();
}

TEST(PackageShare, WithoutTheFallbackTheErrorNamesEveryPlaceLookedAt) {
  const ScopedEnv share(kShareEnv, std::nullopt);
  const ScopedEnv no_fallback(kNoSourceFallbackEnv, "1");
  const std::string what = error_of(&package_share_dir);
  EXPECT_NE(what.find("BLA_DRONE_SHARE (unset)"), std::string::npos) << what;
  // The devel space's share folder, beside devel/lib/libbla_common.so (or, in the plain CMake
  // build, the test binary that holds the static library), holds no data.
  EXPECT_NE(what.find("share/bla_drone (beside "), std::string::npos) << what;
  EXPECT_NE(what.find(std::string("skipped: ") + kNoSourceFallbackEnv), std::string::npos) << what;
}

}  // namespace

// ------------------------------------------------------------------ health counters

TEST(HealthCounters, AFaultThatGrewWarnsWithItsCountAndClearsWhenItStops) {
  HealthCounters h;
  const auto encoded = h.add("windows encoded", HealthCounters::Kind::Expected);
  const auto dropped = h.add("chunks dropped", HealthCounters::Kind::Fault);
  h.increment(encoded, 4);
  EXPECT_EQ(h.report(10.0).level, HealthLevel::Ok);  // first report: no period yet, no fault
  h.increment(encoded, 8);
  h.increment(dropped, 3);
  HealthReport r = h.report(12.0);
  EXPECT_EQ(r.level, HealthLevel::Warn);
  EXPECT_EQ(r.summary, "3 chunks dropped in 2.0 s");
  ASSERT_EQ(r.counters.size(), 2u);
  EXPECT_EQ(r.counters[0].name, "windows encoded");
  EXPECT_EQ(r.counters[0].total, 12);
  EXPECT_EQ(r.counters[0].since_last, 8);
  EXPECT_DOUBLE_EQ(r.counters[0].per_second, 4.0);
  EXPECT_EQ(r.counters[1].total, 3);
  h.increment(encoded);
  r = h.report(13.0);
  EXPECT_EQ(r.level, HealthLevel::Ok);
  EXPECT_EQ(r.summary, "ok");
  EXPECT_EQ(r.counters[1].since_last, 0);
  EXPECT_EQ(r.counters[1].total, 3);
}

TEST(HealthCounters, AnExpectedCounterThatStallsWarnsButNotBeforeItStarted) {
  HealthCounters h;
  const auto decisions = h.add("decisions", HealthCounters::Kind::Expected);
  h.add("stale inputs", HealthCounters::Kind::Fault);
  EXPECT_EQ(h.report(0.0).level, HealthLevel::Ok);
  EXPECT_EQ(h.report(1.0).level, HealthLevel::Ok);  // waiting for its first input: not stalled
  h.set(decisions, 5);
  EXPECT_EQ(h.report(2.0).level, HealthLevel::Ok);
  const HealthReport r = h.report(3.5);
  EXPECT_EQ(r.level, HealthLevel::Warn);
  EXPECT_EQ(r.summary, "no decisions in 1.5 s");
  EXPECT_EQ(r.counters[0].per_second, 0.0);
}

TEST(HealthCounters, NamesAreUniqueAndNotEmpty) {
  HealthCounters h;
  h.add("decisions", HealthCounters::Kind::Expected);
  EXPECT_THROW(h.add("decisions", HealthCounters::Kind::Fault), CommonError);
  EXPECT_THROW(h.add("", HealthCounters::Kind::Info), CommonError);
  EXPECT_EQ(std::string(to_string(HealthLevel::Warn)), "warn");
}

TEST(Stats, PercentilesInterpolateAndSummaryHoldsTheTail) {
  std::vector<double> v;
  for (int i = 100; i >= 1; --i) v.push_back(i);  // 1..100, unsorted
  EXPECT_DOUBLE_EQ(bla::common::percentile(v, 50), 50.5);
  EXPECT_DOUBLE_EQ(bla::common::percentile(v, 99), 99.01);
  EXPECT_DOUBLE_EQ(bla::common::percentile({}, 50), 0.0);
  const bla::common::Summary s = bla::common::summarize(v);
  EXPECT_EQ(s.count, 100u);
  EXPECT_DOUBLE_EQ(s.mean, 50.5);
  EXPECT_DOUBLE_EQ(s.max, 100.0);
  EXPECT_DOUBLE_EQ(s.p99, 99.01);
  EXPECT_EQ(bla::common::summarize({}).count, 0u);
}
