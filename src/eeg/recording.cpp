#include "bla_drone/eeg/recording.h"

#include <algorithm>
#include <cctype>

#include "bla_drone/common/strings.h"

namespace bla::eeg {

const char* to_string(ChannelKind kind) {
  switch (kind) {
    case ChannelKind::Eeg: return "EEG";
    case ChannelKind::Eog: return "EOG";
    case ChannelKind::Other: return "other";
  }
  return "other";
}

std::string normalize_label(const std::string& label) {
  std::string out;
  for (unsigned char c : label) {
    if (std::isalnum(c)) out.push_back(static_cast<char>(std::tolower(c)));
  }
  // "EEG-C3" / "EEG C3" -> "c3"; keep a bare "eeg" (unlikely, but not empty).
  for (const char* prefix : {"eeg", "eog"}) {
    if (out.size() > 3 && out.compare(0, 3, prefix) == 0) {
      // Only strip "eog" when something electrode-like remains ("EOG-left" stays "eogleft").
      if (std::string(prefix) == "eog") break;
      out.erase(0, 3);
      break;
    }
  }
  return out;
}

ChannelKind kind_from_label(const std::string& label) {
  const std::string lower = bla::common::lower_ascii(label);
  auto has = [&](const char* s) { return lower.find(s) != std::string::npos; };
  if (has("eog") || has("heog") || has("veog")) return ChannelKind::Eog;
  if (has("ecg") || has("ekg") || has("emg") || has("status") || has("trigger") ||
      has("event") || has("annotation") || has("resp") || has("stim"))
    return ChannelKind::Other;
  return ChannelKind::Eeg;
}

int Recording::find_channel(const std::string& label) const {
  for (int i = 0; i < n_channels(); ++i)
    if (channels[i].label == label) return i;
  const std::string wanted = normalize_label(label);
  for (int i = 0; i < n_channels(); ++i)
    if (normalize_label(channels[i].label) == wanted) return i;
  return -1;
}

void Recording::validate() const {
  const std::string where = source.empty() ? std::string("recording") : source;
  if (!(sample_rate > 0))
    throw EegError(where + ": sample rate must be positive, got " + std::to_string(sample_rate));
  if (samples.cols() != static_cast<Eigen::Index>(channels.size()))
    throw EegError(where + ": " + std::to_string(channels.size()) + " channel labels but " +
                   std::to_string(samples.cols()) + " sample columns");
  for (const Event& e : events)
    if (e.sample < 0 || e.sample > n_samples())
      throw EegError(where + ": event " + std::to_string(e.code) + " at sample " +
                     std::to_string(e.sample) + " lies outside the " +
                     std::to_string(n_samples()) + " samples");
}

}  // namespace bla::eeg
