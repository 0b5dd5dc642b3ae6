// The BNCI Horizon .mat layout of BCI Competition IV 2a (read and write, through libmatio)
// and the true-label files of the evaluation sessions.
//
// Layout (see ../shared/reference/bci_iv_2a.md): variable `data`, a 1 x R cell; each cell a
// 1 x 1 struct with
//   X         (samples, 25) double, microvolts: 22 EEG then 3 EOG
//   trial     (n_trials, 1) double, 1-based start sample of each trial within X
//   y         (n_trials, 1) double, class labels 1..4
//   fs        1 x 1 double, 250
//   classes   1 x 4 cell of char: 'left hand', 'right hand', 'feet', 'tongue'
//   artifacts (n_trials, 1) double, 1 = rejected trial
//   gender    char, 'm' / 'f'
//   age       1 x 1 double
// EOG calibration runs have empty trial / y / artifacts. A04T has 7 cells (one EOG run)
// instead of 9, so runs are classified by content (trials or none), never by position.
//
// Events made when reading, so that extract_trials and the GDF path see the same table:
//   32766 at each run's first sample (duration 0)
//   768   at each trial start (duration 0: a point marker, as the trial length varies with
//         the random break; the GDF writer and the synthetic generator use the same marker)
//   1023  at the trial start of each artifact trial (duration 0), after the 768
//   769..772 from y at +2 s, duration 1.25 s; 783 when y is empty or absent (at the trial
//         start instead when the run ends within 2 s of it)
// The EOG runs carry only their 32766: the .mat has no 276/277/1072 markers.
#include <fcntl.h>
#include <matio.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/trials.h"

namespace bla::eeg {

namespace {

namespace code = bci2a::code;

constexpr int kBnciColumns = bci2a::kNumEegChannels + bci2a::kNumEogChannels;  // 25

// The class names as the BNCI files spell them (with a space; bci2a::kClassNames uses '_').
constexpr const char* kBnciClassNames[bci2a::kNumClasses] = {"left hand", "right hand", "feet",
                                                             "tongue"};

// matio reports problems through its log; by default it prints them to stderr. We keep the
// last error message instead and put it into the EegError, so that a malformed file gives one
// clear message and nothing on the terminal.
thread_local std::string g_matio_message;

void matio_log(int log_level, char* message) {
  if ((log_level & (MATIO_LOG_LEVEL_ERROR | MATIO_LOG_LEVEL_CRITICAL | MATIO_LOG_LEVEL_WARNING)) &&
      message != nullptr)
    g_matio_message = message;
}

void install_matio_logger() {
  static std::once_flag once;
  std::call_once(once, [] { Mat_LogInitFunc("bla_drone", &matio_log); });
  g_matio_message.clear();
}

std::string matio_detail() {
  return g_matio_message.empty() ? std::string() : " (matio: " + g_matio_message + ")";
}

struct MatCloser {
  void operator()(mat_t* m) const { Mat_Close(m); }
};
struct VarFreer {
  void operator()(matvar_t* v) const { Mat_VarFree(v); }
};
using MatPtr = std::unique_ptr<mat_t, MatCloser>;
using VarPtr = std::unique_ptr<matvar_t, VarFreer>;

// ------------------------------------------------------------------ MAT5 layout check
//
// matio trusts a file's numbers where they disagree: a numeric array whose dimensions declare
// more elements than its data element holds is allocated at the declared size and read that
// far, past its data (into the next element, or past the end of the file, which leaves the
// rest of the buffer uninitialised); a cell or struct declaring 2^31 elements is allocated
// before a single one is read. So before matio reads a MAT 5 file, its element tree is walked
// here: every element lies inside its parent, a cell or struct has room for the elements it
// declares, and every numeric array's data element holds the elements its dimensions
// declare. Compressed elements (MATLAB's -v7 default) are inflated here, up to
// kMaxInflation times their size, and walked the same way. Other files (MAT 4, the HDF5
// based -v7.3) go to matio unchecked.

constexpr std::uint32_t kMiInt8 = 1, kMiInt32 = 5, kMiUint32 = 6, kMiMatrix = 14, kMiCompressed = 15;
constexpr std::uint64_t kMaxInflation = 64;  // EEG doubles compress 2-4x; zeros up to 1000x
constexpr int kMaxDepth = 32;

// Bytes per element of the MAT 5 types matio reads numeric data from; 0 for the others
// (matio leaves such an array's buffer unread).
std::uint64_t mi_size(std::uint32_t type) {
  switch (type) {
    case 1: case 2: return 1;           // miINT8, miUINT8
    case 3: case 4: return 2;           // miINT16, miUINT16
    case 5: case 6: case 7: return 4;   // miINT32, miUINT32, miSINGLE
    case 9: case 12: case 13: return 8; // miDOUBLE, miINT64, miUINT64
    default: return 0;
  }
}

class Mat5Check {
 public:
  Mat5Check(const std::string& path, bool swap) : path_(path), swap_(swap) {}

  // The top-level elements of the file's bytes after the 128-byte header.
  void file(const std::uint8_t* b, std::uint64_t size) {
    std::uint64_t at = 128;
    while (size - at >= 8) {
      const Tag t = tag(b, at, size, false, "variable", "");
      if (t.type == kMiMatrix) {
        matrix(b, t.data, t.data + t.bytes, 0, "");
      } else if (t.type == kMiCompressed) {
        const std::vector<std::uint8_t> z = inflate(b + t.data, t.bytes, at);
        const std::string in = " of the variable inflated from byte " + std::to_string(at);
        const Tag m = tag(z.data(), 0, z.size(), false, "variable", in);
        if (m.type != kMiMatrix) fail(0, in, "the compressed variable is not an array (type " + std::to_string(m.type) + ")");
        matrix(z.data(), m.data, m.data + m.bytes, 0, in);
      }
      at = t.next;
    }
  }

 private:
  struct Tag {
    std::uint32_t type = 0;
    std::uint64_t bytes = 0;  // of data
    std::uint64_t data = 0;   // where the data starts
    std::uint64_t next = 0;   // where the next element starts
    bool small = false;       // data packed into the tag
  };

  [[noreturn]] void fail(std::uint64_t at, const std::string& in, const std::string& what) const {
    throw EegError(path_ + ": corrupt MAT file at byte " + std::to_string(at) + in + ": " + what);
  }

  std::uint32_t u32(const std::uint8_t* p) const {
    std::uint32_t v;
    std::memcpy(&v, p, 4);
    return swap_ ? __builtin_bswap32(v) : v;
  }

  // The element tag at `at`, which must lie in [at, end) with its data; inner elements are
  // padded to 8 bytes (the padding may be missing at the very end of the parent).
  Tag tag(const std::uint8_t* b, std::uint64_t at, std::uint64_t end, bool padded, const char* what,
          const std::string& in) const {
    if (end < at || end - at < 8)
      fail(at, in, std::string("the ") + what + " tag runs past the end of its parent (byte " + std::to_string(end) + ")");
    Tag t;
    const std::uint32_t w0 = u32(b + at);
    if (w0 >> 16) {
      t.small = true;
      t.type = w0 & 0xffff;
      t.bytes = w0 >> 16;
      if (t.bytes > 4) fail(at, in, std::string("the ") + what + " packs " + std::to_string(t.bytes) + " bytes into a 4-byte tag");
      t.data = at + 4;
      t.next = at + 8;
      return t;
    }
    t.type = w0;
    t.bytes = u32(b + at + 4);
    t.data = at + 8;
    if (t.bytes > end - t.data)
      fail(at, in, std::string("the ") + what + " declares " + std::to_string(t.bytes) +
                       " bytes, past the end of its parent (byte " + std::to_string(end) + ")");
    t.next = padded ? std::min(end, t.data + (t.bytes + 7) / 8 * 8) : t.data + t.bytes;
    return t;
  }

  // The contents [begin, end) of one array element.
  void matrix(const std::uint8_t* b, std::uint64_t begin, std::uint64_t end, int depth, const std::string& in) {
    if (begin == end) return;  // an empty array
    if (depth > kMaxDepth) fail(begin, in, "cells and structs nested deeper than " + std::to_string(kMaxDepth));
    const Tag flags = tag(b, begin, end, true, "array flags", in);
    if (flags.small || (flags.type != kMiUint32 && flags.type != kMiInt32) || flags.bytes != 8)
      fail(begin, in, "the array flags are not 8 bytes of miUINT32");
    const std::uint32_t word = u32(b + flags.data);
    const unsigned cls = word & 0xff;
    const bool complex = (word & 0x0800) != 0;
    const Tag dims = tag(b, flags.next, end, true, "dimensions", in);
    if (dims.small || dims.type != kMiInt32 || dims.bytes % 4 != 0 || dims.bytes < 8 || dims.bytes > 13 * 4)
      fail(flags.next, in, "the dimensions are not 2..13 miINT32 values");
    std::uint64_t numel = 1;
    for (std::uint64_t k = 0; k < dims.bytes / 4; ++k)
      if (__builtin_mul_overflow(numel, static_cast<std::uint64_t>(u32(b + dims.data + 4 * k)), &numel))
        fail(dims.data, in, "the dimensions overflow");
    const Tag name = tag(b, dims.next, end, true, "array name", in);
    if (!name.small && name.type != kMiInt8) fail(dims.next, in, "the array name is not miINT8");
    std::uint64_t at = name.next;
    // Each element of a cell or struct takes at least an 8-byte tag.
    auto children = [&](std::uint64_t n, const char* what) {
      if (n > (end - at) / 8)
        fail(at, in, "the array declares " + std::to_string(n) + " " + what + "s, " + std::to_string(end - at) +
                         " bytes are left for them");
      for (std::uint64_t i = 0; i < n; ++i) {
        const Tag c = tag(b, at, end, true, what, in);
        if (c.type != kMiMatrix) fail(at, in, std::string("a ") + what + " is not an array (type " + std::to_string(c.type) + ")");
        matrix(b, c.data, c.data + c.bytes, depth + 1, in);
        at = c.next;
      }
    };
    if (cls >= MAT_C_DOUBLE && cls <= MAT_C_UINT64) {
      if (numel == 0 && at >= end) return;  // an empty array may omit its data element
      for (int part = 0; part < (complex ? 2 : 1); ++part) {
        const Tag d = tag(b, at, end, true, part ? "imaginary part" : "real part", in);
        std::uint64_t need = 0;
        if (numel > 0 && (mi_size(d.type) == 0 || __builtin_mul_overflow(numel, mi_size(d.type), &need) || d.bytes < need))
          fail(at, in, "the array declares " + std::to_string(numel) + " elements, its data holds " +
                           std::to_string(d.bytes) + " bytes of MAT type " + std::to_string(d.type));
        at = d.next;
      }
    } else if (cls == MAT_C_CHAR || cls == MAT_C_SPARSE) {
      // matio sizes these from their data tags; they only have to lie inside the array.
      for (int part = 0, parts = cls == MAT_C_SPARSE ? (complex ? 4 : 3) : 1; part < parts && at < end; ++part)
        at = tag(b, at, end, true, "array data", in).next;
    } else if (cls == MAT_C_CELL) {
      children(numel, "cell");
    } else if (cls == MAT_C_STRUCT || cls == MAT_C_OBJECT) {
      if (cls == MAT_C_OBJECT) at = tag(b, at, end, true, "class name", in).next;
      const Tag len = tag(b, at, end, true, "field name length", in);
      if (len.type != kMiInt32 || len.bytes != 4)
        fail(at, in, "the field name length is not one miINT32");
      const std::uint32_t name_len = u32(b + len.data);
      if (name_len == 0) fail(at, in, "field names of length 0");
      const Tag names = tag(b, len.next, end, true, "field names", in);
      at = names.next;
      std::uint64_t n = 0;
      if (__builtin_mul_overflow(numel, static_cast<std::uint64_t>(names.bytes / name_len), &n))
        fail(at, in, "the struct's fields overflow");
      children(n, "struct field");
    }
    // Function handles and opaque objects: matio reads them or refuses them itself.
  }

  std::vector<std::uint8_t> inflate(const std::uint8_t* src, std::uint64_t n, std::uint64_t at) const {
    const std::uint64_t cap = std::max<std::uint64_t>(n, 1) * kMaxInflation;
    std::vector<std::uint8_t> out(std::min<std::uint64_t>(cap, std::max<std::uint64_t>(4 * n, 4096)));
    z_stream z{};
    if (inflateInit(&z) != Z_OK) fail(at, "", "zlib cannot start");
    z.next_in = const_cast<Bytef*>(src);
    z.avail_in = static_cast<uInt>(std::min<std::uint64_t>(n, UINT32_MAX));
    int rc = Z_OK;
    while (rc == Z_OK) {
      if (z.total_out == out.size()) {
        if (out.size() >= cap) {
          inflateEnd(&z);
          fail(at, "", "the compressed variable inflates to more than " + std::to_string(kMaxInflation) +
                           " times its " + std::to_string(n) + " bytes");
        }
        out.resize(std::min<std::uint64_t>(cap, 2 * out.size()));
      }
      z.next_out = out.data() + z.total_out;
      z.avail_out = static_cast<uInt>(std::min<std::uint64_t>(out.size() - z.total_out, UINT32_MAX));
      rc = ::inflate(&z, Z_NO_FLUSH);
    }
    const std::uint64_t got = z.total_out;
    inflateEnd(&z);
    // A stream cut short still gives what it holds: matio reads as far as that, and so do we.
    if (rc != Z_STREAM_END && rc != Z_BUF_ERROR) fail(at, "", "the compressed variable is not a zlib stream");
    out.resize(got);
    return out;
  }

  const std::string& path_;
  bool swap_;
};

// Walks a MAT 5 file's elements (see Mat5Check) before matio opens it.
void check_mat5_layout(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw EegError(path + ": cannot open: " + std::strerror(errno));
  struct stat st {};
  if (::fstat(fd, &st) != 0 || st.st_size < 128) {
    ::close(fd);
    return;  // not MAT 5 (too short for its header): matio says what it is
  }
  const std::uint64_t size = static_cast<std::uint64_t>(st.st_size);
  void* m = ::mmap(nullptr, size, PROT_READ, MAP_PRIVATE, fd, 0);
  ::close(fd);
  if (m == MAP_FAILED) throw EegError(path + ": cannot map the file: " + std::strerror(errno));
  struct Unmap {
    void* m;
    std::uint64_t n;
    ~Unmap() { ::munmap(m, n); }
  } unmap{m, size};
  const auto* b = static_cast<const std::uint8_t*>(m);
  // Version 0x0100 and the endian indicator "IM" (as written) or "MI" (the other byte order).
  const bool im = b[126] == 'I' && b[127] == 'M', mi = b[126] == 'M' && b[127] == 'I';
  const std::uint16_t version = im ? static_cast<std::uint16_t>(b[124] | b[125] << 8)
                                   : static_cast<std::uint16_t>(b[125] | b[124] << 8);
  if (!(im || mi) || version != 0x0100) return;  // MAT 4 or HDF5 (-v7.3): matio's own readers
  Mat5Check(path, mi).file(b, size);
}

// ------------------------------------------------------------------ reading helpers

// Element count; SIZE_MAX when the product of the dims overflows (a corrupt header), which
// every later size check then refuses.
std::size_t numel(const matvar_t* v) {
  if (v == nullptr || v->rank <= 0 || v->dims == nullptr) return 0;
  std::size_t n = 1;
  for (int i = 0; i < v->rank; ++i)
    if (__builtin_mul_overflow(n, v->dims[i], &n)) return SIZE_MAX;
  return n;
}

std::string shape_of(const matvar_t* v) {
  if (v == nullptr || v->rank <= 0 || v->dims == nullptr) return "0x0";
  std::string s;
  for (int i = 0; i < v->rank; ++i) s += (i ? "x" : "") + std::to_string(v->dims[i]);
  return s;
}

const char* class_name_of(matio_classes c) {
  switch (c) {
    case MAT_C_EMPTY: return "empty";
    case MAT_C_CELL: return "cell";
    case MAT_C_STRUCT: return "struct";
    case MAT_C_OBJECT: return "object";
    case MAT_C_CHAR: return "char";
    case MAT_C_SPARSE: return "sparse";
    case MAT_C_DOUBLE: return "double";
    case MAT_C_SINGLE: return "single";
    case MAT_C_INT8: return "int8";
    case MAT_C_UINT8: return "uint8";
    case MAT_C_INT16: return "int16";
    case MAT_C_UINT16: return "uint16";
    case MAT_C_INT32: return "int32";
    case MAT_C_UINT32: return "uint32";
    case MAT_C_INT64: return "int64";
    case MAT_C_UINT64: return "uint64";
    case MAT_C_FUNCTION: return "function";
    case MAT_C_OPAQUE: return "opaque";
  }
  return "unknown";
}

bool is_vector_shape(const matvar_t* v) {
  return numel(v) == 0 || (v->rank == 2 && (v->dims[0] == 1 || v->dims[1] == 1));
}

// Checks that `v` is a real numeric array whose data are all there; false for an empty one.
// `where` names the variable for the error ("A01T.mat: data{4}.trial").
bool check_numeric(const matvar_t* v, const std::string& where) {
  if (v == nullptr) throw EegError(where + " is missing");
  const std::size_t n = numel(v);
  if (v->class_type == MAT_C_EMPTY || n == 0) return false;
  const std::size_t elem = Mat_SizeOfClass(v->class_type);
  const bool numeric = v->class_type >= MAT_C_DOUBLE && v->class_type <= MAT_C_UINT64;
  if (!numeric || elem == 0)
    throw EegError(where + " must be a numeric array, is " + class_name_of(v->class_type));
  if (v->isComplex) throw EegError(where + " must be real, is complex");
  // After Mat_VarRead the data are held in the class type; anything else is a broken file.
  std::size_t bytes = 0;
  if (v->data == nullptr || static_cast<std::size_t>(v->data_size) != elem ||
      __builtin_mul_overflow(n, elem, &bytes) || v->nbytes < bytes)
    throw EegError(where + " (" + shape_of(v) + " " + class_name_of(v->class_type) +
                   ") has no or too little data: truncated or corrupt file");
  return true;
}

// Calls f(const T* data) with the data of a checked numeric array in its own type.
template <typename F>
void with_typed_data(const matvar_t* v, F&& f) {
  switch (v->class_type) {
    case MAT_C_DOUBLE: f(static_cast<const double*>(v->data)); break;
    case MAT_C_SINGLE: f(static_cast<const float*>(v->data)); break;
    case MAT_C_INT8: f(static_cast<const mat_int8_t*>(v->data)); break;
    case MAT_C_UINT8: f(static_cast<const mat_uint8_t*>(v->data)); break;
    case MAT_C_INT16: f(static_cast<const mat_int16_t*>(v->data)); break;
    case MAT_C_UINT16: f(static_cast<const mat_uint16_t*>(v->data)); break;
    case MAT_C_INT32: f(static_cast<const mat_int32_t*>(v->data)); break;
    case MAT_C_UINT32: f(static_cast<const mat_uint32_t*>(v->data)); break;
    case MAT_C_INT64: f(static_cast<const mat_int64_t*>(v->data)); break;
    case MAT_C_UINT64: f(static_cast<const mat_uint64_t*>(v->data)); break;
    default: break;
  }
}

// The values of a real numeric array in MATLAB (column-major) order; {} for an empty one.
std::vector<double> numeric_values(const matvar_t* v, const std::string& where) {
  std::vector<double> out;
  if (!check_numeric(v, where)) return out;
  const std::size_t n = numel(v);
  out.reserve(n);
  with_typed_data(v, [&](const auto* p) {
    for (std::size_t i = 0; i < n; ++i) out.push_back(static_cast<double>(p[i]));
  });
  return out;
}

double scalar_value(const matvar_t* v, const std::string& where) {
  const std::vector<double> values = numeric_values(v, where);
  if (values.size() != 1)
    throw EegError(where + " must be a scalar, is " + shape_of(v));
  return values[0];
}

// An integer-valued vector (trial starts, labels): shape and integrality checked here, the
// range by the caller.
std::vector<std::int64_t> integer_vector(const matvar_t* v, const std::string& where) {
  if (v != nullptr && !is_vector_shape(v))
    throw EegError(where + " must be a vector, is " + shape_of(v));
  const std::vector<double> values = numeric_values(v, where);
  std::vector<std::int64_t> out;
  out.reserve(values.size());
  for (std::size_t i = 0; i < values.size(); ++i) {
    const double x = values[i];
    if (!std::isfinite(x) || x != std::floor(x) || std::fabs(x) > 9.0e15)
      throw EegError(where + "(" + std::to_string(i + 1) + ") = " + std::to_string(x) +
                     " is not an integer");
    out.push_back(static_cast<std::int64_t>(x));
  }
  return out;
}

// Symmetric physical range for the int16 writers: the smallest of 100, 200, 500, 1000, ...
// microvolts that holds every sample of the channel (the real files use +-100 uV and clip
// artefacts; we keep them).
double physical_range(const SampleMatrix& samples, Eigen::Index col) {
  const double peak = samples.rows() > 0 ? samples.col(col).cwiseAbs().maxCoeff() : 0.0;
  double range = 100;
  for (int k = 0; range < peak && k < 30; ++k) range *= (k % 3 == 1) ? 2.5 : 2.0;
  return range;
}

std::string file_stem(const std::string& path) {
  return std::filesystem::path(path).stem().string();
}

struct Run {
  const matvar_t* x = nullptr;         // (rows, 25) column-major, checked; owned by `data`
  std::int64_t rows = 0;
  double fs = 0;
  std::vector<std::int64_t> trial;     // 1-based
  std::vector<std::int64_t> y;         // 1..4, empty = unknown
  std::vector<std::int64_t> artifacts;  // 0/1, empty = none
};

Run read_run(matvar_t* cell, const std::string& path, std::size_t index) {
  const std::string where = path + ": data{" + std::to_string(index + 1) + "}";
  if (cell == nullptr) throw EegError(where + " is missing: truncated or corrupt file");
  if (cell->class_type != MAT_C_STRUCT)
    throw EegError(where + " must be a struct, is " + class_name_of(cell->class_type));
  if (numel(cell) != 1)
    throw EegError(where + " must be a 1x1 struct, is " + shape_of(cell));
  // matio's own look-ups dereference the struct's tables unchecked, and a corrupt file can
  // leave them NULL: check them first, then look the field up by index.
  const unsigned n_fields = Mat_VarGetNumberOfFields(cell);
  char* const* names = Mat_VarGetStructFieldnames(cell);
  if (n_fields > 0 && (names == nullptr || cell->data == nullptr ||
                       numel(cell) != 1 || cell->nbytes < n_fields * sizeof(matvar_t*)))
    throw EegError(where + " is a struct without readable fields: truncated or corrupt file");
  auto field = [&](const char* name) -> matvar_t* {
    for (unsigned i = 0; i < n_fields; ++i)
      if (names[i] != nullptr && std::strcmp(names[i], name) == 0)
        return Mat_VarGetStructFieldByIndex(cell, i, 0);
    return nullptr;
  };

  Run run;
  matvar_t* x = field("X");
  if (x == nullptr) throw EegError(where + ".X is missing");
  if (x->rank != 2 || x->dims == nullptr)
    throw EegError(where + ".X must be a samples x 25 matrix, is " + shape_of(x));
  if (x->dims[1] != static_cast<std::size_t>(kBnciColumns))
    throw EegError(where + ".X is " + shape_of(x) + ", expected samples x " +
                   std::to_string(kBnciColumns) + " (22 EEG + 3 EOG)");
  run.rows = static_cast<std::int64_t>(x->dims[0]);
  // Copied later, straight into the recording (a session's X is over 100 MB of doubles).
  if (check_numeric(x, where + ".X"))
    run.x = x;
  else if (run.rows != 0)
    throw EegError(where + ".X (" + shape_of(x) + ") holds no data: truncated or corrupt file");

  matvar_t* fs = field("fs");
  if (fs == nullptr) throw EegError(where + ".fs is missing");
  run.fs = scalar_value(fs, where + ".fs");
  if (!(run.fs > 0) || !std::isfinite(run.fs))
    throw EegError(where + ".fs = " + std::to_string(run.fs) + " is not a sampling rate");

  // trial / y / artifacts may be absent or empty: an EOG run.
  if (matvar_t* t = field("trial")) run.trial = integer_vector(t, where + ".trial");
  for (std::size_t k = 0; k < run.trial.size(); ++k)
    if (run.trial[k] < 1 || run.trial[k] > run.rows)
      throw EegError(where + ".trial(" + std::to_string(k + 1) + ") = " +
                     std::to_string(run.trial[k]) + " lies outside X (" +
                     std::to_string(run.rows) + " samples)");

  if (matvar_t* y = field("y")) run.y = integer_vector(y, where + ".y");
  if (!run.y.empty() && run.y.size() != run.trial.size())
    throw EegError(where + ".y has " + std::to_string(run.y.size()) + " labels for " +
                   std::to_string(run.trial.size()) + " trials");
  for (std::size_t k = 0; k < run.y.size(); ++k)
    if (run.y[k] < 1 || run.y[k] > bci2a::kNumClasses)
      throw EegError(where + ".y(" + std::to_string(k + 1) + ") = " + std::to_string(run.y[k]) +
                     " is not a class label 1..4");

  if (matvar_t* a = field("artifacts")) run.artifacts = integer_vector(a, where + ".artifacts");
  if (!run.artifacts.empty() && run.artifacts.size() != run.trial.size())
    throw EegError(where + ".artifacts has " + std::to_string(run.artifacts.size()) +
                   " entries for " + std::to_string(run.trial.size()) + " trials");
  return run;
}

MatPtr open_for_reading(const std::string& path) {
  install_matio_logger();
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec))
    throw EegError(path + ": no such file");
  check_mat5_layout(path);
  MatPtr mat(Mat_Open(path.c_str(), MAT_ACC_RDONLY));
  if (!mat) throw EegError(path + ": not a readable MAT file" + matio_detail());
  return mat;
}

// Reads one variable, telling a missing variable from one that is there but unreadable.
VarPtr read_variable(mat_t* mat, const std::string& path, const char* name) {
  VarPtr info(Mat_VarReadInfo(mat, name));
  if (!info) throw EegError(path + ": no variable `" + name + "`" + matio_detail());
  info.reset();
  VarPtr var(Mat_VarRead(mat, name));
  if (!var)
    throw EegError(path + ": variable `" + name + "` cannot be read: truncated or corrupt file" +
                   matio_detail());
  return var;
}

// ------------------------------------------------------------------ writing helpers

// Makes a numeric (rows, cols) double array; empty vectors give the 0x0 [] of MATLAB.
matvar_t* make_double(const std::vector<double>& values, std::size_t rows, std::size_t cols) {
  std::size_t dims[2] = {rows, cols};
  if (values.empty()) dims[0] = dims[1] = 0;
  return Mat_VarCreate(nullptr, MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims,
                       values.empty() ? nullptr : const_cast<double*>(values.data()), 0);
}

matvar_t* make_char(const std::string& text) {
  std::size_t dims[2] = {1, text.size()};
  return Mat_VarCreate(nullptr, MAT_C_CHAR, MAT_T_UINT8, 2, dims,
                       text.empty() ? nullptr : const_cast<char*>(text.data()), 0);
}

void set_field(matvar_t* s, const char* name, matvar_t* value, const std::string& path) {
  if (value == nullptr) throw EegError(path + ": out of memory creating field " + name);
  Mat_VarSetStructFieldByName(s, name, 0, value);
}

void write_one_variable(const std::string& path, matvar_t* var) {
  // A fixed header (the default one carries the date) so that equal inputs give equal files.
  MatPtr mat(Mat_CreateVer(path.c_str(), "MATLAB 5.0 MAT-file, written by bla_drone",
                           MAT_FT_MAT5));
  if (!mat) throw EegError(path + ": cannot create the file" + matio_detail());
  // Uncompressed: EEG noise hardly compresses and zlib would triple the write time.
  const int err = Mat_VarWrite(mat.get(), var, MAT_COMPRESSION_NONE);
  const int close_err = Mat_Close(mat.release());
  if (err != 0 || close_err != 0) {
    std::remove(path.c_str());
    throw EegError(path + ": writing variable `" + (var->name ? var->name : "?") + "` failed" +
                   matio_detail());
  }
}

}  // namespace

// ---------------------------------------------------------------------------- read

Recording read_bnci_mat(const std::string& path) {
  MatPtr mat = open_for_reading(path);
  VarPtr data = read_variable(mat.get(), path, "data");
  if (data->class_type != MAT_C_CELL)
    throw EegError(path + ": variable `data` must be a cell of runs, is " +
                   class_name_of(data->class_type) + " " + shape_of(data.get()));
  if (!is_vector_shape(data.get()) || numel(data.get()) == 0)
    throw EegError(path + ": variable `data` must be a 1 x R cell of runs, is " +
                   shape_of(data.get()));

  const std::size_t n_runs = numel(data.get());
  // Mat_VarGetCell reads the cell table unchecked.
  if (data->data == nullptr || n_runs > (SIZE_MAX / sizeof(matvar_t*)) ||
      data->nbytes < n_runs * sizeof(matvar_t*))
    throw EegError(path + ": variable `data` has no readable cells: truncated or corrupt file");
  std::vector<Run> runs;
  runs.reserve(n_runs);
  for (std::size_t r = 0; r < n_runs; ++r)
    runs.push_back(read_run(Mat_VarGetCell(data.get(), static_cast<int>(r)), path, r));
  mat.reset();  // `data` (the X arrays) stays until the samples are copied

  Recording rec;
  rec.source = path;
  const std::string stem = file_stem(path);
  rec.recording_id = stem;
  // "A01T" -> subject "A01"; other names are kept whole.
  rec.patient_id = (stem.size() == 4 && (stem[3] == 'T' || stem[3] == 'E')) ? stem.substr(0, 3) : stem;
  rec.sample_rate = runs.front().fs;
  for (std::size_t r = 1; r < runs.size(); ++r)
    if (std::fabs(runs[r].fs - rec.sample_rate) > 1e-9 * rec.sample_rate)
      throw EegError(path + ": data{" + std::to_string(r + 1) + "}.fs = " +
                     std::to_string(runs[r].fs) + " differs from data{1}.fs = " +
                     std::to_string(rec.sample_rate));

  for (const char* label : bci2a::kEegChannels) rec.channels.push_back({label, ChannelKind::Eeg});
  for (const char* label : bci2a::kEogChannels) rec.channels.push_back({label, ChannelKind::Eog});

  std::int64_t total = 0;
  for (const Run& run : runs) total += run.rows;
  rec.samples.resize(total, kBnciColumns);  // (all runs' samples, 25)

  const std::int64_t cue_offset = std::llround(bci2a::kCueOnset * rec.sample_rate);
  const std::int64_t cue_duration = std::llround(bci2a::kCueDuration * rec.sample_rate);
  std::int64_t offset = 0;
  for (const Run& run : runs) {
    if (run.x != nullptr)
      with_typed_data(run.x, [&](const auto* p) {
        for (int c = 0; c < kBnciColumns; ++c)
          for (std::int64_t i = 0; i < run.rows; ++i)
            rec.samples(offset + i, c) = static_cast<float>(p[c * run.rows + i]);
      });

    rec.events.push_back({code::kNewRun, offset, 0, ""});
    for (std::size_t k = 0; k < run.trial.size(); ++k) {
      const std::int64_t start = offset + run.trial[k] - 1;
      rec.events.push_back({code::kTrialStart, start, 0, ""});
      if (!run.artifacts.empty() && run.artifacts[k] != 0)
        rec.events.push_back({code::kRejectedTrial, start, 0, ""});
      const std::uint16_t cue =
          run.y.empty() ? code::kCueUnknown
                        : bci2a::cue_of_class(static_cast<int>(run.y[k]) - 1);
      // A trial cut short by the end of its run (no real file has one) keeps its label: its
      // cue goes to the trial start, where extract_trials still finds it, rather than into
      // the next run or past the end of the recording. Its window cannot be cut anyway.
      const std::int64_t cue_at =
          run.trial[k] - 1 + cue_offset < run.rows ? start + cue_offset : start;
      rec.events.push_back({cue, cue_at, cue_duration, ""});
    }
    offset += run.rows;
  }
  data.reset();
  std::stable_sort(rec.events.begin(), rec.events.end(),
                   [](const Event& a, const Event& b) { return a.sample < b.sample; });

  for (int c = 0; c < kBnciColumns; ++c) {
    const double range = physical_range(rec.samples, c);
    rec.channels[c].physical_min = -range;
    rec.channels[c].physical_max = range;
  }
  rec.validate();
  return rec;
}

// ---------------------------------------------------------------------------- write

void write_bnci_mat(const Recording& rec, const std::string& path,
                    const std::vector<int>& true_labels, const std::string& gender, int age) {
  install_matio_logger();
  rec.validate();
  if (rec.n_channels() != kBnciColumns)
    throw EegError(path + ": the BNCI layout holds 25 channels (22 EEG + 3 EOG), " +
                   (rec.source.empty() ? std::string("the recording") : rec.source) + " has " +
                   std::to_string(rec.n_channels()));

  TrialOptions options;
  options.include_rejected = true;
  options.true_labels = true_labels;
  std::vector<Trial> trials;
  try {
    trials = extract_trials(rec, options);
  } catch (const EegError& e) {
    throw EegError(path + ": " + e.what());
  }
  // y is written only when every trial has a label; otherwise all runs get y = [] and the
  // reader makes 783 cues again.
  const bool labelled = std::all_of(trials.begin(), trials.end(),
                                    [](const Trial& t) { return t.label >= 0; });

  // Run boundaries: each 32766 starts a run; samples before the first one join the first run.
  std::vector<std::int64_t> bounds = {0};
  for (const Event& e : rec.events)
    if (e.code == code::kNewRun && e.sample > 0 && e.sample < rec.n_samples())
      bounds.push_back(e.sample);
  std::sort(bounds.begin(), bounds.end());
  bounds.erase(std::unique(bounds.begin(), bounds.end()), bounds.end());
  bounds.push_back(rec.n_samples());
  const std::size_t n_runs = bounds.size() - 1;

  // matio copies what it is given, so these buffers only live for the duration of one create.
  std::size_t cell_dims[2] = {1, n_runs};
  VarPtr cell(Mat_VarCreate("data", MAT_C_CELL, MAT_T_CELL, 2, cell_dims, nullptr, 0));
  if (!cell) throw EegError(path + ": out of memory creating `data`");
  const char* fields[] = {"X", "trial", "y", "fs", "classes", "artifacts", "gender", "age"};

  for (std::size_t r = 0; r < n_runs; ++r) {
    const std::int64_t begin = bounds[r], end = bounds[r + 1], rows = end - begin;
    std::size_t one[2] = {1, 1};
    matvar_t* run = Mat_VarCreateStruct(nullptr, 2, one, fields, 8);
    if (run == nullptr) throw EegError(path + ": out of memory creating data{" + std::to_string(r + 1) + "}");
    Mat_VarSetCell(cell.get(), static_cast<int>(r), run);  // the cell owns it from here

    std::vector<double> x(static_cast<std::size_t>(rows) * kBnciColumns);  // (rows, 25) column-major
    for (int c = 0; c < kBnciColumns; ++c)
      for (std::int64_t i = 0; i < rows; ++i) x[c * rows + i] = rec.samples(begin + i, c);
    std::vector<double> starts, labels, artifacts;
    for (const Trial& t : trials) {
      if (t.start_sample < begin || t.start_sample >= end) continue;
      starts.push_back(static_cast<double>(t.start_sample - begin + 1));
      labels.push_back(t.label + 1.0);
      artifacts.push_back(t.rejected ? 1.0 : 0.0);
    }
    if (!labelled) labels.clear();

    std::size_t x_dims[2] = {static_cast<std::size_t>(rows), kBnciColumns};
    set_field(run, "X",
              Mat_VarCreate(nullptr, MAT_C_DOUBLE, MAT_T_DOUBLE, 2, x_dims,
                            x.empty() ? nullptr : x.data(), 0),
              path);
    set_field(run, "trial", make_double(starts, starts.size(), 1), path);
    set_field(run, "y", make_double(labels, labels.size(), 1), path);
    set_field(run, "fs", make_double({rec.sample_rate}, 1, 1), path);
    std::size_t class_dims[2] = {1, bci2a::kNumClasses};
    matvar_t* classes = Mat_VarCreate(nullptr, MAT_C_CELL, MAT_T_CELL, 2, class_dims, nullptr, 0);
    set_field(run, "classes", classes, path);
    for (int k = 0; k < bci2a::kNumClasses; ++k)
      Mat_VarSetCell(classes, k, make_char(kBnciClassNames[k]));
    set_field(run, "artifacts", make_double(artifacts, artifacts.size(), 1), path);
    set_field(run, "gender", make_char(gender), path);
    set_field(run, "age", make_double({static_cast<double>(age)}, 1, 1), path);
  }
  write_one_variable(path, cell.get());
}

// ---------------------------------------------------------------------------- true labels

std::vector<int> read_true_labels(const std::string& path) {
  MatPtr mat = open_for_reading(path);
  VarPtr var = read_variable(mat.get(), path, "classlabel");
  const std::string where = path + ": classlabel";
  const std::vector<std::int64_t> values = integer_vector(var.get(), where);
  if (values.empty()) throw EegError(where + " is empty");
  std::vector<int> labels;
  labels.reserve(values.size());
  for (std::size_t i = 0; i < values.size(); ++i) {
    if (values[i] < 1 || values[i] > bci2a::kNumClasses)
      throw EegError(where + "(" + std::to_string(i + 1) + ") = " + std::to_string(values[i]) +
                     " is not a class label 1..4");
    labels.push_back(static_cast<int>(values[i]));
  }
  return labels;
}

void write_true_labels(const std::vector<int>& labels, const std::string& path) {
  install_matio_logger();
  // uint8 column, as the files published with the competition results.
  std::vector<mat_uint8_t> values;
  values.reserve(labels.size());
  for (std::size_t i = 0; i < labels.size(); ++i) {
    if (labels[i] < 1 || labels[i] > bci2a::kNumClasses)
      throw EegError(path + ": label " + std::to_string(i + 1) + " = " +
                     std::to_string(labels[i]) + " is not a class label 1..4");
    values.push_back(static_cast<mat_uint8_t>(labels[i]));
  }
  std::size_t dims[2] = {values.size(), 1};  // (n_trials, 1)
  if (values.empty()) dims[0] = dims[1] = 0;
  VarPtr var(Mat_VarCreate("classlabel", MAT_C_UINT8, MAT_T_UINT8, 2, dims,
                           values.empty() ? nullptr : values.data(), 0));
  if (!var) throw EegError(path + ": out of memory creating `classlabel`");
  write_one_variable(path, var.get());
}

}  // namespace bla::eeg
