// Our own GDF 2.20 encoder (Schlögl, "GDF - A general dataformat for biosignals", v2.x).
//
// Why not libbiosig's writer: libbiosig 2.5 stamps every file "GDF 2.51" and appends a
// header 3 (tag-length-value section), and Debian's MNE 1.3 `read_raw_gdf` asserts that the
// variable header ends exactly at the header length, which those files violate. This
// encoder writes the fixed header, one 256-byte variable-header block per channel and
// nothing else, so the header length is always 256 * (NS + 1) and both MNE and BioSig read
// the file.
//
// Layout written (all little endian):
//   fixed header      256 bytes
//   variable header   256 * NS bytes, field-major (all labels, then all transducers, ...)
//   data records      NRec records; in each, channel after channel, SPR samples each
//   event table       mode 3: positions (1-based uint32), types, channels, durations
//
// The output depends on nothing but the recording and the options: no clock, no host name,
// no uninitialised padding, so equal recordings give byte-identical files.

#include <biosig.h>
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <limits>
#include <numeric>
#include <string>
#include <utility>
#include <vector>

#include "bla_drone/eeg/io.h"

namespace bla::eeg {
namespace {

constexpr std::uint32_t kGdfInt16 = 3;
constexpr std::uint32_t kGdfFloat32 = 16;
// Matlab datenum of 1970-01-01: GDF time stamps count days since year 0 in 32.32 fixed point.
constexpr std::int64_t kUnixEpochDatenum = 719529;

class ByteWriter {
 public:
  explicit ByteWriter(std::vector<std::uint8_t>& out) : out_(out) {}
  void u8(std::uint8_t v) { out_.push_back(v); }
  void u16(std::uint16_t v) { le(v, 2); }
  void u32(std::uint32_t v) { le(v, 4); }
  void u64(std::uint64_t v) { le(v, 8); }
  void i16(std::int16_t v) { u16(static_cast<std::uint16_t>(v)); }
  void i64(std::int64_t v) { u64(static_cast<std::uint64_t>(v)); }
  void f32(float v) {
    std::uint32_t bits;
    std::memcpy(&bits, &v, 4);
    u32(bits);
  }
  void f64(double v) {
    std::uint64_t bits;
    std::memcpy(&bits, &v, 8);
    u64(bits);
  }
  // Fixed-width text field, NUL padded (GDF strings are not space padded like EDF's).
  void text(const std::string& s, std::size_t width) {
    for (std::size_t i = 0; i < width; ++i) out_.push_back(i < s.size() ? s[i] : 0);
  }
  void zeros(std::size_t n) { out_.insert(out_.end(), n, 0); }
  std::size_t size() const { return out_.size(); }

 private:
  void le(std::uint64_t v, int n) {
    for (int i = 0; i < n; ++i) out_.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
  }
  std::vector<std::uint8_t>& out_;
};

// A space separates the patient code from the name in GDF's patient field (MNE and BioSig
// both split there), so a code must not contain one.
std::string field_token(const std::string& s) {
  std::string out = s;
  for (char& c : out)
    if (c == ' ' || c == '\0') c = '_';
  return out;
}

std::uint64_t gdf_timestamp(std::int64_t unix_seconds) {
  // 0 means "unknown" in our Recording, and GDF also uses 0 for an unknown date.
  if (unix_seconds == 0) return 0;
  std::int64_t days = unix_seconds / 86400;
  std::int64_t secs = unix_seconds % 86400;
  if (secs < 0) {
    secs += 86400;
    days -= 1;
  }
  const std::uint64_t whole = static_cast<std::uint64_t>(kUnixEpochDatenum + days) << 32;
  // Round the fraction of the day to the nearest 2^-32 day; the reader rounds back to seconds.
  const std::uint64_t frac = ((static_cast<std::uint64_t>(secs) << 32) + 43200) / 86400;
  return whole + frac;
}

// Express fs as an exact fraction p/q (q a power of ten), so that the record duration
// spr / fs can be written as the rational GDF asks for.
bool rate_as_fraction(double fs, std::uint64_t& p, std::uint64_t& q) {
  q = 1;
  for (int k = 0; k <= 6; ++k, q *= 10) {
    const double scaled = fs * static_cast<double>(q);
    const double r = std::round(scaled);
    if (std::abs(scaled - r) <= 1e-9 * std::max(1.0, scaled)) {
      p = static_cast<std::uint64_t>(r);
      return p > 0;
    }
  }
  return false;
}

int default_samples_per_record(std::int64_t n_samples, double fs) {
  const std::int64_t one_second = std::max<std::int64_t>(1, std::llround(fs));
  if (n_samples <= 0 || n_samples % one_second == 0) return static_cast<int>(one_second);
  // Prefer a record length that divides the recording, so the file holds exactly its
  // samples (GDF has no way to mark a partly filled last record).
  for (std::int64_t d = one_second; d >= 1; --d)
    if (n_samples % d == 0) return static_cast<int>(d);
  return 1;
}


// The GDF layout of a recording's channels, shared by write_gdf and GdfStreamWriter.
struct GdfLayout {
  int ns = 0;
  int spr = 0;
  bool as_float = false;
  std::uint32_t duration_num = 0, duration_den = 0;  // record duration in s, a fraction
  std::vector<double> cal, off;                      // int16: physical = digital * cal + off
  std::size_t record_bytes() const { return static_cast<std::size_t>(ns) * spr * (as_float ? 4 : 2); }
};

// Checks the recording's channels and rate (not its samples) and derives the layout.
GdfLayout gdf_layout(const Recording& rec, int spr, bool as_float, const std::string& where) {
  GdfLayout L;
  L.ns = rec.n_channels();
  L.spr = spr;
  L.as_float = as_float;
  if (L.ns <= 0) throw EegError(where + ": recording has no channels");
  if (L.ns > 65535 - 1) throw EegError(where + ": too many channels (" + std::to_string(L.ns) + ")");
  if (spr <= 0) throw EegError(where + ": samples per record must be positive, got " + std::to_string(spr));
  for (const Channel& ch : rec.channels)
    if (!(ch.physical_max > ch.physical_min) || !std::isfinite(ch.physical_min) ||
        !std::isfinite(ch.physical_max))
      throw EegError(where + ": channel '" + ch.label + "' needs physical_min < physical_max, got " +
                     std::to_string(ch.physical_min) + " .. " + std::to_string(ch.physical_max));
  // Record duration = spr / fs = spr * q / p, reduced.
  std::uint64_t p = 0, q = 0;
  if (!rate_as_fraction(rec.sample_rate, p, q))
    throw EegError(where + ": sample rate " + std::to_string(rec.sample_rate) +
                   " Hz has no exact decimal form for the GDF record duration");
  std::uint64_t num = static_cast<std::uint64_t>(spr) * q, den = p;
  const std::uint64_t g = std::gcd(num, den);
  num /= g;
  den /= g;
  if (num > 0xFFFFFFFFu || den > 0xFFFFFFFFu)
    throw EegError(where + ": record duration " + std::to_string(num) + "/" + std::to_string(den) +
                   " s does not fit GDF's 32-bit fraction");
  L.duration_num = static_cast<std::uint32_t>(num);
  L.duration_den = static_cast<std::uint32_t>(den);
  L.cal.resize(L.ns);
  L.off.resize(L.ns);
  for (int k = 0; k < L.ns; ++k) {
    L.cal[k] = (rec.channels[k].physical_max - rec.channels[k].physical_min) / 65535.0;
    L.off[k] = rec.channels[k].physical_min + 32768.0 * L.cal[k];
  }
  return L;
}

// Fixed header (256 bytes) and variable header (256 * NS bytes).
void write_header(ByteWriter& w, const Recording& rec, const GdfLayout& L, std::int64_t n_records,
                  const std::string& where) {
  const int ns = L.ns;
  const bool as_float = L.as_float;
  const std::size_t begin = w.size();
  // ---------------------------------------------------------------- fixed header (256 bytes)
  w.text("GDF 2.20", 8);
  // Patient field: "<code> <name>"; the name is unknown ("X") and never stored.
  const std::string pid = rec.patient_id.empty() ? "X" : field_token(rec.patient_id);
  w.text(pid + " X", 66);
  w.zeros(10);        // reserved
  w.u8(0);            // smoking / alcohol / drugs / medication: unknown
  w.u8(0);            // weight: unknown
  w.u8(0);            // height: unknown
  w.u8(0);            // gender / handedness / visual impairment / heart: unknown
  w.text(rec.recording_id, 64);
  w.zeros(16);        // recording location (RFC 1876): unknown
  w.u64(gdf_timestamp(rec.start_unix_seconds));
  w.u64(0);           // birthday: unknown
  w.u16(static_cast<std::uint16_t>(ns + 1));  // header length in 256-byte blocks, no header 3
  w.zeros(6);         // reserved
  w.zeros(8);         // equipment provider id
  w.zeros(6);         // IP address
  w.zeros(6);         // head size (3 x uint16): unknown
  for (int i = 0; i < 6; ++i) w.f32(0.0f);  // reference and ground electrode positions
  w.i64(n_records);   // at byte kRecordCountOffset; -1 = unknown
  w.u32(L.duration_num);
  w.u32(L.duration_den);
  w.u16(static_cast<std::uint16_t>(ns));
  w.zeros(2);         // reserved
  if (w.size() - begin != 256) throw EegError(where + ": internal error, fixed header is " +
                                              std::to_string(w.size() - begin) + " bytes");

  // ---------------------------------------------------------------- variable header
  std::vector<std::uint16_t> dim_codes(ns);
  for (int k = 0; k < ns; ++k) dim_codes[k] = PhysDimCode(rec.channels[k].unit.c_str());
  for (const Channel& ch : rec.channels) w.text(ch.label, 16);
  for (int k = 0; k < ns; ++k) w.zeros(80);  // transducer: not kept in Recording
  for (const Channel& ch : rec.channels) w.text(ch.unit, 6);  // obsolete text form of the unit
  for (int k = 0; k < ns; ++k) w.u16(dim_codes[k]);
  for (const Channel& ch : rec.channels) w.f64(ch.physical_min);
  for (const Channel& ch : rec.channels) w.f64(ch.physical_max);
  // Float samples are stored in physical units, so digital range = physical range makes every
  // reader's calibration (phys - physmin) / (dig - digmin) the identity.
  for (const Channel& ch : rec.channels) w.f64(as_float ? ch.physical_min : -32768.0);
  for (const Channel& ch : rec.channels) w.f64(as_float ? ch.physical_max : 32767.0);
  for (int k = 0; k < ns; ++k) w.zeros(68);  // obsolete pre-filter text
  const float unknown = std::numeric_limits<float>::quiet_NaN();
  for (int k = 0; k < ns; ++k) w.f32(unknown);  // low pass: not kept in Recording
  for (int k = 0; k < ns; ++k) w.f32(unknown);  // high pass
  for (int k = 0; k < ns; ++k) w.f32(unknown);  // notch
  for (int k = 0; k < ns; ++k) w.u32(static_cast<std::uint32_t>(L.spr));
  for (int k = 0; k < ns; ++k) w.u32(as_float ? kGdfFloat32 : kGdfInt16);
  for (int k = 0; k < ns; ++k)
    for (int i = 0; i < 3; ++i) w.f32(0.0f);  // sensor position: unknown
  for (int k = 0; k < ns; ++k) {
    w.f32(unknown);  // impedance (v2.19+: float32 in Ohm) or probe frequency: unknown
    w.zeros(16);     // reserved
  }
  if (w.size() - begin != 256u * (ns + 1))
    throw EegError(where + ": internal error, header is " + std::to_string(w.size() - begin) + " bytes");
}

// Data records of `rows` samples (row-major, rows x NS, from `data`); `rows` is a multiple of
// spr except for the last record of write_gdf, which is padded with zeros in physical units.
void write_records(ByteWriter& w, const GdfLayout& L, const float* data, std::int64_t rows) {
  const std::int64_t n_records = (rows + L.spr - 1) / L.spr;
  for (std::int64_t r = 0; r < n_records; ++r) {
    for (int k = 0; k < L.ns; ++k) {
      for (int s = 0; s < L.spr; ++s) {
        const std::int64_t row = r * L.spr + s;
        const double x = row < rows ? static_cast<double>(data[row * L.ns + k]) : 0.0;
        if (L.as_float) {
          w.f32(static_cast<float>(x));
        } else {
          double d = std::isnan(x) ? -32768.0 : std::round((x - L.off[k]) / L.cal[k]);
          d = std::clamp(d, -32768.0, 32767.0);
          w.i16(static_cast<std::int16_t>(d));
        }
      }
    }
  }
}

// Event table, mode 3 (positions, types, channels, durations), sorted by sample.
void write_event_table(ByteWriter& w, std::vector<Event> events, double sample_rate, const std::string& where) {
  if (events.size() > 0xFFFFFFu)
    throw EegError(where + ": " + std::to_string(events.size()) + " events exceed the 24-bit event count of GDF 2");
  std::stable_sort(events.begin(), events.end(),
                   [](const Event& a, const Event& b) { return a.sample < b.sample; });
  const std::uint32_t n_events = static_cast<std::uint32_t>(events.size());
  w.u8(3);
  w.u8(static_cast<std::uint8_t>(n_events));
  w.u8(static_cast<std::uint8_t>(n_events >> 8));
  w.u8(static_cast<std::uint8_t>(n_events >> 16));
  w.f32(static_cast<float>(sample_rate));
  for (const Event& e : events) {
    if (e.sample < 0 || e.sample + 1 > 0xFFFFFFFFll || e.duration < 0 || e.duration > 0xFFFFFFFFll)
      throw EegError(where + ": event " + std::to_string(e.code) + " at sample " +
                     std::to_string(e.sample) + " does not fit GDF's 32-bit positions");
    w.u32(static_cast<std::uint32_t>(e.sample + 1));  // GDF positions are 1-based
  }
  for (const Event& e : events) w.u16(e.code);
  for (std::size_t i = 0; i < events.size(); ++i) w.u16(0);  // channel 0: all channels
  for (const Event& e : events) w.u32(static_cast<std::uint32_t>(e.duration));
}

}  // namespace

void write_gdf(const Recording& rec, const std::string& path, const GdfWriteOptions& options) {
  const std::string where = "write_gdf " + path;
  try {
    rec.validate();
  } catch (const EegError& e) {
    throw EegError(where + ": " + e.what());
  }
  const bool as_float = options.sample_type == GdfWriteOptions::SampleType::Float32;
  const std::int64_t n = rec.n_samples();
  const int spr = options.samples_per_record > 0 ? options.samples_per_record
                                                 : default_samples_per_record(n, rec.sample_rate);
  const GdfLayout L = gdf_layout(rec, spr, as_float, where);
  const std::int64_t n_records = (n + spr - 1) / spr;

  std::vector<std::uint8_t> bytes;
  bytes.reserve(256 * (L.ns + 1) + n_records * L.record_bytes() + 8 + rec.events.size() * 12);
  ByteWriter w(bytes);
  write_header(w, rec, L, n_records, where);
  write_records(w, L, rec.samples.data(), n);
  write_event_table(w, rec.events, rec.sample_rate, where);

  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw EegError("cannot open " + path + " for writing: " + std::strerror(errno));
  out.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) throw EegError(where + ": write failed after " + std::to_string(bytes.size()) + " bytes");
}

// ------------------------------------------------------------------------------ streaming

namespace {
constexpr std::uint64_t kRecordCountOffset = 236;  // int64 NRec in the fixed header

void write_all(int fd, const std::vector<std::uint8_t>& bytes, std::uint64_t at, const std::string& path) {
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::pwrite(fd, bytes.data() + done, bytes.size() - done, static_cast<off_t>(at + done));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0)
      throw EegError(path + ": write failed at byte " + std::to_string(at + done) + ": " + std::strerror(errno));
    done += static_cast<std::size_t>(n);
  }
}

void write_record_count(int fd, std::int64_t n, const std::string& path) {
  std::vector<std::uint8_t> b;
  ByteWriter(b).i64(n);
  write_all(fd, b, kRecordCountOffset, path);
}
}  // namespace

GdfStreamWriter::GdfStreamWriter(const std::string& path, const Recording& header, const GdfWriteOptions& options)
    : path_(path), options_(options) {
  const std::string where = "GdfStreamWriter " + path;
  header_.source = header.source;
  header_.patient_id = header.patient_id;
  header_.recording_id = header.recording_id;
  header_.start_unix_seconds = header.start_unix_seconds;
  header_.sample_rate = header.sample_rate;
  header_.channels = header.channels;
  if (!(header_.sample_rate > 0))
    throw EegError(where + ": sample rate must be positive, got " + std::to_string(header_.sample_rate));
  spr_ = options.samples_per_record > 0
             ? options.samples_per_record
             : std::max(1, static_cast<int>(std::lround(header_.sample_rate / 10.0)));
  const bool as_float = options.sample_type == GdfWriteOptions::SampleType::Float32;
  const GdfLayout L = gdf_layout(header_, spr_, as_float, where);
  std::vector<std::uint8_t> bytes;
  ByteWriter w(bytes);
  write_header(w, header_, L, -1, where);
  fd_ = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd_ < 0) {
    const int err = errno;
    if (err == EEXIST) throw EegError(path + ": file exists; the recorder never overwrites a recording");
    throw EegError("cannot create " + path + ": " + std::strerror(err));
  }
  try {
    write_all(fd_, bytes, 0, path_);
  } catch (...) {
    ::close(fd_);
    fd_ = -1;
    throw;
  }
  data_end_ = bytes.size();
}

GdfStreamWriter::~GdfStreamWriter() {
  try {
    close();
  } catch (...) {
  }
}

void GdfStreamWriter::append(const float* data, std::int64_t n_rows) {
  if (fd_ < 0) throw EegError(path_ + ": append after close");
  if (n_rows <= 0) return;
  pending_.insert(pending_.end(), data, data + n_rows * header_.n_channels());
  appended_ += n_rows;
}

void GdfStreamWriter::add_event(const Event& event) {
  if (fd_ < 0) throw EegError(path_ + ": add_event after close");
  if (event.sample < 0 || event.sample + 1 > 0xFFFFFFFFll)
    throw EegError(path_ + ": event " + std::to_string(event.code) + " at sample " + std::to_string(event.sample) +
                   " does not fit GDF's 32-bit positions");
  events_.push_back(event);
}

void GdfStreamWriter::flush() {
  if (fd_ < 0) return;
  const int ns = header_.n_channels();
  const std::int64_t rows = static_cast<std::int64_t>(pending_.size()) / ns;
  const std::int64_t new_records = rows / spr_;
  // Readers refuse an event past the last sample: the table holds those the data covers,
  // the others wait for their samples.
  const std::int64_t covered = (records_on_disk_ + new_records) * spr_;
  std::vector<Event> table;
  for (const Event& e : events_)
    if (e.sample < covered) table.push_back(e);
  if (new_records == 0 && static_cast<std::int64_t>(table.size()) == events_on_disk_) return;
  const bool as_float = options_.sample_type == GdfWriteOptions::SampleType::Float32;
  const GdfLayout L = gdf_layout(header_, spr_, as_float, path_);
  std::vector<std::uint8_t> bytes;
  ByteWriter w(bytes);
  write_records(w, L, pending_.data(), new_records * spr_);
  const std::size_t record_bytes = bytes.size();
  write_event_table(w, std::move(table), header_.sample_rate, path_);
  // The table after the data moves: while it is rewritten the count says "unknown".
  write_record_count(fd_, -1, path_);
  write_all(fd_, bytes, data_end_, path_);
  if (::ftruncate(fd_, static_cast<off_t>(data_end_ + bytes.size())) != 0)
    throw EegError(path_ + ": cannot truncate: " + std::strerror(errno));
  write_record_count(fd_, records_on_disk_ + new_records, path_);
  ::fdatasync(fd_);
  records_on_disk_ += new_records;
  data_end_ += record_bytes;
  events_on_disk_ = 0;
  for (const Event& e : events_) events_on_disk_ += e.sample < covered;
  pending_.erase(pending_.begin(), pending_.begin() + new_records * spr_ * ns);
}

void GdfStreamWriter::close() {
  if (fd_ < 0) return;
  const int ns = header_.n_channels();
  const std::int64_t rows = static_cast<std::int64_t>(pending_.size()) / ns;
  if (rows % spr_ != 0) pending_.resize(static_cast<std::size_t>((rows / spr_ + 1) * spr_ * ns), 0.0f);
  const int fd = fd_;
  try {
    flush();
  } catch (...) {
    ::close(fd);
    fd_ = -1;
    throw;
  }
  fd_ = -1;
  if (::close(fd) != 0) throw EegError(path_ + ": close failed: " + std::strerror(errno));
}

}  // namespace bla::eeg
