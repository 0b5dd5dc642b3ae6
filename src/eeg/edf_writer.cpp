// EDF+ (16-bit) and BDF+ (24-bit) writer with an annotations channel carrying the events as
// time-stamped annotation lists (TALs), following the EDF+ specification (Kemp & Olivan 2003)
// and its BDF+ counterpart. Written by hand rather than through libbiosig so the output is a
// pure function of the recording (no clock, no library version in the header).
//
// Layout: 256-byte ASCII header, 256 bytes of ASCII per signal (field-major), then data
// records; in each record every data channel's samples, then the annotation channel's bytes.

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "bla_drone/eeg/io.h"

namespace bla::eeg {
namespace {

struct Civil {
  int year, month, day, hour, minute, second;
};

// Proleptic Gregorian date from days since 1970-01-01 (H. Hinnant's algorithm), so that no
// time-zone dependent libc call is involved.
Civil civil_from_unix(std::int64_t t) {
  std::int64_t days = t / 86400, secs = t % 86400;
  if (secs < 0) {
    secs += 86400;
    days -= 1;
  }
  days += 719468;
  const std::int64_t era = (days >= 0 ? days : days - 146096) / 146097;
  const std::int64_t doe = days - era * 146097;
  const std::int64_t yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
  const std::int64_t doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
  const std::int64_t mp = (5 * doy + 2) / 153;
  const int d = static_cast<int>(doy - (153 * mp + 2) / 5 + 1);
  const int m = static_cast<int>(mp < 10 ? mp + 3 : mp - 9);
  const int y = static_cast<int>(yoe + era * 400 + (m <= 2));
  return {y, m, d, static_cast<int>(secs / 3600), static_cast<int>(secs / 60 % 60),
          static_cast<int>(secs % 60)};
}

// EDF text fields are printable ASCII padded with spaces; longer values are cut.
void put_ascii(std::vector<std::uint8_t>& out, const std::string& s, std::size_t width) {
  for (std::size_t i = 0; i < width; ++i) {
    char c = i < s.size() ? s[i] : ' ';
    if (static_cast<unsigned char>(c) < 32 || static_cast<unsigned char>(c) > 126) c = '_';
    out.push_back(static_cast<std::uint8_t>(c));
  }
}

// EDF+ subfields are separated by spaces, so spaces inside a value become '_' (the
// specification's own convention); an empty value is 'X' (unknown).
std::string subfield(const std::string& s) {
  if (s.empty()) return "X";
  std::string out = s;
  for (char& c : out)
    if (c == ' ') c = '_';
  return out;
}

std::string strip_zeros(std::string s) {
  if (s.find('.') != std::string::npos) {
    while (!s.empty() && s.back() == '0') s.pop_back();
    if (!s.empty() && s.back() == '.') s.pop_back();
  }
  if (s == "-0") s = "0";
  return s;
}

// The shortest decimal of at most `width` characters for v (most digits that fit).
bool format_number(double v, std::size_t width, std::string& out) {
  char buf[64];
  for (int prec = 12; prec >= 0; --prec) {
    std::snprintf(buf, sizeof buf, "%.*f", prec, v);
    std::string s = strip_zeros(buf);
    if (s.size() <= width) {
      out = s;
      return true;
    }
  }
  return false;
}

// Seconds as TAL text, with as few decimals as reproduce sample / fs to well within a sample.
std::string tal_seconds(std::int64_t sample, double fs) {
  const double t = static_cast<double>(sample) / fs;
  char buf[64];
  for (int prec = 0; prec <= 12; ++prec) {
    std::snprintf(buf, sizeof buf, "%.*f", prec, t);
    if (std::abs(std::strtod(buf, nullptr) * fs - static_cast<double>(sample)) < 1e-6)
      return strip_zeros(buf);
  }
  return strip_zeros(buf);
}

std::string tal_text(const Event& e) {
  std::string s = e.text.empty() ? std::to_string(e.code) : e.text;
  // 0x14, 0x15 and NUL delimit TALs; they cannot appear inside an annotation.
  for (char& c : s)
    if (c == '\x14' || c == '\x15' || c == '\0') c = ' ';
  return s;
}

// Samples per data record: one second where it divides the recording, else the longest
// record that divides it and whose duration is written exactly in the 8-character field;
// otherwise one second with a padded last record.
int choose_record(std::int64_t n, double fs, std::string& duration_text) {
  const std::int64_t one_second = std::max<std::int64_t>(1, std::llround(fs));
  auto exact = [&](std::int64_t spr, std::string& text) {
    if (!format_number(static_cast<double>(spr) / fs, 8, text)) return false;
    const double back = std::strtod(text.c_str(), nullptr) * fs;
    return std::abs(back - static_cast<double>(spr)) < 1e-9 * static_cast<double>(spr) &&
           std::strtod(text.c_str(), nullptr) > 0;
  };
  if (n > 0) {
    for (std::int64_t d = one_second; d >= 1; --d)
      if (n % d == 0 && exact(d, duration_text)) return static_cast<int>(d);
  }
  for (std::int64_t d = one_second; d >= 1; --d)
    if (exact(d, duration_text)) return static_cast<int>(d);
  return 0;
}

}  // namespace

void write_edf(const Recording& rec, const std::string& path, bool bdf) {
  const std::string where = std::string(bdf ? "write_bdf " : "write_edf ") + path;
  try {
    rec.validate();
  } catch (const EegError& e) {
    throw EegError(where + ": " + e.what());
  }
  const int nd = rec.n_channels();
  if (nd <= 0) throw EegError(where + ": recording has no channels");
  if (nd + 1 > 9999) throw EegError(where + ": too many channels for EDF (" + std::to_string(nd) + ")");
  const std::int64_t n = rec.n_samples();
  if (n == 0 && !rec.events.empty())
    throw EegError(where + ": events but no samples: EDF+ carries events inside data records");

  std::string duration_text;
  const int spr = choose_record(n, rec.sample_rate, duration_text);
  if (spr <= 0)
    throw EegError(where + ": no record length of whole samples at " +
                   std::to_string(rec.sample_rate) + " Hz fits EDF's 8-character duration field");
  const std::int64_t n_records = (n + spr - 1) / spr;
  const int bytes_per_sample = bdf ? 3 : 2;
  const double dig_min = bdf ? -8388608.0 : -32768.0;
  const double dig_max = bdf ? 8388607.0 : 32767.0;

  // Physical ranges as written (8 ASCII characters): quantise with the printed values, since
  // those are what every reader calibrates with.
  std::vector<std::string> pmin_text(nd), pmax_text(nd);
  std::vector<double> pmin(nd), pmax(nd);
  for (int k = 0; k < nd; ++k) {
    const Channel& ch = rec.channels[k];
    if (!(ch.physical_max > ch.physical_min) || !format_number(ch.physical_min, 8, pmin_text[k]) ||
        !format_number(ch.physical_max, 8, pmax_text[k]))
      throw EegError(where + ": channel '" + ch.label + "' physical range " +
                     std::to_string(ch.physical_min) + " .. " + std::to_string(ch.physical_max) +
                     " is empty or does not fit EDF's 8-character fields");
    pmin[k] = std::strtod(pmin_text[k].c_str(), nullptr);
    pmax[k] = std::strtod(pmax_text[k].c_str(), nullptr);
    if (!(pmax[k] > pmin[k]))
      throw EegError(where + ": channel '" + ch.label + "' physical range collapses to " +
                     pmin_text[k] + " .. " + pmax_text[k] + " in EDF's 8-character fields");
  }

  // Annotation text of each record: the mandatory time-keeping TAL first, then the events
  // whose onset falls in the record.
  std::vector<std::string> tals(static_cast<std::size_t>(n_records));
  for (std::int64_t r = 0; r < n_records; ++r)
    tals[r] = "+" + tal_seconds(r * spr, rec.sample_rate) + "\x14\x14" + std::string(1, '\0');
  std::vector<Event> events = rec.events;
  std::stable_sort(events.begin(), events.end(),
                   [](const Event& a, const Event& b) { return a.sample < b.sample; });
  for (const Event& e : events) {
    const std::int64_t r = std::min<std::int64_t>(e.sample / spr, n_records - 1);
    std::string tal = "+" + tal_seconds(e.sample, rec.sample_rate);
    if (e.duration > 0) tal += "\x15" + tal_seconds(e.duration, rec.sample_rate);
    tal += "\x14" + tal_text(e) + "\x14" + std::string(1, '\0');
    tals[r] += tal;
  }
  std::size_t ann_bytes = 0;
  for (const std::string& t : tals) ann_bytes = std::max(ann_bytes, t.size());
  const std::size_t ann_spr = std::max<std::size_t>(1, (ann_bytes + bytes_per_sample - 1) / bytes_per_sample);

  const int ns = nd + 1;
  const std::size_t header_bytes = 256u * (ns + 1);
  std::vector<std::uint8_t> out;
  out.reserve(header_bytes + n_records * (static_cast<std::size_t>(spr) * nd + ann_spr) * bytes_per_sample);

  // ---------------------------------------------------------------- fixed header
  if (bdf) {
    out.push_back(0xFF);
    put_ascii(out, "BIOSEMI", 7);
  } else {
    put_ascii(out, "0", 8);
  }
  // EDF+ patient: code sex birthdate name.
  put_ascii(out, subfield(rec.patient_id) + " X X X", 80);
  // EDF+ recording: "Startdate dd-MMM-yyyy admincode technician equipment". EDF's two-digit
  // year covers 1985..2084; outside that (and for 0 = unknown) the date is 'X' and the
  // header date is the earliest EDF can state.
  static const char* kMonths[] = {"JAN", "FEB", "MAR", "APR", "MAY", "JUN",
                                  "JUL", "AUG", "SEP", "OCT", "NOV", "DEC"};
  const Civil c = civil_from_unix(rec.start_unix_seconds);
  const bool date_known = rec.start_unix_seconds != 0 && c.year >= 1985 && c.year <= 2084;
  char buf[128];
  if (date_known)
    std::snprintf(buf, sizeof buf, "Startdate %02d-%s-%04d", c.day, kMonths[c.month - 1], c.year);
  else
    std::snprintf(buf, sizeof buf, "Startdate X");
  put_ascii(out, std::string(buf) + " " + subfield(rec.recording_id) + " X bla_drone", 80);
  if (date_known) {
    std::snprintf(buf, sizeof buf, "%02d.%02d.%02d", c.day, c.month, c.year % 100);
    put_ascii(out, buf, 8);
    std::snprintf(buf, sizeof buf, "%02d.%02d.%02d", c.hour, c.minute, c.second);
    put_ascii(out, buf, 8);
  } else {
    put_ascii(out, "01.01.85", 8);
    put_ascii(out, "00.00.00", 8);
  }
  put_ascii(out, std::to_string(header_bytes), 8);
  put_ascii(out, bdf ? "BDF+C" : "EDF+C", 44);  // continuous recording
  put_ascii(out, std::to_string(n_records), 8);
  put_ascii(out, duration_text, 8);
  put_ascii(out, std::to_string(ns), 4);

  // ---------------------------------------------------------------- signal headers
  const std::string ann_label = bdf ? "BDF Annotations" : "EDF Annotations";
  std::string dmin_text, dmax_text;
  format_number(dig_min, 8, dmin_text);
  format_number(dig_max, 8, dmax_text);
  for (const Channel& ch : rec.channels) put_ascii(out, ch.label, 16);
  put_ascii(out, ann_label, 16);
  for (int k = 0; k < ns; ++k) put_ascii(out, "", 80);  // transducer: not kept in Recording
  for (const Channel& ch : rec.channels) put_ascii(out, ch.unit, 8);
  put_ascii(out, "", 8);
  for (int k = 0; k < nd; ++k) put_ascii(out, pmin_text[k], 8);
  put_ascii(out, "-1", 8);  // the annotation channel's range is arbitrary but must not be empty
  for (int k = 0; k < nd; ++k) put_ascii(out, pmax_text[k], 8);
  put_ascii(out, "1", 8);
  for (int k = 0; k < ns; ++k) put_ascii(out, dmin_text, 8);
  for (int k = 0; k < ns; ++k) put_ascii(out, dmax_text, 8);
  for (int k = 0; k < ns; ++k) put_ascii(out, "", 80);  // prefiltering: not kept in Recording
  for (int k = 0; k < nd; ++k) put_ascii(out, std::to_string(spr), 8);
  put_ascii(out, std::to_string(ann_spr), 8);
  for (int k = 0; k < ns; ++k) put_ascii(out, "", 32);
  if (out.size() != header_bytes)
    throw EegError(where + ": internal error, header is " + std::to_string(out.size()) + " bytes");

  // ---------------------------------------------------------------- data records
  std::vector<double> cal(nd);
  for (int k = 0; k < nd; ++k) cal[k] = (pmax[k] - pmin[k]) / (dig_max - dig_min);
  auto put_sample = [&](std::int32_t v) {
    for (int b = 0; b < bytes_per_sample; ++b)
      out.push_back(static_cast<std::uint8_t>(static_cast<std::uint32_t>(v) >> (8 * b)));
  };
  for (std::int64_t r = 0; r < n_records; ++r) {
    for (int k = 0; k < nd; ++k) {
      for (int s = 0; s < spr; ++s) {
        const std::int64_t row = r * spr + s;
        // Only a recording whose length no exact record divides gets a padded last record.
        const double x = row < n ? static_cast<double>(rec.samples(row, k)) : 0.0;
        double d = std::isnan(x) ? dig_min : std::round((x - pmin[k]) / cal[k] + dig_min);
        d = std::clamp(d, dig_min, dig_max);
        put_sample(static_cast<std::int32_t>(d));
      }
    }
    const std::string& t = tals[r];
    out.insert(out.end(), t.begin(), t.end());
    out.insert(out.end(), ann_spr * bytes_per_sample - t.size(), 0);
  }

  std::ofstream file(path, std::ios::binary | std::ios::trunc);
  if (!file) throw EegError("cannot open " + path + " for writing: " + std::strerror(errno));
  file.write(reinterpret_cast<const char*>(out.data()), static_cast<std::streamsize>(out.size()));
  file.close();
  if (!file) throw EegError(where + ": write failed after " + std::to_string(out.size()) + " bytes");
}

}  // namespace bla::eeg
