#include "bla_drone/common/thread_pool.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <exception>
#include <mutex>
#include <stdexcept>
#include <thread>
#include <vector>

namespace bla::common {

namespace {

// The pool whose job the current thread is running (null outside any job): a nested
// parallel_for runs inline instead of waiting for its own pool.
thread_local const ThreadPool* running_pool = nullptr;

struct RunningPool {
  const ThreadPool* previous;
  explicit RunningPool(const ThreadPool* pool) : previous(running_pool) { running_pool = pool; }
  ~RunningPool() { running_pool = previous; }
};

}  // namespace

// One job at a time. `ticket` packs the job's generation (32 bits), its chunk count (16)
// and the next unclaimed chunk (16). A thread claims a chunk with a compare-exchange that
// only succeeds for the current generation, so a worker that wakes up late can never take
// part in a job it did not see start. The job's other fields (fn, n) stay valid while any
// claimed chunk is unfinished, because the caller returns only when `done` reaches the
// chunk count; so the caller never waits for idle workers, only for running chunks.
struct ThreadPool::Impl {
  const ThreadPool* owner = nullptr;
  int threads = 1;
  std::mutex job_mutex;  // held by the caller for a whole job: callers from several threads take turns
  std::vector<std::thread> workers;
  std::mutex mutex;
  std::condition_variable wake;
  std::atomic<std::uint64_t> ticket{0};
  std::atomic<int> sleepers{0};
  std::atomic<bool> stop{false};
  const std::function<void(std::int64_t, std::int64_t)>* fn = nullptr;
  std::int64_t n = 0;
  bool one_each = false;  // run_per_thread: every thread takes at most one chunk of the job
  std::atomic<std::int64_t> done{0};
  std::mutex error_mutex;
  std::exception_ptr error;

  static std::uint64_t gen_of(std::uint64_t t) { return t >> 32; }
  static std::uint64_t chunks_of(std::uint64_t t) { return (t >> 16) & 0xffffu; }
  static std::uint64_t next_of(std::uint64_t t) { return t & 0xffffu; }

  // Runs chunks of generation `gen` until none is left unclaimed.
  void run_chunks(std::uint64_t gen) {
    std::uint64_t t = ticket.load(std::memory_order_acquire);
    for (;;) {
      if (gen_of(t) != gen || next_of(t) >= chunks_of(t)) return;
      if (!ticket.compare_exchange_weak(t, t + 1, std::memory_order_acq_rel,
                                        std::memory_order_acquire))
        continue;
      const std::int64_t chunks = static_cast<std::int64_t>(chunks_of(t));
      const std::int64_t c = static_cast<std::int64_t>(next_of(t));
      try {
        (*fn)(n * c / chunks, n * (c + 1) / chunks);
      } catch (...) {
        std::lock_guard<std::mutex> lock(error_mutex);
        if (!error) error = std::current_exception();
      }
      done.fetch_add(1, std::memory_order_acq_rel);
      if (one_each) return;
      t = ticket.load(std::memory_order_acquire);
    }
  }

  // `seen`: the generation current when the worker started; it waits for a later one, so a
  // worker started by resize never takes a finished job for a new one.
  void worker_loop(std::uint64_t seen) {
    for (;;) {
      // Spin briefly: a decode step issues a parallel_for every few tens of microseconds,
      // and a condition-variable wake-up costs about as much as the work itself.
      const auto spin_until = std::chrono::steady_clock::now() + std::chrono::microseconds(300);
      std::uint64_t gen = 0;
      for (int i = 0;; ++i) {
        if (stop.load(std::memory_order_relaxed)) return;
        gen = gen_of(ticket.load(std::memory_order_acquire));
        if (gen != seen) break;
        if ((i & 63) == 63 && std::chrono::steady_clock::now() > spin_until) {
          std::unique_lock<std::mutex> lock(mutex);
          sleepers.fetch_add(1, std::memory_order_seq_cst);
          wake.wait(lock, [&] {
            gen = gen_of(ticket.load(std::memory_order_seq_cst));
            return stop.load() || gen != seen;
          });
          sleepers.fetch_sub(1, std::memory_order_relaxed);
          if (stop.load()) return;
          break;
        }
#if defined(__x86_64__) || defined(__i386__)
        __builtin_ia32_pause();
#endif
      }
      seen = gen;
      const RunningPool inside(owner);
      run_chunks(gen);
    }
  }
};

ThreadPool::ThreadPool(int threads) : impl_(std::make_unique<Impl>()) {
  impl_->owner = this;
  resize(threads);
}

void ThreadPool::resize(int threads) {
  std::lock_guard<std::mutex> job(impl_->job_mutex);
  if (!impl_->workers.empty()) {
    {
      std::lock_guard<std::mutex> lock(impl_->mutex);
      impl_->stop.store(true);
    }
    impl_->wake.notify_all();
    for (auto& t : impl_->workers) t.join();
    impl_->workers.clear();
    impl_->stop.store(false);
  }
  if (threads <= 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  impl_->threads = threads;
  const std::uint64_t current = Impl::gen_of(impl_->ticket.load(std::memory_order_acquire));
  impl_->workers.reserve(static_cast<std::size_t>(threads - 1));
  for (int i = 1; i < threads; ++i) impl_->workers.emplace_back([this, current] { impl_->worker_loop(current); });
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard<std::mutex> lock(impl_->mutex);
    impl_->stop.store(true);
  }
  impl_->wake.notify_all();
  for (auto& t : impl_->workers) t.join();
}

int ThreadPool::size() const { return impl_->threads; }

void ThreadPool::parallel_for(std::int64_t n, std::int64_t grain,
                              const std::function<void(std::int64_t, std::int64_t)>& fn) {
  if (n <= 0) return;
  grain = std::max<std::int64_t>(grain, 1);
  Impl& p = *impl_;
  if (n <= grain || p.threads == 1 || running_pool == this) {
    fn(0, n);
    return;
  }
  // Chunks of at least `grain` items, a few per thread so a descheduled worker (the machine
  // is shared) does not hold everything up: the others take its share.
  std::int64_t chunks = std::min<std::int64_t>(n / grain, 4 * static_cast<std::int64_t>(p.threads));
  run(n, std::clamp<std::int64_t>(chunks, 1, 0xffff), fn, false);
}

void ThreadPool::run_per_thread(const std::function<void(int)>& fn) {
  Impl& p = *impl_;
  if (running_pool == this) throw std::logic_error("ThreadPool::run_per_thread from inside one of its own jobs");
  if (p.threads == 1) {
    fn(0);
    return;
  }
  run(p.threads, p.threads, [&](std::int64_t begin, std::int64_t) { fn(static_cast<int>(begin)); }, true);
}

void ThreadPool::run(std::int64_t n, std::int64_t chunks, const std::function<void(std::int64_t, std::int64_t)>& fn,
                     bool one_each) {
  Impl& p = *impl_;
  std::lock_guard<std::mutex> job(p.job_mutex);
  const RunningPool inside(this);
  // No chunk of the previous job is running (it returned after all were done), and late
  // workers only ever read `ticket`: the fields are free to write.
  p.fn = &fn;
  p.one_each = one_each;
  p.n = n;
  p.done.store(0, std::memory_order_relaxed);
  p.error = nullptr;
  const std::uint64_t gen = Impl::gen_of(p.ticket.load(std::memory_order_relaxed)) + 1;
  p.ticket.store((gen << 32) | (static_cast<std::uint64_t>(chunks) << 16), std::memory_order_seq_cst);
  if (p.sleepers.load(std::memory_order_seq_cst) > 0) {
    { std::lock_guard<std::mutex> lock(p.mutex); }
    p.wake.notify_all();
  }
  p.run_chunks(gen);
  for (int i = 0; p.done.load(std::memory_order_acquire) < chunks; ++i) {
    if (i > 4096) std::this_thread::yield();
#if defined(__x86_64__) || defined(__i386__)
    else __builtin_ia32_pause();
#endif
  }
  if (p.error) {
    std::exception_ptr e = p.error;
    p.error = nullptr;
    std::rethrow_exception(e);
  }
}

}  // namespace bla::common
