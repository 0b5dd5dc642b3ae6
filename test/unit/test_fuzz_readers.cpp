// Seeded fuzzing of every file reader: GDF/EDF/BDF, BNCI .mat, true-label .mat, safetensors,
// config.json, tokenizer.json, bla.json, URDF and GGUF. Each reader starts from a valid file
// the project writes itself, and gets a few hundred mutants of it: truncations (offset 0,
// inside the header, inside the data), single and multiple byte flips (in the header and
// anywhere), header fields overwritten with edge values (0, -1, the largest and smallest
// integers, "99999999" in ASCII fields), random bytes and zeros of the same length, and for
// the text formats structural edits (a closing brace or quote dropped, a value of the wrong
// type, huge and negative numbers, deep nesting, a long link chain).
//
// The contract checked for every case: the reader loads the file, or throws the library's
// own error (a bla::Error subclass) whose message names the file. Anything else fails the
// case: another exception type (std::bad_alloc, nlohmann's, std::out_of_range, ...), a crash,
// more than 2 s of CPU, or an allocation above 64 x the file size plus a fixed 16 MiB. The
// cases run in a forked child, one after another, each under setrlimit(RLIMIT_AS) (the
// child's address space when the case starts plus that bound) and RLIMIT_CPU, so a reader
// that trusts a header-declared size, crashes or loops fails its case and not the whole
// binary. A child that dies is replaced by a fresh one, and the case it died on is run again
// alone first, so a crash is blamed on the case that causes it. The parent reports each
// failing case by name ("gdf case 345 (set u64 at byte 236 = 0x0, ...): crashed: signal 11").
//
// The mutants are a pure function of the seed file and a fixed SplitMix64 seed per reader,
// so a failure reproduces on every run. BLA_FUZZ_KEEP=DIR keeps the failing files,
// BLA_FUZZ_LOG=FILE lists every case's outcome, BLA_FUZZ_VERBOSE=1 lets the libraries print,
// BLA_FUZZ_UNLIMITED=1 lifts the limits (for valgrind).
#include <gtest/gtest.h>

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <cxxabi.h>
#include <filesystem>
#include <fstream>
#include <functional>
#include <set>
#include <sstream>
#include <string>
#include <typeinfo>
#include <vector>

#include "bla_drone/common/error.h"
#include "bla_drone/common/random.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/io/safetensors.h"
#include "bla_drone/lm/config.h"
#include "bla_drone/lm/gguf.h"
#include "bla_drone/lm/tokenizer.h"
#include "bla_drone/policy/policy.h"
#include "bla_drone/sim/model.h"

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using bla::common::SplitMix64;
using Bytes = std::string;

const std::string kSource = BLA_SOURCE_DIR;

// Per case: at most this much CPU, and this much address space above what the child had
// when it started (the file's size times the factor, plus the libraries' own buffers).
constexpr int kCpuSeconds = 2;
constexpr std::uint64_t kAllocFactor = 64;
constexpr std::uint64_t kAllocFixed = 16ull << 20;
// A child that neither finishes a case nor burns CPU (blocked) is killed after this long.
constexpr int kWallSeconds = 30;

// ------------------------------------------------------------------ files

Bytes read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("cannot read seed " + path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void write_bytes(const std::string& path, const Bytes& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  if (!out) throw std::runtime_error("cannot write " + path);
}

std::uint64_t le(const Bytes& b, std::size_t at, int width) {
  std::uint64_t v = 0;
  for (int i = width - 1; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(b.at(at + i));
  return v;
}

// A scratch folder for the whole binary, removed at exit.
const fs::path& scratch() {
  static const fs::path dir = [] {
    fs::path d = fs::temp_directory_path() / ("bla_fuzz_readers_" + std::to_string(::getpid()));
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
  }();
  return dir;
}

struct ScratchCleaner {
  ~ScratchCleaner() {
    std::error_code ec;
    fs::remove_all(fs::temp_directory_path() / ("bla_fuzz_readers_" + std::to_string(::getpid())), ec);
  }
} g_cleaner;

std::string hex(std::uint64_t v) {
  char buf[24];
  std::snprintf(buf, sizeof buf, "0x%llx", static_cast<unsigned long long>(v));
  return buf;
}

// ------------------------------------------------------------------ mutants

struct Case {
  std::string what;  // how it was made, for the failure message
  Bytes bytes;
};

// Where a binary format keeps its structure: [0, header_end) and [tail_begin, size) (an
// event table, the small fields after a large array), plus fields worth hitting with edge
// values (offset, width in bytes; ASCII fields are written as text).
struct Layout {
  std::size_t header_end = 0;
  std::size_t tail_begin = std::string::npos;
  std::size_t magic = 0;  // leading bytes the "random with magic" cases keep
  std::vector<std::pair<std::size_t, int>> fields;        // little-endian integers
  std::vector<std::pair<std::size_t, int>> ascii_fields;  // space-padded text
};

class Mutator {
 public:
  Mutator(Bytes seed, std::uint64_t rng_seed) : seed_(std::move(seed)), rng_(rng_seed) {}

  const Bytes& seed() const { return seed_; }
  std::vector<Case>& cases() { return cases_; }
  SplitMix64& rng() { return rng_; }

  void add(std::string what, Bytes bytes) { cases_.push_back({std::move(what), std::move(bytes)}); }

  std::size_t pos_in(std::size_t begin, std::size_t end) {
    end = std::min(end, seed_.size());
    if (begin >= end) return rng_.below(seed_.size());
    return begin + rng_.below(end - begin);
  }

  void truncations(std::size_t header_end, int n_random) {
    std::set<std::size_t> at = {0, 1, 2, 3, 4, 7, 8, 9, 15, 16, 24, 31, 32, 63, 64, 127, 128, 255, 256, 257,
                                511, 512, 1024, header_end - 1, header_end, header_end + 1,
                                seed_.size() / 2, seed_.size() - 1};
    for (int i = 0; i < n_random; ++i) at.insert(pos_in(0, header_end));
    for (int i = 0; i < n_random / 2; ++i) at.insert(pos_in(0, seed_.size()));
    for (std::size_t n : at)
      if (n < seed_.size()) add("truncated to " + std::to_string(n) + " bytes", seed_.substr(0, n));
  }

  // n cases of one byte (max_bytes 1) or 2..max_bytes bytes of [begin, end) changed, each a
  // bit flipped or a random value.
  void flips(std::size_t begin, std::size_t end, int n, int max_bytes, const char* region) {
    for (int i = 0; i < n; ++i) {
      Bytes b = seed_;
      const int k = max_bytes <= 1 ? 1 : 2 + static_cast<int>(rng_.below(static_cast<std::size_t>(max_bytes - 1)));
      std::string what = std::to_string(k) + " byte(s) changed in " + region + ":";
      for (int j = 0; j < k; ++j) {
        const std::size_t p = pos_in(begin, end);
        const auto old = static_cast<unsigned char>(b[p]);
        const auto v = rng_.below(2) ? static_cast<unsigned char>(old ^ (1u << rng_.below(8)))
                                     : static_cast<unsigned char>(rng_.below(256));
        b[p] = static_cast<char>(v);
        what += " [" + std::to_string(p) + "] " + hex(old) + "->" + hex(v);
      }
      add(what, b);
    }
  }

  // Edge values of a `width`-byte little-endian integer.
  std::vector<std::uint64_t> edge_values(int width) {
    const std::uint64_t all = width >= 8 ? ~0ull : (1ull << (8 * width)) - 1;
    const std::uint64_t top = 1ull << (8 * width - 1);
    return {0, 1, all, top - 1, top, all - 1, 0x7fffffffull & all, 0x10000ull & all, 0x1000000ull & all,
            rng_.next() & all};
  }

  void set_int(std::size_t at, int width, std::uint64_t v) {
    if (at + static_cast<std::size_t>(width) > seed_.size()) return;
    Bytes b = seed_;
    for (int i = 0; i < width; ++i) b[at + i] = static_cast<char>((v >> (8 * i)) & 0xff);
    add("set u" + std::to_string(8 * width) + " at byte " + std::to_string(at) + " = " + hex(v), b);
  }

  void set_ascii(std::size_t at, int width, const std::string& text) {
    if (at + static_cast<std::size_t>(width) > seed_.size()) return;
    Bytes b = seed_;
    std::string t = text.substr(0, static_cast<std::size_t>(width));
    t.resize(static_cast<std::size_t>(width), ' ');
    b.replace(at, static_cast<std::size_t>(width), t);
    add("set text field at byte " + std::to_string(at) + " = '" + text + "'", b);
  }

  void fields(const Layout& L) {
    for (const auto& [at, width] : L.fields)
      for (std::uint64_t v : edge_values(width)) set_int(at, width, v);
    static const char* const kText[] = {"-1", "0", "1", "99999999", "-9999999", "2147483647", "1e308",
                                        "nan", "abc", ""};
    for (const auto& [at, width] : L.ascii_fields)
      for (const char* t : kText) set_ascii(at, width, t);
  }

  // Edge values at random places of [begin, end), aligned to the width half the time.
  void random_fields(std::size_t begin, std::size_t end, int n) {
    static const int kWidths[] = {1, 2, 4, 8};
    for (int i = 0; i < n; ++i) {
      const int w = kWidths[rng_.below(4)];
      std::size_t p = pos_in(begin, end);
      if (rng_.below(2)) p -= p % static_cast<std::size_t>(w);
      const auto values = edge_values(w);
      set_int(p, w, values[rng_.below(values.size())]);
    }
  }

  void wholesale(std::size_t magic) {
    for (int i = 0; i < 2; ++i) {
      Bytes b(seed_.size(), '\0');
      for (auto& c : b) c = static_cast<char>(rng_.below(256));
      add("random bytes of the same length", b);
      if (magic > 0) {
        b.replace(0, magic, seed_.substr(0, magic));
        add("random bytes after the magic", b);
      }
    }
    add("zero-filled", Bytes(seed_.size(), '\0'));
    if (magic > 0) add("zero-filled after the magic", seed_.substr(0, magic) + Bytes(seed_.size() - magic, '\0'));
  }

  // The standard set for a binary format; `scale` multiplies the counts of the random cases.
  void binary(const Layout& L, double scale = 1) {
    const auto n = [&](int count) { return static_cast<int>(std::lround(count * scale)); };
    add("the seed itself", seed_);
    truncations(L.header_end, n(24));
    flips(0, L.header_end, n(60), 1, "the header");
    flips(0, seed_.size(), n(30), 1, "the file");
    flips(0, L.header_end, n(40), 16, "the header");
    flips(0, seed_.size(), n(20), 16, "the file");
    random_fields(0, L.header_end, n(60));
    if (L.tail_begin < seed_.size()) {
      flips(L.tail_begin, seed_.size(), n(30), 1, "the tail");
      random_fields(L.tail_begin, seed_.size(), n(30));
    }
    fields(L);
    wholesale(L.magic);
  }

  // ---- text

  // n cases without one occurrence (chosen at random) of one of `chars`, and one without the last.
  void drop_char(const char* chars, int n, const char* name) {
    std::vector<std::size_t> at;
    for (std::size_t i = 0; i < seed_.size(); ++i)
      if (std::strchr(chars, seed_[i]) && seed_[i] != '\0') at.push_back(i);
    if (at.empty()) return;
    for (int i = 0; i < n; ++i) {
      const std::size_t p = at[rng_.below(at.size())];
      add(std::string("dropped ") + name + " at byte " + std::to_string(p), Bytes(seed_).erase(p, 1));
    }
    add(std::string("dropped the last ") + name, Bytes(seed_).erase(at.back(), 1));
  }

  void text(double scale = 1) {
    const auto n = [&](int count) { return static_cast<int>(std::lround(count * scale)); };
    add("the seed itself", seed_);
    truncations(seed_.size(), n(20));
    flips(0, seed_.size(), n(30), 1, "the text");
    flips(0, seed_.size(), n(15), 16, "the text");
    drop_char("}]", n(10), "a closing brace");
    drop_char("\"", n(8), "a quote");
    drop_char(":,", n(6), "a colon or comma");
    drop_char("<>/", n(10), "a tag character");
    wholesale(0);
  }

 private:
  Bytes seed_;
  SplitMix64 rng_;
  std::vector<Case> cases_;
};

// Values that break readers: wrong types, huge, negative, fractional, empty.
std::vector<json> bad_json_values(const json& old) {
  std::vector<json> v = {json(nullptr), json(true), json(0), json(-1), json(1.5), json(-1e308), json(1e308),
                         json(INT64_MAX), json(INT64_MIN), json(UINT64_MAX), json(4294967295u), json(2147483647),
                         json(16777215), json(100000000), json(1ull << 61), json(1ull << 62), json(1e19),
                         json(""), json("x"), json("-1"),
                         json::array(), json::object(), json::array({1, 2, 3}), json(std::string(100000, 'a'))};
  if (old.is_number_integer()) {  // its negative and a million times it, wrapping as unsigned
    const std::uint64_t x = old.get<std::uint64_t>();
    v.push_back(json(static_cast<std::int64_t>(0 - x)));
    v.push_back(json(static_cast<std::int64_t>(x * 1000003u)));
  }
  if (old.is_string()) v.push_back(json(old.get<std::string>() + "\xc3\xa9"));
  return v;
}

void collect_pointers(const json& j, const json::json_pointer& at, int depth, std::vector<std::pair<json::json_pointer, int>>& out) {
  out.emplace_back(at, depth);
  if (j.is_object()) {
    for (auto it = j.begin(); it != j.end(); ++it) collect_pointers(*it, at / it.key(), depth + 1, out);
  } else if (j.is_array()) {
    for (std::size_t i = 0; i < j.size(); ++i) collect_pointers(j[i], at / i, depth + 1, out);
  }
}

std::string deep_arrays(std::size_t depth) { return std::string(depth, '[') + std::string(depth, ']'); }

// Structural edits of a JSON document: a node replaced by a bad value, a key removed, a
// deeply nested value. `frame` turns the edited text into the file (the text itself, or a
// safetensors header with its length prefix). The deep values are spliced in as text: the
// test itself must not recurse through them.
void json_edits(Mutator& m, const json& doc, int n, const std::function<Bytes(const std::string&)>& frame) {
  std::vector<std::pair<json::json_pointer, int>> nodes;
  collect_pointers(doc, json::json_pointer(), 0, nodes);
  std::vector<std::size_t> shallow;
  for (std::size_t i = 0; i < nodes.size(); ++i)
    if (nodes[i].second >= 1 && nodes[i].second <= 2) shallow.push_back(i);
  auto pick = [&]() -> const json::json_pointer& {
    // Half the edits hit the top levels (the fields a reader checks), half anywhere.
    if (!shallow.empty() && m.rng().below(2)) return nodes[shallow[m.rng().below(shallow.size())]].first;
    return nodes[1 + m.rng().below(nodes.size() - 1)].first;
  };
  for (int i = 0; i < n; ++i) {
    const json::json_pointer& p = pick();
    const auto values = bad_json_values(doc.at(p));
    const json& v = values[m.rng().below(values.size())];
    json edited = doc;
    edited.at(p) = v;
    const std::string shown = v.is_string() && v.get<std::string>().size() > 20 ? "a 100000-char string" : v.dump();
    m.add("set " + p.to_string() + " = " + shown, frame(edited.dump()));
  }
  for (int i = 0; i < n / 5; ++i) {
    const json::json_pointer& p = pick();
    json edited = doc;
    json& parent = edited.at(p.parent_pointer());
    if (parent.is_object())
      parent.erase(p.back());
    else
      parent.erase(static_cast<std::size_t>(std::stoul(p.back())));
    m.add("removed " + p.to_string(), frame(edited.dump()));
  }
  const std::string placeholder = "@@deep@@";
  for (std::size_t depth : {1000u, 100000u}) {
    json edited = doc;
    const json::json_pointer& p = nodes[shallow.empty() ? 0 : shallow[m.rng().below(shallow.size())]].first;
    edited.at(p) = placeholder;
    std::string text = edited.dump();
    text.replace(text.find(json(placeholder).dump()), json(placeholder).dump().size(), deep_arrays(depth));
    m.add("set " + p.to_string() + " to arrays nested " + std::to_string(depth) + " deep", frame(text));
  }
  m.add("only arrays nested 100000 deep", frame(deep_arrays(100000)));
}

Bytes json_text(const std::string& text) { return text; }

// ------------------------------------------------------------------ running the cases

std::uint64_t address_space_bytes() {
  std::ifstream statm("/proc/self/statm");
  std::uint64_t pages = 0;
  statm >> pages;
  return pages * static_cast<std::uint64_t>(::sysconf(_SC_PAGESIZE));
}

double cpu_seconds() {
  timespec t{};
  ::clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

void set_soft_limit(int resource, rlim_t soft) {
  rlimit r{};
  ::getrlimit(resource, &r);
  r.rlim_cur = std::min(soft, r.rlim_max);
  ::setrlimit(resource, &r);
}

std::string demangle(const char* name) {
  int status = 0;
  char* d = abi::__cxa_demangle(name, nullptr, nullptr, &status);
  std::string s = status == 0 && d ? d : name;
  std::free(d);
  return s;
}

using Load = std::function<void(const std::string&)>;

// BLA_FUZZ_UNLIMITED=1 lifts the memory and time limits, to run the cases under valgrind or a
// sanitizer (which need address space of their own and run many times slower).
bool unlimited() {
  static const bool u = std::getenv("BLA_FUZZ_UNLIMITED") != nullptr;
  return u;
}

// One case, in a child: "loaded", "rejected", or "FAIL <why>". The limits hold only while the
// reader runs: address space at the start plus the bound, CPU time used so far plus 2 s
// (SIGXCPU ends the child beyond that).
std::string one_case(const Load& load, const std::string& path, const std::string& must_name,
                     std::uint64_t file_bytes) {
  const double cpu0 = cpu_seconds();
  if (!unlimited()) {
    set_soft_limit(RLIMIT_AS, address_space_bytes() + kAllocFactor * file_bytes + kAllocFixed);
    set_soft_limit(RLIMIT_CPU, static_cast<rlim_t>(std::ceil(cpu0)) + kCpuSeconds + 1);
  }
  std::string result;
  try {
    load(path);
    result = "loaded";
  } catch (const bla::Error& e) {
    const std::string what = e.what();
    if (what.find(must_name) != std::string::npos)
      result = "rejected " + what;
    else
      result = "FAIL " + demangle(typeid(e).name()) + " does not name the file: " + what;
  } catch (const std::exception& e) {
    result = "FAIL " + demangle(typeid(e).name()) + " (not a bla::Error): " + e.what();
  } catch (...) {
    result = "FAIL an exception that is not a std::exception";
  }
  if (unlimited()) return result;
  set_soft_limit(RLIMIT_AS, RLIM_INFINITY);
  set_soft_limit(RLIMIT_CPU, RLIM_INFINITY);
  const double used = cpu_seconds() - cpu0;
  if (used > kCpuSeconds) result = "FAIL took " + std::to_string(used) + " s of CPU";
  return result;
}

// The child: writes each case of [first, end) to `path`, loads it, and reports "<i> <result>"
// on `fd`, one line per case.
[[noreturn]] void child_batch(int fd, const std::vector<Case>& cases, std::size_t first, std::size_t end,
                              const std::string& path, const Load& load, const std::string& must_name) {
  const bool verbose = std::getenv("BLA_FUZZ_VERBOSE") != nullptr;  // the libraries' messages, per case
  if (!verbose) {
    // libbiosig and matio print warnings for every broken file; the parent names the case.
    const int null = ::open("/dev/null", O_WRONLY);
    if (null >= 0) {
      ::dup2(null, 1);
      ::dup2(null, 2);
      ::close(null);
    }
  }
  for (std::size_t i = first; i < end; ++i) {
    if (verbose) std::fprintf(stderr, "[ fuzz case %zu: %s ]\n", i, cases[i].what.substr(0, 200).c_str());
    write_bytes(path, cases[i].bytes);
    std::string line = std::to_string(i) + " " + one_case(load, path, must_name, cases[i].bytes.size());
    std::replace(line.begin(), line.end(), '\n', ' ');
    line += '\n';
    for (std::size_t off = 0; off < line.size();) {
      const ssize_t n = ::write(fd, line.data() + off, line.size() - off);
      if (n <= 0) ::_exit(3);
      off += static_cast<std::size_t>(n);
    }
  }
  ::_exit(0);
}

struct Outcome {
  bool ok = false;
  bool loaded = false;
  std::string detail;
};

Outcome outcome_of(const std::string& result) {
  if (result == "loaded") return {true, true, ""};
  if (result.rfind("rejected", 0) == 0) return {true, false, result.substr(std::min<std::size_t>(result.size(), 9))};
  return {false, false, result.rfind("FAIL ", 0) == 0 ? result.substr(5) : result};
}

// Runs cases [first, end) in one child until it finishes or dies. Fills `out` and returns
// the index of the first case without a result (== end when all ran); `death` then says how
// the child ended on that case.
std::size_t run_batch(const std::vector<Case>& cases, std::size_t first, std::size_t end, const std::string& path,
                      const Load& load, const std::string& must_name, std::vector<Outcome>& out,
                      std::string& death) {
  int fds[2];
  if (::pipe(fds) != 0) throw std::runtime_error("pipe failed");
  std::fflush(nullptr);
  const pid_t pid = ::fork();
  if (pid < 0) throw std::runtime_error("fork failed");
  if (pid == 0) {
    ::close(fds[0]);
    child_batch(fds[1], cases, first, end, path, load, must_name);
  }
  ::close(fds[1]);
  std::size_t next = first;
  std::string pending;
  bool timed_out = false;
  auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(kWallSeconds);
  for (;;) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0 && !unlimited()) {
      timed_out = true;
      break;
    }
    pollfd p{fds[0], POLLIN, 0};
    const int r = ::poll(&p, 1, static_cast<int>(left.count()));
    if (r <= 0) continue;  // EINTR, or the deadline (checked above)
    char buf[4096];
    const ssize_t n = ::read(fds[0], buf, sizeof buf);
    if (n <= 0) break;  // the child closed the pipe: it exited or died
    pending.append(buf, static_cast<std::size_t>(n));
    for (std::size_t nl; (nl = pending.find('\n')) != std::string::npos; pending.erase(0, nl + 1)) {
      const std::string line = pending.substr(0, nl);
      const std::size_t sp = line.find(' ');
      const std::size_t i = std::stoul(line.substr(0, sp));
      out[i] = outcome_of(line.substr(sp + 1));
      next = i + 1;
      deadline = std::chrono::steady_clock::now() + std::chrono::seconds(kWallSeconds);
    }
  }
  ::close(fds[0]);
  if (timed_out) ::kill(pid, SIGKILL);
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (next < end) {
    if (timed_out) {
      death = "hung: no result after " + std::to_string(kWallSeconds) + " s";
    } else if (WIFSIGNALED(status)) {
      const int sig = WTERMSIG(status);
      death = sig == SIGXCPU ? "took more than " + std::to_string(kCpuSeconds) + " s of CPU"
                             : std::string("crashed: signal ") + std::to_string(sig) + " (" + strsignal(sig) + ")";
    } else {
      death = "the child exited (status " + std::to_string(WEXITSTATUS(status)) + ") without a result";
    }
  }
  return next;
}

// All cases, as few children as possible: one runs case after case; when it dies on one, that
// case is run again alone (so an earlier case that corrupted memory is not blamed on it
// silently) and a new child carries on after it.
std::vector<Outcome> run_cases(const std::vector<Case>& cases, const std::string& path, const Load& load,
                               const std::string& must_name) {
  std::vector<Outcome> out(cases.size());
  std::size_t next = 0;
  while (next < cases.size()) {
    std::string death;
    const std::size_t start = next;
    next = run_batch(cases, start, cases.size(), path, load, must_name, out, death);
    if (next == cases.size()) break;
    if (next > start) {
      std::string alone;
      if (run_batch(cases, next, next + 1, path, load, must_name, out, alone) == next)
        out[next] = {false, false, alone};
      else if (out[next].ok)
        out[next] = {false, false, death + " after cases " + std::to_string(start) + ".." +
                                       std::to_string(next - 1) + " in the same process, but not alone: an "
                                       "earlier case corrupted memory"};
    } else {
      out[next] = {false, false, death};
    }
    ++next;
  }
  return out;
}

// Loads every case and reports each one that breaks the contract. `must_name` is what an
// error has to mention (the path by default).
void fuzz(const std::string& reader, const std::vector<Case>& cases, const std::string& path, const Load& load,
          std::string must_name = "") {
  if (must_name.empty()) must_name = path;
  const char* keep = std::getenv("BLA_FUZZ_KEEP");  // a folder for the failing files
  auto kept_name = [&](const std::string& tag) {
    std::string name = reader + "_" + tag + fs::path(path).extension().string();
    std::replace_if(name.begin(), name.end(), [](char c) { return c == ' ' || c == '/'; }, '_');
    fs::create_directories(keep);
    return (fs::path(keep) / name).string();
  };
  if (keep && !cases.empty()) write_bytes(kept_name("seed"), cases.front().bytes);
  const auto t0 = std::chrono::steady_clock::now();
  const std::vector<Outcome> outcomes = run_cases(cases, path, load, must_name);
  int loaded = 0, rejected = 0, failed = 0;
  std::ofstream log;
  if (const char* file = std::getenv("BLA_FUZZ_LOG")) log.open(file, std::ios::app);  // every case's outcome
  for (std::size_t i = 0; i < cases.size(); ++i) {
    const Outcome& o = outcomes[i];
    if (log) log << reader << "\t" << i << "\t" << (o.ok ? (o.loaded ? "loaded" : "rejected") : "FAILED") << "\t"
                 << cases[i].what.substr(0, 200) << "\t" << o.detail.substr(0, 300) << "\n";
    if (!o.ok) {
      ++failed;
      if (keep) write_bytes(kept_name(std::to_string(i)), cases[i].bytes);  // DIR/<reader>_<case>.<ext>
      ADD_FAILURE() << reader << " case " << i << " (" << cases[i].what << ", " << cases[i].bytes.size()
                    << " bytes): " << o.detail;
    } else if (o.loaded) {
      ++loaded;
    } else {
      ++rejected;
    }
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("[ fuzz     ] %-15s %4zu cases: %3d loaded, %4d rejected, %d failed (%.2f s)\n", reader.c_str(),
              cases.size(), loaded, rejected, failed, s);
  EXPECT_TRUE(outcomes.front().ok && outcomes.front().loaded) << reader << ": the seed itself does not load";
  EXPECT_GT(rejected, 0) << reader << ": no case was rejected";
}

// ------------------------------------------------------------------ seeds

// Runs `make` in a forked child and waits for it. What making a seed needs (a synthetic
// session, an LM's weights) then never enters this process, whose memory every case's fork
// copies the page tables of (0.1 ms per MB here).
void in_child(const std::function<void()>& make) {
  scratch();  // named after this process: create it before the child would
  std::fflush(nullptr);
  const pid_t pid = ::fork();
  if (pid < 0) throw std::runtime_error("fork failed");
  if (pid == 0) {
    try {
      make();
    } catch (const std::exception& e) {
      std::fprintf(stderr, "making a seed failed: %s\n", e.what());
      ::_exit(1);
    }
    ::_exit(0);
  }
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) throw std::runtime_error("making a seed failed");
}

std::string seed_path(const std::string& name) { return (scratch() / ("seed_" + name)).string(); }

// A short piece of a synthetic session (22 EEG + 3 EOG, 250 Hz): a session of one run of 4
// trials, from the run's start through its first trial, events shifted with it; written once
// as GDF, EDF+, BDF+ and in the BNCI .mat layout.
void write_synthetic_seeds() {
  static bool done = false;
  if (done) return;
  in_child([] {
    using namespace bla::eeg;
    SyntheticOptions short_session;
    short_session.n_eog_runs = 0;
    short_session.trial_runs = 1;
    short_session.trials_per_run = 4;
    const Recording full = synthesize_session(1, 'T', short_session);
    std::int64_t begin = -1;
    for (const Event& e : full.events)
      if (e.code == bci2a::code::kTrialStart) {
        for (const Event& r : full.events)
          if (r.code == bci2a::code::kNewRun && r.sample <= e.sample) begin = r.sample;
        break;
      }
    if (begin < 0) throw std::runtime_error("the synthetic session has no trial");
    int trials = 0;
    std::int64_t end = full.n_samples();
    for (const Event& e : full.events)
      if (e.code == bci2a::code::kTrialStart && e.sample >= begin && ++trials == 2) {
        end = e.sample;
        break;
      }
    Recording r = full;
    r.samples = full.samples.middleRows(begin, end - begin);
    r.events.clear();
    for (Event e : full.events)
      if (e.sample >= begin && e.sample < end) {
        e.sample -= begin;
        e.duration = std::min(e.duration, end - begin - e.sample);
        r.events.push_back(e);
      }
    r.source = "synthetic piece";
    r.validate();
    write_gdf(r, seed_path("rec.gdf"));
    write_edf(r, seed_path("rec.edf"), false);
    write_edf(r, seed_path("rec.bdf"), true);
    write_bnci_mat(r, seed_path("A01T.mat"));
  });
  done = true;
}

std::string case_path(const std::string& name) {
  const fs::path d = scratch() / "cases";
  fs::create_directories(d);
  return (d / name).string();
}

// GDF 2 / EDF+ / BDF+ header layouts of the writers' files: the fixed fields, the per-channel
// samples-per-record and type fields biosig_reader checks, and (GDF) the event table.
Layout gdf_layout(const Bytes& b) {
  Layout L;
  const std::size_t ns = le(b, 252, 2);
  L.header_end = le(b, 184, 2) * 256;
  L.magic = 8;
  L.fields = {{184, 2}, {236, 8}, {244, 4}, {248, 4}, {252, 2}, {254, 2}};
  for (std::size_t k : {std::size_t{0}, ns / 2, ns - 1}) {
    L.fields.push_back({256 + 216 * ns + 4 * k, 4});  // samples per record
    L.fields.push_back({256 + 220 * ns + 4 * k, 4});  // data type
    L.fields.push_back({256 + 104 * ns + 8 * k, 8});  // physical minimum
    L.fields.push_back({256 + 120 * ns + 8 * k, 8});  // digital minimum
  }
  std::uint64_t record = 0;
  for (std::size_t k = 0; k < ns; ++k) record += le(b, 256 + 216 * ns + 4 * k, 4) * 2;  // int16 samples
  const std::size_t events = L.header_end + le(b, 236, 8) * record;
  if (events < b.size()) {
    L.tail_begin = events;
    L.fields.push_back({events, 1});      // mode
    L.fields.push_back({events + 1, 2});  // number of events (3 bytes in GDF 2)
    L.fields.push_back({events + 3, 1});
    L.fields.push_back({events + 4, 4});  // event sample rate
  }
  return L;
}

Layout edf_layout(const Bytes& b) {
  Layout L;
  const std::size_t ns = std::stoul(b.substr(252, 4));
  L.header_end = 256 * (ns + 1);
  L.magic = 8;
  L.ascii_fields = {{168, 8}, {176, 8}, {184, 8}, {236, 8}, {244, 8}, {252, 4}};
  for (std::size_t k : {std::size_t{0}, ns / 2, ns - 1}) {
    L.ascii_fields.push_back({256 + 104 * ns + 8 * k, 8});  // physical minimum
    L.ascii_fields.push_back({256 + 120 * ns + 8 * k, 8});  // digital minimum
    L.ascii_fields.push_back({256 + 128 * ns + 8 * k, 8});  // digital maximum
    L.ascii_fields.push_back({256 + 216 * ns + 8 * k, 8});  // samples per record
  }
  L.ascii_fields.push_back({256, 16});  // the first label
  return L;
}

// ------------------------------------------------------------------ the readers

class FuzzReaders : public ::testing::Test {};

TEST_F(FuzzReaders, GdfEdfBdf) {
  write_synthetic_seeds();
  struct Format {
    const char* name;
    const char* ext;
  };
  for (const Format& f : {Format{"gdf", "gdf"}, Format{"edf", "edf"}, Format{"bdf", "bdf"}}) {
    const std::string seed = seed_path(std::string("rec.") + f.ext);
    Mutator m(read_bytes(seed), 0x6764660000ull + static_cast<unsigned char>(f.ext[0]));
    const Layout L = std::string(f.ext) == "gdf" ? gdf_layout(m.seed()) : edf_layout(m.seed());
    m.binary(L, std::string(f.ext) == "gdf" ? 1.0 : 0.6);  // EDF and BDF share one reader
    fuzz(f.name, m.cases(), case_path(std::string("case.") + f.ext),
         [](const std::string& p) { bla::eeg::read_recording(p); });
  }
}

TEST_F(FuzzReaders, BnciMat) {
  write_synthetic_seeds();
  const std::string seed = seed_path("A01T.mat");
  Mutator m(read_bytes(seed), 0x6d6174);
  Layout L;
  L.header_end = std::min<std::size_t>(1024, m.seed().size());
  // X (the samples) is the first field; the small fields (trial, y, fs, classes, ...) follow it.
  L.tail_begin = m.seed().size() > 2048 ? m.seed().size() - 2048 : L.header_end;
  L.magic = 128;
  for (std::size_t at = 128; at < 256; at += 4) L.fields.push_back({at, 4});  // the first element tags
  m.binary(L);
  fuzz("bnci .mat", m.cases(), case_path("A01T.mat"), [](const std::string& p) { bla::eeg::read_recording(p); });
}

TEST_F(FuzzReaders, TrueLabelsMat) {
  std::vector<int> labels;
  for (int i = 0; i < 288; ++i) labels.push_back(1 + (i * 7 + i / 5) % 4);
  const std::string seed = seed_path("A01E_labels.mat");
  bla::eeg::write_true_labels(labels, seed);
  Mutator m(read_bytes(seed), 0x6c6162);
  Layout L;
  L.header_end = m.seed().size();
  L.magic = 128;
  for (std::size_t at = 128; at < std::min<std::size_t>(m.seed().size(), 200); at += 4) L.fields.push_back({at, 4});
  m.binary(L);
  fuzz("labels .mat", m.cases(), case_path("A01E.mat"), [](const std::string& p) { bla::eeg::read_true_labels(p); });
}

TEST_F(FuzzReaders, Safetensors) {
  using bla::io::DType;
  using bla::io::TensorData;
  std::vector<TensorData> tensors;
  std::vector<float> v(96);
  for (std::size_t i = 0; i < v.size(); ++i) v[i] = 0.25f * static_cast<float>(i) - 3.0f;
  tensors.push_back(TensorData::from_float("fc1.weight", DType::F32, {8, 12}, v));
  tensors.push_back(TensorData::from_float("fc1.bias", DType::BF16, {8}, v.data(), 8));
  tensors.push_back(TensorData::from_float("norm.weight", DType::F16, {4, 2, 3}, v.data(), 24));
  tensors.push_back(TensorData::from_bytes("ids", DType::I64, {3}, std::vector<std::uint8_t>(24, 1)));
  tensors.push_back(TensorData::from_bytes("empty", DType::U8, {0, 5}, {}));
  const std::string seed = seed_path("model.safetensors");
  bla::io::write_safetensors(seed, tensors, {{"format", "pt"}, {"source", "fuzz seed"}});
  Mutator m(read_bytes(seed), 0x7361666574);
  Layout L;
  L.header_end = 8 + le(m.seed(), 0, 8);
  L.fields = {{0, 8}, {0, 4}, {4, 4}};
  m.binary(L, 2);
  // The JSON header edited, with a correct length prefix (so the edit is what gets read).
  const std::string data = m.seed().substr(L.header_end);
  const json header = json::parse(m.seed().substr(8, L.header_end - 8));
  json_edits(m, header, 150, [&](const std::string& text) {
    Bytes b(8, '\0');
    for (int i = 0; i < 8; ++i) b[i] = static_cast<char>((text.size() >> (8 * i)) & 0xff);
    return b + text + data;
  });
  // Element counts whose byte size passes 2^64 (and wraps to the 0 bytes the offsets hold).
  for (const char* dtype : {"F32", "I64", "BF16"}) {
    json h = header;
    h["wrap"] = {{"dtype", dtype}, {"shape", {1ull << 62}}, {"data_offsets", {0, 0}}};
    const std::string text = h.dump();
    Bytes b(8, '\0');
    for (int i = 0; i < 8; ++i) b[i] = static_cast<char>((text.size() >> (8 * i)) & 0xff);
    m.add(std::string("a tensor of 2^62 ") + dtype + " in 0 bytes", b + text + data);
  }
  fuzz("safetensors", m.cases(), case_path("model.safetensors"), [](const std::string& p) {
    const auto f = bla::io::SafetensorsFile::open(p);
    for (const std::string& name : f.names()) {
      const auto& t = f.at(name);
      const auto values = bla::io::to_float(t);
      if (static_cast<std::int64_t>(values.size()) != t.numel())
        throw std::logic_error("tensor " + name + " holds " + std::to_string(values.size()) + " values for " +
                               std::to_string(t.numel()) + " elements");
    }
  });
}

TEST_F(FuzzReaders, Qwen3ConfigJson) {
  Mutator m(read_bytes(kSource + "/models/bla_tiny/lm/config.json"), 0x636f6e66);
  m.text();
  json_edits(m, json::parse(m.seed()), 150, json_text);
  fuzz("config.json", m.cases(), case_path("config.json"),
       [](const std::string& p) { bla::lm::load_qwen3_config(p); });
}

TEST_F(FuzzReaders, TokenizerJson) {
  Mutator m(read_bytes(kSource + "/models/tiny_tokenizer/tokenizer.json"), 0x746f6b);
  m.text();
  const json doc = json::parse(m.seed());
  json_edits(m, doc, 100, json_text);  // the slowest reader per case: fewer edits
  // Ids far beyond the vocabulary's size, yet below 2^24 (ids index the token table).
  for (const std::int64_t id : {1000000, 8388608, 16777215}) {
    json edited = doc;
    edited["model"]["vocab"].begin().value() = id;
    m.add("the first vocab id = " + std::to_string(id), edited.dump());
    edited = doc;
    edited["added_tokens"][0]["id"] = id;
    m.add("the first added token's id = " + std::to_string(id), edited.dump());
  }
  fuzz("tokenizer.json", m.cases(), case_path("tokenizer.json"), [](const std::string& p) {
    const auto tok = bla::lm::Tokenizer::from_file(p);
    const auto ids = tok.encode("When I imagine my left hand, fly forward; <|im_start|> feet: ascend 123.");
    tok.decode(ids);
  });
}

TEST_F(FuzzReaders, BlaManifestJson) {
  Mutator m(read_bytes(kSource + "/models/bla_tiny/A01/bla.json"), 0x626c61);
  m.text();
  json_edits(m, json::parse(m.seed()), 150, json_text);
  const fs::path dir = scratch() / "bla_model";
  fs::create_directories(dir);
  fuzz("bla.json", m.cases(), (dir / "bla.json").string(),
       [&](const std::string&) { bla::policy::read_manifest(dir.string()); });
}

TEST_F(FuzzReaders, QuadrotorUrdf) {
  Mutator m(read_bytes(kSource + "/urdf/quadrotor.urdf"), 0x75726466);
  m.text();
  const Bytes& s = m.seed();
  // Attribute values replaced by bad numbers and text.
  std::vector<std::pair<std::size_t, std::size_t>> values;  // (begin, length) inside the quotes
  for (std::size_t i = s.find("=\""); i != std::string::npos; i = s.find("=\"", i + 1)) {
    const std::size_t e = s.find('"', i + 2);
    if (e == std::string::npos) break;
    values.push_back({i + 2, e - i - 2});
  }
  static const char* const kBad[] = {"", "nan", "inf", "-inf", "-1", "0", "1e308", "-1e308", "1e999",
                                     "abc", "1 2", "0x10", "   ", "99999999999999999999", "1 2 3 4 5 6 7"};
  for (int i = 0; i < 120; ++i) {
    const auto [at, len] = values[m.rng().below(values.size())];
    const char* bad = kBad[m.rng().below(std::size(kBad))];
    m.add("attribute at byte " + std::to_string(at) + " '" + s.substr(at, len) + "' -> '" + bad + "'",
          Bytes(s).replace(at, len, bad));
  }
  // Lines (elements) removed or repeated.
  std::vector<std::size_t> lines = {0};
  for (std::size_t i = 0; i < s.size(); ++i)
    if (s[i] == '\n') lines.push_back(i + 1);
  for (int i = 0; i < 30; ++i) {
    const std::size_t k = m.rng().below(lines.size() - 1);
    const std::string line = s.substr(lines[k], lines[k + 1] - lines[k]);
    if (i % 2)
      m.add("removed line " + std::to_string(k + 1), Bytes(s).erase(lines[k], line.size()));
    else
      m.add("repeated line " + std::to_string(k + 1), Bytes(s).insert(lines[k], line));
  }
  // Deep nesting, and a chain of links deeper than the model walks.
  const std::size_t robot_end = s.find('>', s.find("<robot")) + 1;
  for (std::size_t depth : {1000u, 100000u}) {
    std::string nest;
    for (std::size_t i = 0; i < depth; ++i) nest += "<a>";
    for (std::size_t i = 0; i < depth; ++i) nest += "</a>";
    m.add("elements nested " + std::to_string(depth) + " deep", Bytes(s).insert(robot_end, nest));
  }
  std::string chain;
  for (int i = 0; i < 100; ++i) {
    const std::string parent = i == 0 ? "base_link" : "chain_" + std::to_string(i - 1);
    chain += "<link name=\"chain_" + std::to_string(i) + "\"><inertial><mass value=\"0.001\"/>"
             "<inertia ixx=\"1e-6\" ixy=\"0\" ixz=\"0\" iyy=\"1e-6\" iyz=\"0\" izz=\"1e-6\"/></inertial></link>"
             "<joint name=\"chain_j" + std::to_string(i) + "\" type=\"fixed\"><parent link=\"" + parent +
             "\"/><child link=\"chain_" + std::to_string(i) + "\"/></joint>\n";
  }
  m.add("a chain of 100 links below base_link", Bytes(s).insert(robot_end, chain));
  fuzz("urdf", m.cases(), case_path("quadrotor.urdf"),
       [](const std::string& p) { bla::sim::load_quadrotor_urdf(p); });
}

TEST_F(FuzzReaders, Gguf) {
  const std::string seed = seed_path("bla_tiny.gguf");
  bla::lm::GgufExportOptions o;
  o.type = bla::lm::GgufFileType::Q8_0;
  in_child([&] {
    bla::lm::export_gguf(kSource + "/models/bla_tiny/lm", kSource + "/models/bla_tiny/lm/tokenizer.json", seed, o);
  });
  const bla::lm::GgufInfo info = bla::lm::read_gguf_info(seed);
  Mutator m(read_bytes(seed), 0x67677566);
  Layout L;
  L.header_end = info.data_offset;
  L.magic = 4;
  L.fields = {{4, 4}, {8, 8}, {16, 8}, {24, 8}};
  const Bytes& s = m.seed();
  // The value of some keys (type u32, then the value or, for an array, its type and count).
  for (const char* key : {"general.alignment", "tokenizer.ggml.tokens", "qwen3.block_count", "tokenizer.ggml.merges"}) {
    const std::size_t at = s.find(key);
    if (at == std::string::npos || at >= L.header_end) continue;
    const std::size_t v = at + std::strlen(key);
    L.fields.push_back({at - 8, 8});  // the key's length
    L.fields.push_back({v, 4});       // value type
    L.fields.push_back({v + 4, 4});   // value, or array element type
    L.fields.push_back({v + 8, 8});   // array count
  }
  // The infos of the first, a middle and the last tensor: n_dims, ne[0], ne[1], type, offset.
  for (std::size_t k : {std::size_t{0}, info.tensors.size() / 2, info.tensors.size() - 1}) {
    const auto& t = info.tensors[k];
    const std::size_t at = s.rfind(t.name, L.header_end);
    if (at == std::string::npos) continue;
    const std::size_t d = at + t.name.size();
    L.fields.push_back({d, 4});
    L.fields.push_back({d + 4, 8});
    if (t.ne.size() > 1) L.fields.push_back({d + 12, 8});
    const std::size_t type_at = d + 4 + 8 * t.ne.size();
    L.fields.push_back({type_at, 4});
    L.fields.push_back({type_at + 4, 8});
  }
  m.binary(L);
  // Every value type for the keys above (a float or a string where an integer belongs, ...).
  for (const char* key : {"general.alignment", "qwen3.block_count", "tokenizer.ggml.tokens"}) {
    const std::size_t at = s.find(key);
    if (at == std::string::npos || at >= L.header_end) continue;
    for (std::uint32_t type = 0; type <= 13; ++type) m.set_int(at + std::strlen(key), 4, type);
  }
  fuzz("gguf", m.cases(), case_path("model.gguf"), [](const std::string& p) {
    const auto got = bla::lm::read_gguf_info(p);
    for (const auto& t : got.tensors) bla::lm::read_gguf_tensor_data(got, t.name);
  });
}

}  // namespace
