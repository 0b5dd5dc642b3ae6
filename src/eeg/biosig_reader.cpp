// Reading GDF / EDF(+) / BDF(+) (and whatever else libbiosig knows) into a Recording.
//
// libbiosig does the decoding, but it is lenient: on a truncated file it may read short
// without an error, and on garbage it may guess some obscure format. It also trusts the
// sizes a GDF header declares: an event count of 16 million (three bytes of the event
// table) makes it allocate 200 MB for a file of 250 kB, and a header-3 tag whose length runs
// past the header makes it read past its buffer (a crash). So for the formats we promise
// (GDF, EDF, BDF) the file's magic, its size, GDF's header 3 and its event table, EDF's clock
// fields and the ends of its annotations are checked here, before biosig is trusted with it.

#include <biosig.h>

#include <sys/stat.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "bla_drone/common/strings.h"
#include "bla_drone/eeg/io.h"

namespace bla::eeg {
namespace {

// Matlab datenum of 1970-01-01: GDF / biosig time stamps count days since year 0 in 32.32
// fixed point.
constexpr std::int64_t kUnixEpochDatenum = 719529;

// Owns a biosig header: closes the file and frees every buffer on any exit path.
class HdrGuard {
 public:
  explicit HdrGuard(HDRTYPE* h) : h_(h) {}
  ~HdrGuard() {
    if (h_) {
      sclose(h_);
      destructHDR(h_);
    }
  }
  HdrGuard(const HdrGuard&) = delete;
  HdrGuard& operator=(const HdrGuard&) = delete;
  HDRTYPE* get() const { return h_; }

 private:
  HDRTYPE* h_;
};

std::string extension(const std::string& path) {
  const auto slash = path.find_last_of('/');
  const auto dot = path.find_last_of('.');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  return bla::common::lower_ascii(path.substr(dot + 1));
}

std::string trim(const std::string& s) {
  std::size_t b = 0, e = s.size();
  while (b < e && (std::isspace(static_cast<unsigned char>(s[b])) || s[b] == '\0')) ++b;
  while (e > b && (std::isspace(static_cast<unsigned char>(s[e - 1])) || s[e - 1] == '\0')) --e;
  return s.substr(b, e - b);
}

std::uint64_t le_uint(const std::vector<std::uint8_t>& b, std::size_t at, int n) {
  std::uint64_t v = 0;
  for (int i = n - 1; i >= 0; --i) v = (v << 8) | b[at + i];
  return v;
}

enum class Magic { Gdf, Edf, Bdf, Other };

Magic magic_of(const std::vector<std::uint8_t>& head) {
  if (head.size() >= 4 && std::memcmp(head.data(), "GDF ", 4) == 0) return Magic::Gdf;
  if (head.size() >= 8 && std::memcmp(head.data(), "0       ", 8) == 0) return Magic::Edf;
  if (head.size() >= 8 && head[0] == 0xFF && std::memcmp(head.data() + 1, "BIOSEMI", 7) == 0)
    return Magic::Bdf;
  return Magic::Other;
}

std::string printable(const std::vector<std::uint8_t>& b, std::size_t n) {
  std::string s;
  for (std::size_t i = 0; i < std::min(n, b.size()); ++i) {
    const unsigned char c = b[i];
    if (c >= 32 && c < 127) {
      s.push_back(static_cast<char>(c));
    } else {
      char hex[8];
      std::snprintf(hex, sizeof hex, "\\x%02x", c);
      s += hex;
    }
  }
  return s;
}

bool is_annotation_label(const std::string& label) {
  const std::string l = bla::common::lower_ascii(trim(label));
  return l == "edf annotations" || l == "bdf annotations";
}

// An ASCII integer field of an EDF/BDF header; throws naming the field and its offset.
std::int64_t edf_int(const std::vector<std::uint8_t>& h, std::size_t at, std::size_t width,
                     const std::string& path, const char* field) {
  if (at + width > h.size())
    throw EegError(path + ": header ends at byte " + std::to_string(h.size()) + " before field '" +
                   field + "' at byte " + std::to_string(at));
  const std::string s = trim(std::string(h.begin() + at, h.begin() + at + width));
  char* end = nullptr;
  errno = 0;
  const long long v = std::strtoll(s.c_str(), &end, 10);
  if (s.empty() || errno != 0 || *end != '\0')
    throw EegError(path + ": malformed header field '" + field + "' at byte " + std::to_string(at) +
                   ": '" + s + "'");
  return v;
}

// Bits one sample of a GDF data type occupies (0 = unknown type).
std::uint64_t gdf_type_bits(std::uint32_t t) {
  switch (t) {
    case 0: case 1: case 2: return 8;
    case 3: case 4: return 16;
    case 5: case 6: case 16: return 32;
    case 7: case 8: case 17: return 64;
    case 18: return 128;
    default: break;
  }
  if (t > 511 && t < 511 + 64) return t - 511;  // unsigned integers of t-511 bits
  if (t > 255 && t < 255 + 64) return t - 255;  // signed integers of t-255 bits
  return 0;
}

struct Layout {
  std::uint64_t header_bytes = 0;
  std::int64_t n_records = 0;
  std::uint64_t record_bytes = 0;
  bool gdf2 = false;  // GDF 2.x (event table: 3-byte count, then the rate)
  // EDF+/BDF+ annotation signals: (offset in a data record, bytes per record).
  std::vector<std::pair<std::uint64_t, std::uint64_t>> annotations;
};

// An EDF/BDF start date (dd.mm.yy) or time (hh.mm.ss): libbiosig parses these into a time
// without checking and leaves the parts it cannot read uninitialised.
void check_edf_clock_field(const std::vector<std::uint8_t>& h, std::size_t at, const std::string& path,
                           const char* field, const char* form) {
  bool ok = true;
  for (std::size_t i = 0; i < 8; ++i)
    ok = ok && (i == 2 || i == 5 ? h[at + i] == '.' : std::isdigit(h[at + i]) != 0);
  if (!ok)
    throw EegError(path + ": malformed header field '" + field + "' at byte " + std::to_string(at) + ": '" +
                   printable(std::vector<std::uint8_t>(h.begin() + static_cast<std::ptrdiff_t>(at),
                                                       h.begin() + static_cast<std::ptrdiff_t>(at + 8)),
                             8) +
                   "' (" + form + ")");
}

// GDF 2's header 3: tag (1 byte), length (3 bytes), value, ..., tag 0 or the end of the
// header. Every value must lie inside the header.
void check_gdf_header3(const std::string& path, const std::vector<std::uint8_t>& h3, std::uint64_t begin) {
  std::size_t at = 0;
  while (at < h3.size() && h3[at] != 0) {
    const unsigned tag = h3[at];
    if (h3.size() - at < 4)
      throw EegError(path + ": malformed header 3: tag " + std::to_string(tag) + " at byte " +
                     std::to_string(begin + at) + " has no room for its length before the header ends at byte " +
                     std::to_string(begin + h3.size()));
    const std::uint64_t len = le_uint(h3, at + 1, 3);
    if (len > h3.size() - at - 4)
      throw EegError(path + ": malformed header 3: tag " + std::to_string(tag) + " at byte " +
                     std::to_string(begin + at) + " declares " + std::to_string(len) +
                     " bytes, past the end of the header at byte " + std::to_string(begin + h3.size()));
    at += 4 + static_cast<std::size_t>(len);
  }
}

// Header length, record count and record size as the GDF/EDF/BDF header states them; every
// size is checked against the file's before anything of that size is allocated.
Layout parse_layout(const std::string& path, Magic magic, std::uint64_t file_size) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw EegError("cannot open " + path + ": " + std::strerror(errno));
  std::vector<std::uint8_t> h(256);
  in.read(reinterpret_cast<char*>(h.data()), 256);
  if (in.gcount() < 256)
    throw EegError(path + ": truncated header: file ends at byte " + std::to_string(in.gcount()) +
                   ", the fixed header needs 256 bytes");
  Layout L;
  std::uint64_t ns = 0;
  if (magic == Magic::Gdf) {
    const std::string version(h.begin() + 4, h.begin() + 8);
    const double v = std::strtod(version.c_str(), nullptr);
    if (!(v > 0))
      throw EegError(path + ": malformed GDF version '" + printable(h, 8) + "' at byte 0");
    if (v < 1.9) {
      L.header_bytes = le_uint(h, 184, 8);
      ns = le_uint(h, 252, 4);
    } else {
      L.header_bytes = le_uint(h, 184, 2) * 256;
      ns = le_uint(h, 252, 2);
    }
    L.n_records = static_cast<std::int64_t>(le_uint(h, 236, 8));
    if (ns == 0) throw EegError(path + ": header declares zero channels (NS at byte 252)");
    L.gdf2 = v >= 1.9;
    if (ns > 65535 || L.header_bytes < 256 * (ns + 1))
      throw EegError(path + ": malformed header: header length " + std::to_string(L.header_bytes) +
                     " bytes (byte 184) is too small for " + std::to_string(ns) + " channels");
    if (L.header_bytes > file_size)
      throw EegError(path + ": truncated header: file ends at byte " + std::to_string(file_size) +
                     ", the header promises " + std::to_string(L.header_bytes) + " bytes");
    // Samples per record and data type sit at the same place in GDF 1 and 2: after 216
    // bytes of per-channel fields.
    std::vector<std::uint8_t> var(ns * 256);
    in.read(reinterpret_cast<char*>(var.data()), static_cast<std::streamsize>(var.size()));
    if (static_cast<std::uint64_t>(in.gcount()) < var.size())
      throw EegError(path + ": truncated header: file ends at byte " +
                     std::to_string(256 + in.gcount()) + ", the header promises " +
                     std::to_string(L.header_bytes) + " bytes");
    std::uint64_t bits = 0;
    for (std::uint64_t k = 0; k < ns; ++k) {
      const std::uint64_t spr = le_uint(var, 216 * ns + 4 * k, 4);
      const std::uint32_t typ = static_cast<std::uint32_t>(le_uint(var, 220 * ns + 4 * k, 4));
      const std::uint64_t tb = gdf_type_bits(typ);
      if (tb == 0)
        throw EegError(path + ": malformed header: channel " + std::to_string(k + 1) +
                       " has unknown data type " + std::to_string(typ) + " (byte " +
                       std::to_string(256 + 220 * ns + 4 * k) + ")");
      bits += spr * tb;
    }
    L.record_bytes = (bits + 7) / 8;
    if (L.header_bytes > 256 * (ns + 1)) {
      const std::uint64_t begin = 256 * (ns + 1);
      std::vector<std::uint8_t> h3(L.header_bytes - begin);
      in.read(reinterpret_cast<char*>(h3.data()), static_cast<std::streamsize>(h3.size()));
      if (static_cast<std::uint64_t>(in.gcount()) < h3.size())
        throw EegError(path + ": truncated header: file ends at byte " + std::to_string(begin + in.gcount()) +
                       ", the header promises " + std::to_string(L.header_bytes) + " bytes");
      if (L.gdf2) check_gdf_header3(path, h3, begin);
    }
  } else {
    const std::int64_t hb = edf_int(h, 184, 8, path, "number of header bytes");
    L.n_records = edf_int(h, 236, 8, path, "number of data records");
    const std::int64_t n = edf_int(h, 252, 4, path, "number of signals");
    if (n <= 0) throw EegError(path + ": header declares " + std::to_string(n) + " signals (byte 252)");
    ns = static_cast<std::uint64_t>(n);
    if (hb != static_cast<std::int64_t>(256 * (ns + 1)))
      throw EegError(path + ": malformed header: " + std::to_string(hb) +
                     " header bytes (byte 184) but " + std::to_string(ns) + " signals need " +
                     std::to_string(256 * (ns + 1)));
    L.header_bytes = static_cast<std::uint64_t>(hb);
    if (L.header_bytes > file_size)
      throw EegError(path + ": truncated header: file ends at byte " + std::to_string(file_size) +
                     ", the header promises " + std::to_string(L.header_bytes) + " bytes");
    std::vector<std::uint8_t> all(L.header_bytes);
    std::copy(h.begin(), h.end(), all.begin());
    in.read(reinterpret_cast<char*>(all.data() + 256), static_cast<std::streamsize>(all.size() - 256));
    if (static_cast<std::uint64_t>(in.gcount()) < all.size() - 256)
      throw EegError(path + ": truncated header: file ends at byte " +
                     std::to_string(256 + in.gcount()) + ", the header promises " +
                     std::to_string(L.header_bytes) + " bytes");
    check_edf_clock_field(h, 168, path, "start date", "dd.mm.yy");
    check_edf_clock_field(h, 176, path, "start time", "hh.mm.ss");
    const std::uint64_t bytes_per_sample = magic == Magic::Bdf ? 3 : 2;
    for (std::uint64_t k = 0; k < ns; ++k) {
      const std::int64_t spr =
          edf_int(all, 256 + 216 * ns + 8 * k, 8, path, "number of samples in a data record");
      if (spr < 0) throw EegError(path + ": negative samples per record for signal " + std::to_string(k + 1));
      const std::uint64_t bytes = static_cast<std::uint64_t>(spr) * bytes_per_sample;
      const std::string label(all.begin() + static_cast<std::ptrdiff_t>(256 + 16 * k),
                              all.begin() + static_cast<std::ptrdiff_t>(256 + 16 * k + 16));
      if (is_annotation_label(label) && bytes > 0) L.annotations.push_back({L.record_bytes, bytes});
      L.record_bytes += bytes;
    }
  }
  return L;
}

// The GDF event table after the data: mode (1 byte, bit flags: 1 positions and types, 2 with
// channels and durations, 4 with time stamps; libbiosig writes 7), then in GDF 2 the event
// count (3 bytes) and the rate (float32), in GDF 1 the rate (3 bytes) and the count (4 bytes);
// then per event 6 bytes, 6 more with channels and durations, 8 more with time stamps.
// biosig allocates the declared count before reading, so the table must fit the file.
void check_gdf_event_table(const std::string& path, const Layout& L, std::uint64_t table_at,
                           std::uint64_t file_size) {
  if (table_at >= file_size) return;  // no event table
  const std::uint64_t left = file_size - table_at;
  if (left < 8)
    throw EegError(path + ": truncated event table at byte " + std::to_string(table_at) + ": " +
                   std::to_string(left) + " bytes left, its header needs 8");
  std::ifstream in(path, std::ios::binary);
  in.seekg(static_cast<std::streamoff>(table_at));
  std::vector<std::uint8_t> h(8);
  in.read(reinterpret_cast<char*>(h.data()), 8);
  if (in.gcount() < 8) throw EegError(path + ": cannot read the event table at byte " + std::to_string(table_at));
  const unsigned mode = h[0];
  if (mode != 1 && mode != 3 && mode != 5 && mode != 7)
    throw EegError(path + ": malformed event table: mode " + std::to_string(mode) + " at byte " +
                   std::to_string(table_at) + " (GDF knows 1, 3, 5 and 7)");
  const std::uint64_t n = L.gdf2 ? le_uint(h, 1, 3) : le_uint(h, 4, 4);
  const std::uint64_t need = 8 + n * (6 + (mode & 2 ? 6 : 0) + (mode & 4 ? 8 : 0));
  if (need > left)
    throw EegError(path + ": truncated event table at byte " + std::to_string(table_at) + ": " +
                   std::to_string(n) + " events need " + std::to_string(need) + " bytes, the file has " +
                   std::to_string(left) + " left");
}

// EDF+/BDF+ annotations are text (TALs) that each data record pads with 0 bytes. libbiosig
// joins every record's annotation bytes and walks them with strlen and strtok, so if the last
// byte is not 0 it reads past its buffer. Each record's annotation bytes must end with a 0.
void check_edf_annotations(const std::string& path, const Layout& L) {
  if (L.annotations.empty() || L.n_records <= 0) return;
  std::ifstream in(path, std::ios::binary);
  for (std::int64_t r = 0; r < L.n_records; ++r)
    for (const auto& [offset, bytes] : L.annotations) {
      const std::uint64_t at = L.header_bytes + static_cast<std::uint64_t>(r) * L.record_bytes + offset + bytes - 1;
      in.seekg(static_cast<std::streamoff>(at));
      char c = 1;
      if (!in.get(c)) throw EegError(path + ": cannot read the annotations at byte " + std::to_string(at));
      if (c != 0)
        throw EegError(path + ": malformed annotations: data record " + std::to_string(r + 1) +
                       " does not end its annotation text with a 0 byte (byte " + std::to_string(at) + ")");
    }
}

// Microvolts per unit of a voltage PhysDimCode, an exact power of ten (PhysDimScale's
// product with 1e6 carries rounding noise).
double microvolt_factor(std::uint16_t code) {
  const double scale = PhysDimScale(code);
  if (!(scale > 0)) return 1.0;
  return std::pow(10.0, std::round(std::log10(scale) + 6.0));
}

bool is_voltage(std::uint16_t code) { return (code & 0xFFE0) == 4256; }

bool all_digits(const std::string& s) {
  return !s.empty() && s.size() <= 5 &&
         std::all_of(s.begin(), s.end(), [](char c) { return std::isdigit(static_cast<unsigned char>(c)); });
}

std::int64_t unix_from_gdf_time(gdf_time t) {
  if (t == 0) return 0;  // unknown
  const std::int64_t days = static_cast<std::int64_t>(t >> 32) - kUnixEpochDatenum;
  const double frac = static_cast<double>(t & 0xFFFFFFFFu) / 4294967296.0;
  return days * 86400 + std::llround(frac * 86400.0);
}

std::string biosig_message(HDRTYPE* hdr) {
  if (hdr && hdr->AS.B4C_ERRMSG && *hdr->AS.B4C_ERRMSG) return trim(hdr->AS.B4C_ERRMSG);
  return "libbiosig error " + std::to_string(hdr ? static_cast<int>(hdr->AS.B4C_ERRNUM) : -1);
}

// EDF+ recording field: "Startdate dd-MMM-yyyy admincode technician equipment"; our
// recording id is the admin code ('X' = none). Other files keep the field as it is.
std::string recording_id_from(const std::string& field) {
  const std::string f = trim(field);
  if (f.rfind("Startdate", 0) != 0) return f;
  std::vector<std::string> parts;
  std::size_t i = 0;
  while (i < f.size()) {
    while (i < f.size() && f[i] == ' ') ++i;
    std::size_t j = i;
    while (j < f.size() && f[j] != ' ') ++j;
    if (j > i) parts.push_back(f.substr(i, j - i));
    i = j;
  }
  if (parts.size() < 3 || parts[2] == "X") return "";
  return parts[2];
}

}  // namespace

Recording read_biosig(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0)
    throw EegError("cannot open " + path + ": " + std::strerror(errno));
  if (!S_ISREG(st.st_mode)) throw EegError("cannot open " + path + ": not a regular file");
  const std::uint64_t file_size = static_cast<std::uint64_t>(st.st_size);

  std::vector<std::uint8_t> head(8, 0);
  {
    std::ifstream in(path, std::ios::binary);
    if (!in) throw EegError("cannot open " + path + ": " + std::strerror(errno));
    in.read(reinterpret_cast<char*>(head.data()), 8);
    head.resize(static_cast<std::size_t>(in.gcount()));
  }
  const std::string ext = extension(path);
  const Magic magic = magic_of(head);
  const char* expected = ext == "gdf" ? "GDF" : ext == "edf" ? "EDF" : ext == "bdf" ? "BDF" : nullptr;
  if (expected) {
    const bool ok = (ext == "gdf" && magic == Magic::Gdf) ||
                    // EDF and BDF are often mislabelled; accept either body under either name.
                    ((ext == "edf" || ext == "bdf") && (magic == Magic::Edf || magic == Magic::Bdf));
    if (!ok)
      throw EegError(path + ": not a " + std::string(expected) + " file (starts with '" +
                     printable(head, 8) + "', " + std::to_string(file_size) + " bytes)");
  }
  if (file_size == 0) throw EegError(path + ": empty file");

  if (magic != Magic::Other) {
    const Layout L = parse_layout(path, magic, file_size);
    if (L.n_records < 0 && magic != Magic::Gdf)
      throw EegError(path + ": header declares " + std::to_string(L.n_records) + " data records");
    if (L.n_records >= 0) {
      // Records x record size can pass 2^64 in a corrupt header: that is no file either.
      std::uint64_t data_bytes = 0, want = 0;
      const bool overflow =
          __builtin_mul_overflow(static_cast<std::uint64_t>(L.n_records), L.record_bytes, &data_bytes) ||
          __builtin_add_overflow(L.header_bytes, data_bytes, &want);
      if (overflow || file_size < want)
        throw EegError(path + ": truncated: data ends at byte offset " + std::to_string(file_size) +
                       " but the header promises " + (overflow ? std::string("more than 2^64") : std::to_string(want)) +
                       " bytes (" + std::to_string(L.header_bytes) + "-byte header + " +
                       std::to_string(L.n_records) + " records x " + std::to_string(L.record_bytes) +
                       " bytes)");
      if (magic == Magic::Gdf)
        check_gdf_event_table(path, L, want, file_size);
      else
        check_edf_annotations(path, L);
    }
  }

  HdrGuard guard(sopen(path.c_str(), "r", nullptr));
  HDRTYPE* hdr = guard.get();
  if (hdr == nullptr) throw EegError(path + ": libbiosig could not open the file");
  if (biosig_check_error(hdr))
    throw EegError(path + ": not a readable EEG file (libbiosig: " + biosig_message(hdr) + ")");
  if (hdr->TYPE == unknown || hdr->TYPE == noFile)
    throw EegError(path + ": not a readable EEG file (libbiosig does not know its format)");
  if (hdr->NS == 0) throw EegError(path + ": the file has zero channels");
  if (hdr->NRec < 0) throw EegError(path + ": unknown number of data records");
  if (!(hdr->SampleRate > 0) || hdr->SPR == 0)
    throw EegError(path + ": no valid sample rate in the header (" + std::to_string(hdr->SampleRate) + " Hz)");

  // Data channels: those biosig reports as on, minus EDF+/BDF+ annotation channels (their
  // content became events) and sparsely sampled GDF channels.
  std::vector<int> selected;
  for (int k = 0; k < hdr->NS; ++k) {
    CHANNEL_TYPE& ch = hdr->CHANNEL[k];
    if (ch.OnOff == 1 && !is_annotation_label(ch.Label) && ch.SPR > 0)
      selected.push_back(k);
    else
      ch.OnOff = 0;  // keeps it out of sread's output
  }
  if (selected.empty()) throw EegError(path + ": the file has zero data channels");
  const std::uint32_t spr = hdr->CHANNEL[selected[0]].SPR;
  for (int k : selected) {
    if (hdr->CHANNEL[k].SPR != spr) {
      auto rate = [&](int i) { return hdr->SampleRate * hdr->CHANNEL[i].SPR / hdr->SPR; };
      throw EegError(path + ": channels have different sample rates ('" +
                     trim(hdr->CHANNEL[selected[0]].Label) + "' " + std::to_string(rate(selected[0])) +
                     " Hz, '" + trim(hdr->CHANNEL[k].Label) + "' " + std::to_string(rate(k)) +
                     " Hz); one rate for all channels is required");
    }
  }
  if (hdr->SPR % spr != 0)
    throw EegError(path + ": samples per record " + std::to_string(spr) +
                   " does not divide the block length " + std::to_string(hdr->SPR));
  const std::uint32_t step = hdr->SPR / spr;  // >1 only when an annotation channel was longer
  const double fs = hdr->SampleRate / step;

  Recording rec;
  rec.source = path;
  rec.sample_rate = fs;
  const int nc = static_cast<int>(selected.size());
  std::vector<double> factor(nc, 1.0);
  for (int i = 0; i < nc; ++i) {
    const CHANNEL_TYPE& ch = hdr->CHANNEL[selected[i]];
    Channel c;
    c.label = trim(ch.Label);
    c.kind = kind_from_label(c.label);
    if (is_voltage(ch.PhysDimCode)) {
      factor[i] = microvolt_factor(ch.PhysDimCode);
      c.unit = "uV";
    } else {
      // Code 0 is "unknown" (biosig spells it "?"): keep it empty rather than invent a unit.
      const char* u = ch.PhysDimCode ? PhysDim3(ch.PhysDimCode) : nullptr;
      c.unit = u ? trim(u) : "";
    }
    c.physical_min = ch.PhysMin * factor[i];
    c.physical_max = ch.PhysMax * factor[i];
    rec.channels.push_back(c);
  }

  // Calibrated samples, channel after channel (biosig's default column layout).
  hdr->FLAG.UCAL = 0;
  // Saturated samples keep the range limit instead of becoming NaN, like MNE reads them;
  // downstream quality checks look for flat-lined limits themselves.
  hdr->FLAG.OVERFLOWDETECTION = 0;
  hdr->FLAG.ROW_BASED_CHANNELS = 0;
  const std::size_t n_records = static_cast<std::size_t>(hdr->NRec);
  const std::size_t rows = n_records * hdr->SPR;
  std::vector<biosig_data_type> data(rows * nc);
  const std::size_t got = rows ? sread(data.data(), 0, n_records, hdr) : 0;
  if (biosig_check_error(hdr))
    throw EegError(path + ": reading the data failed (libbiosig: " + biosig_message(hdr) + ")");
  if (got < n_records)
    throw EegError(path + ": truncated: only " + std::to_string(got) + " of " +
                   std::to_string(n_records) + " data records could be read");
  const std::int64_t n = static_cast<std::int64_t>(rows / step);
  rec.samples.resize(n, nc);
  for (int c = 0; c < nc; ++c)
    for (std::int64_t i = 0; i < n; ++i)
      rec.samples(i, c) = static_cast<float>(data[c * rows + static_cast<std::size_t>(i) * step] * factor[c]);

  // Events. biosig's POS is 0-based (it subtracts GDF's 1 on reading) in units of
  // EVENT.SampleRate, which may differ from the signal rate.
  const double ev_rate = hdr->EVENT.SampleRate > 0 ? hdr->EVENT.SampleRate : fs;
  const double to_samples = fs / ev_rate;
  for (std::uint32_t i = 0; i < hdr->EVENT.N; ++i) {
    Event e;
    e.code = hdr->EVENT.TYP[i];
    e.sample = std::llround(hdr->EVENT.POS[i] * to_samples);
    e.duration = hdr->EVENT.DUR ? std::llround(hdr->EVENT.DUR[i] * to_samples) : 0;
    // User-specific codes (below 256) index the free-text table; EDF+ annotations land there.
    if (e.code < hdr->EVENT.LenCodeDesc && e.code < 256 && hdr->EVENT.CodeDesc &&
        hdr->EVENT.CodeDesc[e.code]) {
      const std::string text = trim(hdr->EVENT.CodeDesc[e.code]);
      // Our EDF writer stores a code without text as its decimal number: restore the code.
      if (all_digits(text) && std::stol(text) <= 65535) {
        e.code = static_cast<std::uint16_t>(std::stol(text));
      } else {
        e.text = text;
      }
    }
    rec.events.push_back(e);
  }
  std::stable_sort(rec.events.begin(), rec.events.end(),
                   [](const Event& a, const Event& b) { return a.sample < b.sample; });

  std::string pid = trim(hdr->Patient.Id);
  rec.patient_id = pid == "X" ? "" : pid;
  rec.recording_id = recording_id_from(hdr->ID.Recording);
  rec.start_unix_seconds = unix_from_gdf_time(hdr->T0);
  rec.validate();
  return rec;
}

Recording read_recording(const std::string& path) {
  const std::string ext = extension(path);
  if (ext == "mat") return read_bnci_mat(path);
  // GDF, EDF, BDF and everything else libbiosig recognises.
  return read_biosig(path);
}

}  // namespace bla::eeg
