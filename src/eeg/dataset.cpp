#include "bla_drone/eeg/dataset.h"

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/trials.h"

namespace fs = std::filesystem;

namespace bla::eeg {

namespace {

// The standard window widened by `context` samples on each side.
SampleMatrix widened_window(const Recording& rec, const Trial& t, double context_seconds) {
  const long context = std::lround(context_seconds * rec.sample_rate);
  try {
    return trial_window(rec, t, 2.5 - context_seconds, 3.5 + 2 * context_seconds);
  } catch (const EegError&) {
    const SampleMatrix w = trial_window(rec, t);  // (875, 22)
    SampleMatrix out(w.rows() + 2 * context, w.cols());
    for (long i = 0; i < out.rows(); ++i)
      out.row(i) = w.row(std::clamp<long>(i - context, 0, static_cast<long>(w.rows()) - 1));
    return out;
  }
}

}  // namespace

std::string SessionFiles::path(int subject, char session) const {
  if (!train_file.empty()) return session == 'T' ? train_file : test_file;
  const std::string stem = "A0" + std::to_string(subject) + session;
  std::string p = (fs::path(dir) / (stem + ".gdf")).string();
  if (!fs::exists(p)) p = (fs::path(dir) / (stem + ".mat")).string();
  if (!fs::exists(p)) throw EegError("no " + stem + ".gdf or " + stem + ".mat in " + dir);
  return p;
}

SessionWindows load_session_windows(const SessionFiles& files, int subject, char session, double context_seconds) {
  const std::string path = files.path(subject, session);
  if (path.empty())
    throw EegError(std::string("no ") + (session == 'T' ? "training" : "test") + " session file given");
  const Recording rec = read_recording(path);
  std::vector<int> true_labels;
  if (session == 'E') {
    const fs::path labels = fs::path(path).parent_path() / "true_labels" / (fs::path(path).stem().string() + ".mat");
    if (fs::exists(labels)) true_labels = read_true_labels(labels.string());
  }
  return session_windows(rec, subject, session, true_labels, path, context_seconds);
}

SessionWindows load_session_windows(const std::string& dir, int subject, char session, double context_seconds) {
  SessionFiles files;
  files.dir = dir;
  return load_session_windows(files, subject, session, context_seconds);
}

SessionWindows session_windows(const Recording& rec, int subject, char session, const std::vector<int>& true_labels,
                               const std::string& where, double context_seconds) {
  TrialOptions options;
  options.true_labels = true_labels;
  SessionWindows out;
  out.subject = subject;
  out.session = session;
  out.path = where;
  // The cue window's last sample: 2.5 s + 3.5 s after the trial start, minus one.
  const auto end_offset = static_cast<std::int64_t>(std::llround(6.0 * rec.sample_rate)) - 1;
  for (const auto& t : extract_trials(rec, options)) {
    if (t.label < 0) continue;
    out.windows.push_back(context_seconds > 0 ? widened_window(rec, t, context_seconds) : trial_window(rec, t));
    out.labels.push_back(t.label);
    out.trial_index.push_back(t.index_in_session);
    out.window_end_sample.push_back(t.start_sample + end_offset);
  }
  if (out.windows.empty())
    throw EegError(where + ": no labelled trials (is the true-label file missing?)");
  return out;
}

}  // namespace bla::eeg
