// Pacing a fixed-rate stream against a clock: EEG samples in eeg_replay, physics ticks in
// quadrotor_sim, chunks in the benchmarks.
#pragma once

#include <cstdint>

namespace bla::common {

// Time source of the Pacer in nanoseconds; steady, ROS (sim) time or a fake in tests.
class Clock {
 public:
  virtual ~Clock() = default;
  virtual std::int64_t now_ns() = 0;
  // Returns false when waiting was interrupted for good (e.g. the node is shutting down).
  virtual bool sleep_until_ns(std::int64_t t) = 0;
};

// CLOCK_MONOTONIC with absolute-deadline sleeps (clock_nanosleep TIMER_ABSTIME), so that
// errors never accumulate from one chunk to the next.
class SteadyClock : public Clock {
 public:
  std::int64_t now_ns() override;
  bool sleep_until_ns(std::int64_t t) override;
};

class Pacer {
 public:
  // speed: 1 = real time, 2 = twice as fast, 0 = as fast as possible (no waiting).
  // Throws CommonError for rate <= 0 or speed < 0 (or not finite).
  Pacer(Clock& clock, double sample_rate, double speed);

  void start();                           // t0 = clock.now_ns()
  void start_at(std::int64_t t0_ns) { t0_ = t0_ns; }
  std::int64_t t0_ns() const { return t0_; }
  // t0 + stream_sample / (rate * speed); t0 when unpaced.
  std::int64_t due_ns(std::int64_t stream_sample) const;
  // Sleeps until due_ns(stream_sample); returns the lateness after waking in ns (>= 0
  // unless the clock woke early), or -1 with `*interrupted` set when the clock gave up.
  std::int64_t wait_for(std::int64_t stream_sample, bool* interrupted = nullptr);
  bool paced() const { return speed_ > 0; }
  // When the clock is more than `max_lag_ns` past due_ns(stream_sample) (a stalled machine),
  // moves t0 so that this sample is due now, instead of sprinting to catch up; returns the
  // lag that was dropped, 0 when none was.
  std::int64_t drop_backlog(std::int64_t stream_sample, std::int64_t max_lag_ns);

 private:
  Clock& clock_;
  double ns_per_sample_;  // 1e9 / (rate * speed), 0 when unpaced
  double speed_;
  std::int64_t t0_ = 0;
};

}  // namespace bla::common
