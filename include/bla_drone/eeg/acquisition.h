// Live EEG from an acquisition device through eegdev (Debian `libeegdev-dev`; plugins in
// `eegdev-plugins-free`: `biosemi` (ActiveTwo over USB), `tobiia` (TOBI interface A over
// the network) and `datafile` (any file xdffileio reads -- GDF 1/2, BDF, EDF -- played as a
// device in real time)). The core of the `eeg_acquisition` node, with no ROS in it.
//
// A device string is eegdev's: `plugin[|option|value]...`, e.g. `datafile|path|/data/A01E.gdf`,
// `biosemi|numch|64`, `tobiia|host|10.0.0.2|port|38500`. Acquisition::open checks it, opens
// the device, reads its channel groups (eegdev sensor types "eeg", "undefined" (alias "sensor"), "trigger"), labels,
// units and rate, and sets up the transfer of the selected groups as float plus the trigger
// channel as int32. read() blocks for one chunk.
//
// What the datafile plugin delivers (eegdev 0.2, checked on Debian 12): each file channel is
// typed by its label -- "eeg" when it looks like an electrode (Fz, C3, POz, A1, EEG-1, ...),
// "trigger" when it is named status/trigger/trig..., "undefined" otherwise (EOG-left) -- and
// played in physical units (the file's unit, e.g. uV), four samples at a time on the
// file's rate from the moment acquisition starts. The file's event table (GDF) or
// annotations (EDF+) are NOT delivered: only a trigger channel carries events. At the end of
// the file the plugin reports EAGAIN; read() turns that into the end of the stream.
//
// Triggers: every change of the (masked) trigger value to a non-zero value is an Event at
// that sample with code = the new value (a BioSemi Status word keeps its low 16 bits, the
// trigger inputs; a file's trigger channel holds the event code while the event lasts).
//
// Units: channels whose unit is a voltage (V, mV, uV, µV, nV) are converted to microvolts;
// others keep their unit (Channel::unit says which).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "bla_drone/eeg/recording.h"

struct eegdev;

namespace bla::eeg {

// Every acquisition failure; what() is one line naming the device string, plugin, file or
// parameter at fault, and for a lost stretch the counts (samples read, samples lost).
class AcquisitionError : public EegError {
 public:
  enum class Kind {
    BadConfig,       // malformed device string, chunk size, group spec
    PluginMissing,   // no such eegdev plugin installed
    DeviceMissing,   // the plugin found no device (file missing, USB not connected, refused)
    ChannelMismatch, // the device's channels are not what the configuration expects
    Overrun,         // eegdev's ring buffer (10 s) filled: samples were lost
    DeviceLost,      // connection or synchronisation lost mid-stream
  };
  AcquisitionError(Kind kind, const std::string& what) : EegError(what), kind_(kind) {}
  Kind kind() const { return kind_; }

 private:
  Kind kind_;
};

// One group of consecutive channels of a sensor type: "eeg" (all), "sensor:0:3" (type,
// first index, count). eegdev 0.2 calls the type of non-EEG data channels (EOG, EXG)
// "undefined"; "sensor" means the same.
struct ChannelGroup {
  std::string type;   // eegdev sensor type name: "eeg", "sensor", ...
  int first = 0;
  int count = -1;     // -1 = to the last channel of the type
};
// "eeg,sensor" / "eeg:0:22, sensor:0:3" -> groups. Throws AcquisitionError (BadConfig).
std::vector<ChannelGroup> parse_channel_groups(const std::string& text);

struct AcquisitionConfig {
  std::string device;                 // eegdev device string (required)
  std::vector<ChannelGroup> groups;   // empty = every non-trigger channel, types in device order
  int chunk_size = 10;                // samples per read()
  int expected_channels = 0;          // > 0: the selection must have exactly this many channels
  std::uint32_t trigger_mask = 0xFFFF;
  std::string plugins_dir;            // "" = $EEGDEV_PLUGINS_DIR or eegdev's own folder
};

// Checks the syntax `plugin[|option|value]...` (non-empty plugin and option names, an even
// count of fields after the plugin) and returns the plugin name. eegdev itself only prints
// "error: syntax error" and fails without errno. Throws AcquisitionError (BadConfig).
std::string device_plugin(const std::string& device);

// Microvolts per unit of a voltage unit text ("uV" 1, "mV" 1000, "V" 1e6, "nV" 1e-3, "µV"),
// 0 for anything else.
double microvolts_per_unit(const std::string& unit);

// One chunk as read: `data` (n_samples, n_channels) row-major, microvolts for voltages;
// events whose sample lies in [first_sample, first_sample + n_samples).
struct AcquiredChunk {
  std::int64_t first_sample = 0;  // samples acquired before this chunk since start()
  int n_samples = 0;
  int n_channels = 0;
  std::vector<float> data;
  std::vector<Event> events;
  std::int64_t backlog = 0;       // samples still buffered in eegdev after this read
};

class Acquisition {
 public:
  // Opens the device. Throws AcquisitionError: BadConfig, PluginMissing (names the plugin and
  // the folder searched), DeviceMissing (names the device string and eegdev's reason),
  // ChannelMismatch (a group beyond the device's channels, or expected_channels not met).
  static std::unique_ptr<Acquisition> open(const AcquisitionConfig& config);
  ~Acquisition();
  Acquisition(const Acquisition&) = delete;
  Acquisition& operator=(const Acquisition&) = delete;

  double sample_rate() const { return rate_; }
  const std::vector<Channel>& channels() const { return channels_; }  // the selection, in column order
  std::vector<std::string> labels() const;
  bool has_trigger() const { return has_trigger_; }
  const std::string& device_type() const { return device_type_; }  // "Data file", "Biosemi ActiveTwo"...
  const std::string& device_id() const { return device_id_; }      // the file path, serial...
  std::string summary() const;  // one line: type, id, rate, channels, trigger

  // Starts buffering samples (eegdev's ring buffer holds 10 s).
  void start();
  // Blocks until chunk_size samples are there; the last chunk of a file may be shorter.
  // Returns false at the end of a datafile stream (nothing left). Throws AcquisitionError:
  // Overrun (with the samples read and the ones lost by then), DeviceLost.
  bool read(AcquiredChunk& out);
  void stop();
  std::int64_t samples_read() const { return samples_read_; }

 private:
  Acquisition() = default;

  AcquisitionConfig config_;
  ::eegdev* dev_ = nullptr;
  double rate_ = 0;
  std::vector<Channel> channels_;
  std::vector<double> scale_;       // per column: microvolts per device unit (1 when not a voltage)
  bool has_trigger_ = false;
  std::string device_type_, device_id_;
  bool running_ = false;
  std::int64_t samples_read_ = 0;
  std::int64_t start_ns_ = 0;       // steady clock at start(), for the overrun count
  std::uint32_t last_trigger_ = 0;
  std::vector<float> raw_;
  std::vector<std::int32_t> trig_;
};

// Acquisition time of each sample from the device's sample count: t(s) = t0 + s / rate, with
// t0 the host time at start(). A chunk [s, e) received at host time r proves sample e-1
// existed by r, so t0 <= r - e / rate; should a chunk ever arrive earlier than the mapping
// allows (the device started before start() was stamped), t0 moves down to that bound and
// stays there: the mapping only ever moves back, never jitters with receive times.
class SampleClock {
 public:
  explicit SampleClock(double rate);
  void start(std::int64_t t_ns);
  // A chunk ending before sample `end` (exclusive) was received at `receive_ns`.
  void observe(std::int64_t end, std::int64_t receive_ns);
  std::int64_t stamp_ns(std::int64_t sample) const;
  std::int64_t t0_ns() const { return t0_; }
  int corrections() const { return corrections_; }

 private:
  double rate_;
  std::int64_t t0_ = 0;
  int corrections_ = 0;
};

}  // namespace bla::eeg
