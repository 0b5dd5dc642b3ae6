#include "bla_drone/eeg/replay.h"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <ctime>
#include <filesystem>
#include <iomanip>
#include <sstream>

#include "bla_drone/common/strings.h"
#include "bla_drone/eeg/bci_iv_2a.h"
#include "bla_drone/eeg/io.h"
#include "bla_drone/eeg/synthetic.h"

namespace bla::eeg {

using bla::common::join;
using bla::common::lower_ascii;
using bla::common::split;
using bla::common::trim;

namespace {

std::string format_number(double v) {
  std::ostringstream out;
  out << std::setprecision(6) << v;
  return out.str();
}

}  // namespace

// ---------------------------------------------------------------------------- source

ReplaySource ReplaySource::parse(const std::string& raw) {
  const std::string text = trim(raw);
  if (text.empty()) throw ReplayError("empty source: give a file path or synthetic:A01T");
  static const std::string kPrefix = "synthetic:";
  if (text.compare(0, kPrefix.size(), kPrefix) != 0) {
    ReplaySource s;
    s.kind = Kind::File;
    s.path = text;
    return s;
  }
  const std::string name = text.substr(kPrefix.size());
  const auto bad = [&]() {
    return ReplayError("bad synthetic source '" + text +
                       "': expected synthetic:A0<subject 1-9><session T|E>, e.g. synthetic:A01T "
                       "or synthetic:1E");
  };
  std::size_t i = 0;
  if (i < name.size() && (name[i] == 'A' || name[i] == 'a')) ++i;
  const std::size_t digits_begin = i;
  while (i < name.size() && std::isdigit(static_cast<unsigned char>(name[i]))) ++i;
  if (i == digits_begin || i - digits_begin > 3) throw bad();
  const int subject = std::stoi(name.substr(digits_begin, i - digits_begin));
  if (subject < 1 || subject > 9) throw bad();
  char session = 'T';
  if (i < name.size()) {
    session = static_cast<char>(std::toupper(static_cast<unsigned char>(name[i])));
    if (session != 'T' && session != 'E') throw bad();
    ++i;
  }
  if (i != name.size()) throw bad();
  ReplaySource s;
  s.kind = Kind::Synthetic;
  s.subject = subject;
  s.session = session;
  return s;
}

std::string ReplaySource::describe() const {
  if (kind == Kind::File) return path;
  return "synthetic:A0" + std::to_string(subject) + session;
}

int attach_true_labels(Recording& rec, const std::vector<int>& labels, const std::string& where) {
  std::vector<Event*> unknown;
  for (Event& e : rec.events)
    if (e.code == bci2a::code::kCueUnknown) unknown.push_back(&e);
  if (unknown.size() != labels.size())
    throw ReplayError(where + ": " + std::to_string(labels.size()) + " true labels for " +
                      std::to_string(unknown.size()) + " unknown cues (783) in " + rec.source);
  for (std::size_t i = 0; i < labels.size(); ++i) {
    if (labels[i] < 1 || labels[i] > 4)
      throw ReplayError(where + ": label " + std::to_string(labels[i]) + " of trial " + std::to_string(i + 1) +
                        " is not a class 1..4");
    unknown[i]->code = static_cast<std::uint16_t>(bci2a::code::kTrialStart + labels[i]);  // 769..772
  }
  return static_cast<int>(labels.size());
}

namespace {

// true_labels/<stem>.mat beside the file (the BNCI layout), if it is there.
std::string labels_beside(const std::string& path) {
  const std::filesystem::path p(path);
  const auto candidate = p.parent_path() / "true_labels" / (p.stem().string() + ".mat");
  std::error_code ec;
  return std::filesystem::is_regular_file(candidate, ec) ? candidate.string() : std::string();
}

}  // namespace

Recording load_source(const ReplaySource& source, std::uint64_t seed, const std::string& true_labels) {
  const bool none = true_labels == "none" || true_labels.empty();
  const bool automatic = true_labels == "auto";
  if (source.kind == ReplaySource::Kind::Synthetic) {
    SyntheticOptions options;
    options.seed = seed;
    if (source.subject == 4 && source.session == 'T') options.n_eog_runs = 1;
    std::vector<int> labels;
    Recording rec = synthesize_session(source.subject, source.session, options, &labels);
    if (!none && source.session == 'E') {
      if (!automatic) labels = read_true_labels(true_labels);
      attach_true_labels(rec, labels, automatic ? rec.source + " (its generator's labels)" : true_labels);
    }
    return rec;
  }
  Recording rec = load_source(source, seed);
  const std::string labels_path = none ? std::string() : automatic ? labels_beside(source.path) : true_labels;
  if (!labels_path.empty()) {
    bool has_unknown = false;
    for (const Event& e : rec.events) has_unknown = has_unknown || e.code == bci2a::code::kCueUnknown;
    // "auto" attaches only where the cues are unknown; an explicit file must fit.
    if (has_unknown || !automatic) attach_true_labels(rec, read_true_labels(labels_path), labels_path);
  }
  return rec;
}

Recording load_source(const ReplaySource& source, std::uint64_t seed) {
  if (source.kind == ReplaySource::Kind::Synthetic) {
    SyntheticOptions options;
    options.seed = seed;
    if (source.subject == 4 && source.session == 'T') options.n_eog_runs = 1;
    return synthesize_session(source.subject, source.session, options);
  }
  std::error_code ec;
  const std::filesystem::path path(source.path);
  if (!std::filesystem::exists(path, ec)) throw ReplayError("source file not found: " + source.path);
  if (std::filesystem::is_directory(path, ec))
    throw ReplayError("source is a directory, not a recording: " + source.path);
  Recording rec = read_recording(source.path);
  // A reader that accepts a file with no signal would otherwise give a replay of nothing.
  if (rec.n_channels() == 0 || rec.n_samples() == 0)
    throw ReplayError(source.path + ": no EEG samples in the file (" +
                      std::to_string(rec.n_channels()) + " channels, " +
                      std::to_string(rec.n_samples()) + " samples)");
  rec.validate();
  return rec;
}

double parse_speed(const std::string& raw) {
  std::string text = trim(raw);
  if (lower_ascii(text) == "max") return 0.0;
  double v = 0;
  std::size_t used = 0;
  try {
    v = std::stod(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used == 0 || used != text.size())
    throw ReplayError("speed must be a number >= 0 or \"max\", got '" + raw + "'");
  if (!std::isfinite(v) || v < 0)
    throw ReplayError("speed must be >= 0 (0 or \"max\" = as fast as possible), got " + text);
  return v;
}

std::vector<std::string> split_channel_list(const std::string& text) { return split(text, ','); }

std::vector<int> resolve_channels(const Recording& rec, const std::vector<std::string>& labels) {
  std::vector<int> columns;
  if (labels.empty()) {
    for (int c = 0; c < rec.n_channels(); ++c) columns.push_back(c);
    return columns;
  }
  std::vector<std::string> missing;
  for (const std::string& label : labels) {
    const int c = rec.find_channel(label);
    if (c < 0)
      missing.push_back(label);
    else
      columns.push_back(c);
  }
  if (!missing.empty()) {
    std::vector<std::string> have;
    for (const Channel& ch : rec.channels) have.push_back(ch.label);
    throw ReplayError(std::string(missing.size() == 1 ? "unknown channel " : "unknown channels ") +
                      join(missing, ", ") + " (the recording has " + join(have, ", ") + ")");
  }
  return columns;
}

// ---------------------------------------------------------------------------- chunker

Chunker::Chunker(const Recording& rec, ChunkerOptions options)
    : rec_(rec), options_(std::move(options)) {
  if (options_.chunk_size < 1)
    throw ReplayError("chunk_size must be >= 1, got " + std::to_string(options_.chunk_size));
  if (rec_.n_samples() == 0) throw ReplayError(rec_.source + ": the recording has no samples");
  if (options_.start_sample < 0 || options_.start_sample >= rec_.n_samples())
    throw ReplayError("start sample " + std::to_string(options_.start_sample) +
                      " is outside the recording's " + std::to_string(rec_.n_samples()) +
                      " samples");
  columns_ = options_.columns;
  if (columns_.empty())
    for (int c = 0; c < rec_.n_channels(); ++c) columns_.push_back(c);
  for (std::size_t i = 0; i < columns_.size(); ++i) {
    if (columns_[i] < 0 || columns_[i] >= rec_.samples.cols())
      throw ReplayError("channel column " + std::to_string(columns_[i]) + " is outside the " +
                        std::to_string(rec_.samples.cols()) + " columns of the recording");
    if (columns_[i] != static_cast<int>(i)) identity_columns_ = false;
  }
  if (static_cast<Eigen::Index>(columns_.size()) != rec_.samples.cols()) identity_columns_ = false;
  if (!identity_columns_) gather_.resize(options_.chunk_size, static_cast<Eigen::Index>(columns_.size()));
  events_ = rec_.events;
  std::stable_sort(events_.begin(), events_.end(),
                   [](const Event& a, const Event& b) { return a.sample < b.sample; });
  next_row_ = options_.start_sample;
  const auto skip_to = [this](std::int64_t row) {
    return static_cast<std::size_t>(
        std::lower_bound(events_.begin(), events_.end(), row,
                         [](const Event& e, std::int64_t r) { return e.sample < r; }) -
        events_.begin());
  };
  next_event_ = skip_to(next_row_);
}

bool Chunker::next(ChunkView& out) {
  if (done_) return false;
  const std::int64_t total = rec_.n_samples();
  const std::int64_t first = next_row_;
  const int n = static_cast<int>(std::min<std::int64_t>(options_.chunk_size, total - first));
  const Eigen::Index cols = rec_.samples.cols();

  out.first_sample = first;
  out.stream_sample = stream_;
  out.n_samples = n;
  out.n_channels = static_cast<int>(columns_.size());
  if (identity_columns_) {
    out.data = rec_.samples.data() + first * cols;
  } else {
    // Only this chunk's rows are gathered, into a buffer sized once in the constructor.
    for (int r = 0; r < n; ++r) {
      const float* src = rec_.samples.data() + (first + r) * cols;
      float* dst = gather_.data() + static_cast<Eigen::Index>(r) * gather_.cols();
      for (std::size_t c = 0; c < columns_.size(); ++c) dst[c] = src[columns_[c]];
    }
    out.data = gather_.data();
  }

  const bool ends_pass = first + n >= total;
  std::size_t end_event = next_event_;
  if (ends_pass) {
    // Events at (or, from a lax reader, past) the end sample still belong to this pass.
    end_event = events_.size();
  } else {
    while (end_event < events_.size() && events_[end_event].sample < first + n) ++end_event;
  }
  out.events = events_.data() + next_event_;
  out.n_events = end_event - next_event_;
  out.pass = pass_;
  out.ends_pass = ends_pass;

  stream_ += n;
  next_row_ = first + n;
  next_event_ = end_event;
  if (ends_pass) {
    if (options_.loop) {
      ++pass_;
      next_row_ = options_.start_sample;
      next_event_ = static_cast<std::size_t>(
          std::lower_bound(events_.begin(), events_.end(), next_row_,
                           [](const Event& e, std::int64_t r) { return e.sample < r; }) -
          events_.begin());
    } else {
      done_ = true;
    }
  }
  return true;
}

// ---------------------------------------------------------------------------- quality

QualityScanner::QualityScanner(std::vector<std::string> labels, double sample_rate,
                               QualityOptions options)
    : labels_(std::move(labels)), rate_(sample_rate) {
  if (!(sample_rate > 0) || !std::isfinite(sample_rate))
    throw ReplayError("quality scan: sample rate must be positive, got " + format_number(sample_rate));
  if (!(options.flat_seconds > 0))
    throw ReplayError("quality scan: flat_seconds must be > 0, got " + format_number(options.flat_seconds));
  if (!(options.nan_seconds >= 0))
    throw ReplayError("quality scan: nan_seconds must be >= 0, got " + format_number(options.nan_seconds));
  if (!(options.max_report_seconds >= options.flat_seconds) ||
      !(options.max_report_seconds >= options.nan_seconds))
    throw ReplayError("quality scan: max_report_seconds (" + format_number(options.max_report_seconds) +
                      ") must be >= flat_seconds and nan_seconds");
  flat_samples_ = std::max<std::int64_t>(2, std::llround(std::ceil(options.flat_seconds * rate_ - 1e-9)));
  nan_samples_ = std::max<std::int64_t>(1, std::llround(std::ceil(options.nan_seconds * rate_ - 1e-9)));
  max_report_samples_ = std::max<std::int64_t>(
      std::max(flat_samples_, nan_samples_), std::llround(options.max_report_seconds * rate_));
  runs_.resize(labels_.size());
}

void QualityScanner::close(int column, std::int64_t end_row, std::vector<Closed>& closed) {
  Run& run = runs_[column];
  const std::int64_t length = end_row - run.start;
  if (run.state == Run::State::NonFinite) {
    if (length >= nan_samples_ || (run.continued && length > 0))
      closed.push_back({QualityWarning::Kind::NonFinite, run.start, run.stream_start, length, column});
  } else if (run.state == Run::State::Equal) {
    if (length >= flat_samples_ || (run.continued && length > 0))
      closed.push_back({QualityWarning::Kind::Flat, run.start, run.stream_start, length, column});
  }
  run.state = Run::State::None;
  run.continued = false;
}

void QualityScanner::emit(std::vector<Closed>& closed, std::vector<QualityWarning>& out) const {
  if (closed.empty()) return;
  // Runs that share kind, start and length are one finding on several channels.
  std::sort(closed.begin(), closed.end(), [](const Closed& a, const Closed& b) {
    if (a.start != b.start) return a.start < b.start;
    if (a.kind != b.kind) return a.kind < b.kind;
    if (a.length != b.length) return a.length < b.length;
    return a.column < b.column;
  });
  for (std::size_t i = 0; i < closed.size();) {
    std::size_t j = i;
    QualityWarning w;
    w.kind = closed[i].kind;
    w.sample = closed[i].start;
    w.stream_sample = closed[i].stream_start;
    w.n_samples = closed[i].length;
    std::vector<std::string> names;
    while (j < closed.size() && closed[j].kind == w.kind && closed[j].start == w.sample &&
           closed[j].length == w.n_samples) {
      w.columns.push_back(closed[j].column);
      names.push_back(labels_[closed[j].column]);
      ++j;
    }
    w.label = std::string(w.kind == QualityWarning::Kind::NonFinite ? "nan_burst " : "flat_line ") +
              join(names, ",");
    out.push_back(std::move(w));
    i = j;
  }
  closed.clear();
}

void QualityScanner::scan(const ChunkView& chunk, std::vector<QualityWarning>& out) {
  if (chunk.n_channels != static_cast<int>(runs_.size()))
    throw ReplayError("quality scan: chunk has " + std::to_string(chunk.n_channels) +
                      " channels, the scanner " + std::to_string(runs_.size()));
  // A jump in the rows (not announced by ends_pass) means the data do not continue: a run
  // must not be stitched across it.
  if (expected_row_ >= 0 && chunk.first_sample != expected_row_) {
    for (std::size_t c = 0; c < runs_.size(); ++c) close(static_cast<int>(c), expected_row_, closed_);
  }
  const int n_ch = chunk.n_channels;
  for (int r = 0; r < chunk.n_samples; ++r) {
    const std::int64_t row = chunk.first_sample + r;
    const std::int64_t stream_row = chunk.stream_sample + r;
    const float* x = chunk.data + static_cast<std::size_t>(r) * n_ch;
    for (int c = 0; c < n_ch; ++c) {
      Run& run = runs_[c];
      const float v = x[c];
      if (!std::isfinite(v)) {
        if (run.state != Run::State::NonFinite) {
          if (run.state != Run::State::None) close(c, row, closed_);
          run.state = Run::State::NonFinite;
          run.start = row;
          run.stream_start = stream_row;
        }
      } else if (run.state != Run::State::Equal || v != run.value) {
        // The common case, a value unlike the last of a short run, skips close().
        if (run.state == Run::State::NonFinite || run.continued || row - run.start >= flat_samples_)
          close(c, row, closed_);
        run.state = Run::State::Equal;
        run.start = row;
        run.stream_start = stream_row;
        run.value = v;
      }
      const std::int64_t length = row + 1 - run.start;
      if (length >= max_report_samples_) {
        // Long enough to be certain (max_report >= both thresholds): report this stretch now.
        closed_.push_back({run.state == Run::State::NonFinite ? QualityWarning::Kind::NonFinite
                                                              : QualityWarning::Kind::Flat,
                           run.start, run.stream_start, length, c});
        run.start = row + 1;
        run.stream_start = stream_row + 1;
        run.continued = true;
      }
    }
  }
  expected_row_ = chunk.first_sample + chunk.n_samples;
  if (chunk.ends_pass) {
    for (int c = 0; c < n_ch; ++c) close(c, expected_row_, closed_);
    expected_row_ = -1;
  }
  emit(closed_, out);
}

void QualityScanner::flush(std::vector<QualityWarning>& out) {
  if (expected_row_ >= 0)
    for (std::size_t c = 0; c < runs_.size(); ++c) close(static_cast<int>(c), expected_row_, closed_);
  expected_row_ = -1;
  for (Run& run : runs_) run = Run{};
  emit(closed_, out);
}

// ---------------------------------------------------------------------------- replay

void validate_config(const ReplayConfig& config) {
  if (trim(config.source).empty()) throw ReplayError("source is empty: give a file path or synthetic:A01T");
  if (config.chunk_size < 1)
    throw ReplayError("chunk_size must be >= 1, got " + std::to_string(config.chunk_size));
  if (!std::isfinite(config.speed) || config.speed < 0)
    throw ReplayError("speed must be >= 0 (0 or \"max\" = as fast as possible), got " +
                      format_number(config.speed));
  if (!std::isfinite(config.start_offset) || config.start_offset < 0)
    throw ReplayError("start_offset must be >= 0 seconds, got " + format_number(config.start_offset));
}

Replay::Replay(Recording recording, const ReplayConfig& config)
    : config_(config), recording_(std::move(recording)) {
  validate_config(config_);
  recording_.validate();
  if (recording_.n_samples() == 0)
    throw ReplayError(recording_.source + ": the recording has no samples");
  start_sample_ = std::llround(config_.start_offset * recording_.sample_rate);
  if (start_sample_ >= recording_.n_samples())
    throw ReplayError("start_offset " + format_number(config_.start_offset) +
                      " s is past the end of the recording (" +
                      format_number(recording_.duration_seconds()) + " s)");
  ChunkerOptions chunking;
  chunking.chunk_size = config_.chunk_size;
  chunking.loop = config_.loop;
  chunking.start_sample = start_sample_;
  chunking.columns = resolve_channels(recording_, config_.channels);
  for (int c : chunking.columns) labels_.push_back(recording_.channels[c].label);
  chunker_ = std::make_unique<Chunker>(recording_, std::move(chunking));
  scanner_ = std::make_unique<QualityScanner>(labels_, recording_.sample_rate, config_.quality);
}

std::unique_ptr<Replay> Replay::open(const ReplayConfig& config) {
  validate_config(config);  // before loading: a bad parameter should not wait for a file
  return std::make_unique<Replay>(load_source(ReplaySource::parse(config.source), config.seed, config.true_labels),
                                  config);
}

bool Replay::next(ReplayStep& step) {
  step.warnings.clear();
  if (!chunker_->next(step.chunk)) return false;
  scanner_->scan(step.chunk, step.warnings);
  return true;
}

std::string Replay::summary() const {
  const ReplaySource source = ReplaySource::parse(config_.source);
  std::ostringstream out;
  out << source.describe();
  if (source.kind == ReplaySource::Kind::Synthetic) out << " (seed " << config_.seed << ")";
  out << ": " << labels_.size() << (labels_.size() == 1 ? " channel" : " channels");
  if (!config_.channels.empty()) out << " [" << join(labels_, ",") << "]";
  out << " at " << format_number(recording_.sample_rate) << " Hz, " << std::fixed
      << std::setprecision(1) << recording_.duration_seconds() << " s";
  if (start_sample_ > 0) out << " (from " << config_.start_offset << " s)";
  out << std::defaultfloat << ", " << recording_.events.size() << " events, speed ";
  if (config_.speed > 0)
    out << format_number(config_.speed) << "x";
  else
    out << "max";
  out << ", chunk " << config_.chunk_size << ", loop " << (config_.loop ? "on" : "off");
  return out.str();
}

}  // namespace bla::eeg
