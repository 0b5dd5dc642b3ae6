#include "bla_drone/eeg/acquisition.h"

#include <eegdev.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <sstream>
#include <utility>

#include "bla_drone/common/strings.h"

#ifndef BLA_EEGDEV_PLUGINS_DIR
#define BLA_EEGDEV_PLUGINS_DIR "/usr/lib/x86_64-linux-gnu/eegdev"
#endif

namespace bla::eeg {

namespace {

using Kind = AcquisitionError::Kind;

std::int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

std::vector<std::string> split_bar(const std::string& s) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : s) {
    if (c == '|') {
      out.push_back(cur);
      cur.clear();
    } else {
      cur += c;
    }
  }
  out.push_back(cur);
  return out;
}

int parse_int(const std::string& text, const std::string& what) {
  try {
    std::size_t used = 0;
    const int v = std::stoi(text, &used);
    if (used == text.size()) return v;
  } catch (const std::exception&) {
  }
  throw AcquisitionError(Kind::BadConfig, "channel group \"" + what + "\": \"" + text + "\" is not an integer");
}

std::string plugins_dir(const AcquisitionConfig& c) {
  if (!c.plugins_dir.empty()) return c.plugins_dir;
  const char* env = std::getenv("EEGDEV_PLUGINS_DIR");
  return env && *env ? env : BLA_EEGDEV_PLUGINS_DIR;
}

// eegdev 0.2 names its third sensor type (EGD_SENSOR: EOG, EXG, ... anything that is neither
// EEG nor trigger) "undefined"; "sensor" is accepted for it.
int sensor_type_of(const std::string& name) {
  if (name == "sensor") return egd_sensor_type("undefined") >= 0 ? egd_sensor_type("undefined") : EGD_SENSOR;
  return egd_sensor_type(name.c_str());
}

ChannelKind kind_of(int stype, const std::string& label) {
  if (stype == egd_sensor_type("eeg")) return ChannelKind::Eeg;
  const ChannelKind k = kind_from_label(label);
  return k == ChannelKind::Eeg ? ChannelKind::Other : k;  // a "sensor" that looks like an electrode
}

}  // namespace

std::vector<ChannelGroup> parse_channel_groups(const std::string& text) {
  std::vector<ChannelGroup> out;
  std::stringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) {
    item = common::trim(item);
    if (item.empty()) continue;
    std::vector<std::string> f;
    std::stringstream parts(item);
    std::string p;
    while (std::getline(parts, p, ':')) f.push_back(common::trim(p));
    if (f.empty() || f[0].empty() || (f.size() != 1 && f.size() != 3))
      throw AcquisitionError(Kind::BadConfig, "channel group \"" + item + "\": want TYPE or TYPE:FIRST:COUNT");
    ChannelGroup g;
    g.type = f[0];
    if (f.size() == 3) {
      g.first = parse_int(f[1], item);
      g.count = parse_int(f[2], item);
      if (g.first < 0 || g.count < 1)
        throw AcquisitionError(Kind::BadConfig, "channel group \"" + item + "\": FIRST >= 0 and COUNT >= 1 wanted");
    }
    out.push_back(g);
  }
  return out;
}

std::string device_plugin(const std::string& device) {
  if (device.empty())
    throw AcquisitionError(Kind::BadConfig, "empty device string (want plugin[|option|value]..., e.g. datafile|path|FILE)");
  const std::vector<std::string> f = split_bar(device);
  if (f[0].empty()) throw AcquisitionError(Kind::BadConfig, "device string \"" + device + "\" names no plugin");
  if (f.size() % 2 == 0)
    throw AcquisitionError(Kind::BadConfig, "device string \"" + device +
                                                "\": an option without a value (want plugin[|option|value]...)");
  for (std::size_t i = 1; i < f.size(); i += 2)
    if (f[i].empty())
      throw AcquisitionError(Kind::BadConfig, "device string \"" + device + "\": empty option name");
  return f[0];
}

double microvolts_per_unit(const std::string& unit) {
  const std::string u = common::trim(unit);
  if (u == "uV" || u == "µV" || u == "\xb5V" || u == "microvolt") return 1.0;
  if (u == "mV") return 1e3;
  if (u == "V") return 1e6;
  if (u == "nV") return 1e-3;
  return 0.0;
}

std::unique_ptr<Acquisition> Acquisition::open(const AcquisitionConfig& config) {
  if (config.chunk_size < 1)
    throw AcquisitionError(Kind::BadConfig, "chunk_size " + std::to_string(config.chunk_size) + " (want >= 1)");
  const std::string plugin = device_plugin(config.device);
  const std::string dir = plugins_dir(config);
  if (plugin != "any" && !std::filesystem::exists(std::filesystem::path(dir) / (plugin + ".so")))
    throw AcquisitionError(Kind::PluginMissing, "eegdev plugin \"" + plugin + "\" is not installed (no " + plugin +
                                                    ".so in " + dir + "; biosemi, tobiia and datafile come with "
                                                    "Debian's eegdev-plugins-free)");
  if (!config.plugins_dir.empty()) setenv("EEGDEV_PLUGINS_DIR", config.plugins_dir.c_str(), 1);

  std::unique_ptr<Acquisition> a(new Acquisition());
  a->config_ = config;
  errno = 0;
  a->dev_ = egd_open(config.device.c_str());
  if (!a->dev_) {
    const int err = errno;
    const std::string why = err ? std::strerror(err) : "eegdev gave no reason";
    if (err == ENOSYS)
      throw AcquisitionError(Kind::PluginMissing, "eegdev plugin \"" + plugin + "\" could not be loaded from " + dir +
                                                      " (device string \"" + config.device + "\")");
    if (err == EINVAL)
      throw AcquisitionError(Kind::BadConfig, "device string \"" + config.device + "\": an option " + plugin +
                                                  " does not accept (" + why + ")");
    throw AcquisitionError(Kind::DeviceMissing, "cannot open device \"" + config.device + "\": " + why +
                                                    (err == ENODEV && plugin == "datafile"
                                                         ? " (the file is missing or not a GDF/BDF/EDF file)"
                                                         : ""));
  }

  a->rate_ = egd_get_cap(a->dev_, EGD_CAP_FS, nullptr);
  const char* text = nullptr;
  if (egd_get_cap(a->dev_, EGD_CAP_DEVTYPE, &text) >= 0 && text) a->device_type_ = text;
  if (egd_get_cap(a->dev_, EGD_CAP_DEVID, &text) >= 0 && text) a->device_id_ = text;
  if (a->rate_ <= 0)
    throw AcquisitionError(Kind::DeviceMissing, "device \"" + config.device + "\" reports no sampling rate");

  // The device's sensor types, in its order.
  const int* types = nullptr;
  const int n_types = egd_get_cap(a->dev_, EGD_CAP_TYPELIST, &types);
  const int trigger = egd_sensor_type("trigger");
  std::vector<ChannelGroup> groups = config.groups;
  if (groups.empty())
    for (int t = 0; t < n_types; ++t)
      if (types[t] != trigger) groups.push_back({egd_sensor_name(types[t]), 0, -1});

  std::vector<grpconf> grp;
  std::ostringstream have;
  for (int t = 0; t < n_types; ++t)
    have << (t ? ", " : "") << egd_sensor_name(types[t]) << " " << egd_get_numch(a->dev_, types[t]);
  int offset = 0;
  for (const ChannelGroup& g : groups) {
    const int stype = sensor_type_of(g.type);
    const int n_type = stype < 0 ? 0 : egd_get_numch(a->dev_, stype);
    if (stype < 0 || stype == trigger || n_type <= 0)
      throw AcquisitionError(Kind::ChannelMismatch, "channel group type \"" + g.type + "\" is not a data type of \"" +
                                                        config.device + "\" (it has " + have.str() + ")");
    const int count = g.count < 0 ? n_type - g.first : g.count;
    if (count <= 0 || g.first + count > n_type)
      throw AcquisitionError(Kind::ChannelMismatch, "channel group " + g.type + ":" + std::to_string(g.first) + ":" +
                                                        std::to_string(count) + " is beyond the device's " +
                                                        std::to_string(n_type) + " " + g.type + " channels (" +
                                                        config.device + " has " + have.str() + ")");
    for (int i = 0; i < count; ++i) {
      char label[64] = {0}, unit[64] = {0};
      double mm[2] = {0, 0};
      egd_channel_info(a->dev_, stype, static_cast<unsigned>(g.first + i), EGD_LABEL, label, EGD_UNIT, unit, EGD_MM_D,
                       mm, EGD_EOL);
      Channel ch;
      ch.label = label;
      ch.kind = kind_of(stype, ch.label);
      const double f = microvolts_per_unit(unit);
      a->scale_.push_back(f > 0 ? f : 1.0);
      ch.unit = f > 0 ? "uV" : common::trim(unit);
      ch.physical_min = mm[0] * (f > 0 ? f : 1.0);
      ch.physical_max = mm[1] * (f > 0 ? f : 1.0);
      a->channels_.push_back(ch);
    }
    grp.push_back({stype, static_cast<unsigned>(g.first), static_cast<unsigned>(count), 0,
                   static_cast<unsigned>(offset * sizeof(float)), EGD_FLOAT});
    offset += count;
  }
  const int n = offset;
  if (n == 0) throw AcquisitionError(Kind::ChannelMismatch, "device \"" + config.device + "\" has no data channels");
  if (config.expected_channels > 0 && n != config.expected_channels)
    throw AcquisitionError(Kind::ChannelMismatch, "device \"" + config.device + "\" gives " + std::to_string(n) +
                                                      " channels, " + std::to_string(config.expected_channels) +
                                                      " expected (it has " + have.str() + ")");
  a->has_trigger_ = egd_get_numch(a->dev_, trigger) > 0;
  if (a->has_trigger_) grp.push_back({trigger, 0, 1, 1, 0, EGD_INT32});
  const std::size_t strides[2] = {n * sizeof(float), sizeof(std::int32_t)};
  if (egd_acq_setup(a->dev_, a->has_trigger_ ? 2 : 1, strides, static_cast<unsigned>(grp.size()), grp.data()) != 0)
    throw AcquisitionError(Kind::ChannelMismatch, "device \"" + config.device +
                                                      "\" refused the channel groups: " + std::strerror(errno));
  a->raw_.resize(static_cast<std::size_t>(config.chunk_size) * n);
  a->trig_.resize(static_cast<std::size_t>(config.chunk_size));
  return a;
}

Acquisition::~Acquisition() {
  if (dev_) {
    if (running_) egd_stop(dev_);
    egd_close(dev_);
  }
}

std::vector<std::string> Acquisition::labels() const {
  std::vector<std::string> out;
  for (const Channel& c : channels_) out.push_back(c.label);
  return out;
}

std::string Acquisition::summary() const {
  std::ostringstream s;
  s << (device_type_.empty() ? "device" : device_type_) << " " << device_id_ << ", " << rate_ << " Hz, "
    << channels_.size() << " channels (" << (channels_.empty() ? "" : channels_.front().label) << " .. "
    << (channels_.empty() ? "" : channels_.back().label) << "), " << (has_trigger_ ? "trigger channel" : "no trigger");
  return s.str();
}

void Acquisition::start() {
  if (running_) return;
  samples_read_ = 0;
  last_trigger_ = 0;
  start_ns_ = steady_ns();
  if (egd_start(dev_) != 0)
    throw AcquisitionError(Kind::DeviceLost, "cannot start \"" + config_.device + "\": " + std::strerror(errno));
  running_ = true;
}

void Acquisition::stop() {
  if (!running_) return;
  egd_stop(dev_);
  running_ = false;
}

bool Acquisition::read(AcquiredChunk& out) {
  const int n = static_cast<int>(channels_.size());
  const std::size_t want = static_cast<std::size_t>(config_.chunk_size);
  errno = 0;
  const ssize_t got = has_trigger_ ? egd_get_data(dev_, want, raw_.data(), trig_.data())
                                   : egd_get_data(dev_, want, raw_.data());
  const int err = errno;
  if (got <= 0) {
    if (err == ENOMEM) {
      const double elapsed = static_cast<double>(steady_ns() - start_ns_) * 1e-9;
      const auto due = static_cast<std::int64_t>(elapsed * rate_);
      throw AcquisitionError(Kind::Overrun, "sample overrun on \"" + config_.device + "\": eegdev's 10 s buffer filled; " +
                                                std::to_string(samples_read_) + " samples read, about " +
                                                std::to_string(due > samples_read_ ? due - samples_read_ : 0) +
                                                " lost (" + std::to_string(elapsed) + " s since start)");
    }
    if (err == EAGAIN && device_type_ == "Data file") return false;  // the plugin's end of file
    if (got == 0 && err == 0) return false;                           // acquisition stopped
    throw AcquisitionError(Kind::DeviceLost, "device \"" + config_.device + "\" lost after " +
                                                 std::to_string(samples_read_) + " samples: " +
                                                 (err ? std::strerror(err) : "no reason given"));
  }
  out.first_sample = samples_read_;
  out.n_samples = static_cast<int>(got);
  out.n_channels = n;
  out.data.resize(static_cast<std::size_t>(got) * n);
  for (ssize_t r = 0; r < got; ++r)
    for (int k = 0; k < n; ++k) {
      const std::size_t i = static_cast<std::size_t>(r) * n + k;
      out.data[i] = static_cast<float>(raw_[i] * scale_[k]);
    }
  out.events.clear();
  if (has_trigger_)
    for (ssize_t r = 0; r < got; ++r) {
      const std::uint32_t v = static_cast<std::uint32_t>(trig_[r]) & config_.trigger_mask;
      if (v != last_trigger_ && v != 0) {
        Event e;
        e.code = static_cast<std::uint16_t>(v);
        e.sample = samples_read_ + r;
        out.events.push_back(e);
      }
      last_trigger_ = v;
    }
  samples_read_ += got;
  const ssize_t left = egd_get_available(dev_);
  out.backlog = left > 0 ? left : 0;
  return true;
}

SampleClock::SampleClock(double rate) : rate_(rate) {
  if (!(rate > 0)) throw AcquisitionError(Kind::BadConfig, "sample clock rate " + std::to_string(rate) + " (want > 0)");
}

void SampleClock::start(std::int64_t t_ns) {
  t0_ = t_ns;
  corrections_ = 0;
}

void SampleClock::observe(std::int64_t end, std::int64_t receive_ns) {
  const std::int64_t bound = receive_ns - static_cast<std::int64_t>(std::llround(static_cast<double>(end) * 1e9 / rate_));
  if (bound < t0_) {
    t0_ = bound;
    ++corrections_;
  }
}

std::int64_t SampleClock::stamp_ns(std::int64_t sample) const {
  return t0_ + static_cast<std::int64_t>(std::llround(static_cast<double>(sample) * 1e9 / rate_));
}

}  // namespace bla::eeg
