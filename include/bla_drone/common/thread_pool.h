// The project's one thread pool (common layer).
#pragma once

#include <cstdint>
#include <functional>
#include <memory>

namespace bla::common {

// Fixed set of worker threads, shared by the LM runtime, the EEG-Inception encoder and the
// training replicas. parallel_for runs on the calling thread plus size() - 1 workers and
// returns when every chunk is done. Jobs from several threads take turns (one job at a time
// per pool); a parallel_for from inside a job runs inline on its thread.
class ThreadPool {
 public:
  explicit ThreadPool(int threads = 0);  // <= 0: std::thread::hardware_concurrency()
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const;
  // Stops the workers and starts `threads` - 1 new ones (<= 0: hardware_concurrency); waits
  // for a running job to finish first.
  void resize(int threads);
  // Calls fn(begin, end) on disjoint ranges that cover [0, n); ranges hold at least `grain`
  // items (except possibly the last). n <= grain runs inline on the caller.
  void parallel_for(std::int64_t n, std::int64_t grain,
                    const std::function<void(std::int64_t, std::int64_t)>& fn);
  // Calls fn(i) once for every i in [0, size()), each call on its own thread (the caller
  // takes one): for tasks that wait for each other, which parallel_for could run one after
  // the other on one thread. The first exception is rethrown once all calls have returned
  // (in parallel_for too: a throw in a worker's chunk reaches the caller, never terminate).
  void run_per_thread(const std::function<void(int)>& fn);

 private:
  void run(std::int64_t n, std::int64_t chunks, const std::function<void(std::int64_t, std::int64_t)>& fn,
           bool one_each);

  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace bla::common
