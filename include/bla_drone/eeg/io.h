// Reading and writing recordings: GDF/EDF/BDF through libbiosig, GDF 2 written by our own
// encoder (so that MNE and BioSig both open it), and the BNCI Horizon .mat layout of BCI IV 2a.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "bla_drone/eeg/recording.h"

namespace bla::eeg {

// Reads GDF 1.x/2.x, EDF, EDF+ and BDF (any channel count; all channels must share one
// rate) through libbiosig. Physical values are converted to microvolts for channels whose
// physical dimension is a voltage; other channels are kept in their own unit. Events come
// from the event table (GDF) or the annotations (EDF+). Throws EegError naming the file on
// a missing, truncated or malformed file.
Recording read_biosig(const std::string& path);

// Dispatches on the extension: .gdf/.edf/.bdf -> read_biosig, .mat -> read_bnci_mat.
Recording read_recording(const std::string& path);

struct GdfWriteOptions {
  // Digital resolution. int16 matches the BCI IV 2a files; float32 is lossless.
  enum class SampleType { Int16, Float32 } sample_type = SampleType::Int16;
  int samples_per_record = 0;  // 0 = one second of samples per data record
};

// Writes a GDF 2.20 file (fixed header, variable header with one 256-byte block per
// channel, data records, event table mode 3 with durations). The output is a pure function
// of the recording (no clock is read), so equal recordings give equal bytes.
void write_gdf(const Recording& rec, const std::string& path, const GdfWriteOptions& options = {});

// Writes a GDF 2.20 file as the samples come (a recorder's writer), in the layout of
// write_gdf, so that a reader never needs to know how the file was made:
//
//   open        header with the record count -1 ("unknown", GDF 2), no records, no events
//   flush()     the complete data records appended since the last flush, then the event
//               table of every event so far that the data on disk covers (readers refuse an
//               event past the last sample), then the record count; then fdatasync
//   close()     flush, the partly filled last record padded with zeros; events past the
//               end of the data are left out (events_pending() says how many)
//
// Between two flushes the file is a complete GDF file: its record count and event table
// describe what it holds, so a process killed between flushes (kill -9) leaves a file that
// opens with every sample and event up to its last flush. During a flush, which rewrites the
// table that follows the data, the count reads -1: read_biosig then takes the records the
// file holds and no events (see GdfStreamWriter.CountMinusOneOpens).
//
// The file must not exist: the writer creates it with O_EXCL and never overwrites one.
class GdfStreamWriter {
 public:
  // `header` gives the channels (labels, units, physical ranges), sample_rate, patient_id,
  // recording_id and start_unix_seconds; its samples and events are ignored.
  // options.samples_per_record 0 = a tenth of a second. Throws EegError naming the file when
  // it exists or cannot be created, or naming the header field at fault.
  GdfStreamWriter(const std::string& path, const Recording& header, const GdfWriteOptions& options = {});
  ~GdfStreamWriter();  // close(), errors swallowed
  GdfStreamWriter(const GdfStreamWriter&) = delete;
  GdfStreamWriter& operator=(const GdfStreamWriter&) = delete;

  // `n_rows` samples, row-major (n_rows x n_channels, microvolts), appended after the last.
  void append(const float* data, std::int64_t n_rows);
  void append(const SampleMatrix& rows) { append(rows.data(), rows.rows()); }
  // An event; `sample` counts from the file's first sample (0-based).
  void add_event(const Event& event);
  void flush();
  void close();

  const std::string& path() const { return path_; }
  std::int64_t samples_appended() const { return appended_; }
  std::int64_t samples_on_disk() const { return records_on_disk_ * spr_; }  // as of the last flush
  std::int64_t events_on_disk() const { return events_on_disk_; }
  std::int64_t events_pending() const { return static_cast<std::int64_t>(events_.size()) - events_on_disk_; }
  int samples_per_record() const { return spr_; }

 private:
  std::string path_;
  int fd_ = -1;
  Recording header_;
  GdfWriteOptions options_;
  int spr_ = 0;
  std::vector<float> pending_;       // samples not yet on disk, row-major
  std::vector<Event> events_;
  std::int64_t appended_ = 0;
  std::int64_t records_on_disk_ = 0;
  std::int64_t events_on_disk_ = 0;
  std::uint64_t data_end_ = 0;       // byte after the last record on disk
};

// Writes EDF+ (or BDF+ with 24-bit samples when `bdf`): the exchange format of BCI2000 and
// PhysioNet exports; events become EDF+ annotations ("768" style text when `text` is empty).
void write_edf(const Recording& rec, const std::string& path, bool bdf = false);

// BNCI Horizon layout of BCI IV 2a (`A0xT.mat`): variable `data`, a 1 x R cell of run structs
// with fields X (samples x 25, uV), trial (1-based start samples), y (1..4), fs, classes,
// artifacts, gender, age. Runs are concatenated into one recording; a 32766 event marks each
// run start, 768 + 769..772 (or 783 when y is absent) each trial, 1023 each artifact trial.
// EOG calibration runs (no trials) are kept as runs without trials, so A04T (one EOG run
// instead of three) reads like any other session.
Recording read_bnci_mat(const std::string& path);

// Writes `rec` in the BNCI layout: one cell per run (split at the 32766 events), trials and
// labels taken from the 768 and cue events. `true_labels` (1..4 per trial, in order)
// supply y for sessions whose cues are 783; empty = use the cue codes.
void write_bnci_mat(const Recording& rec, const std::string& path,
                    const std::vector<int>& true_labels = {}, const std::string& gender = "m",
                    int age = 0);

// The true-label file of an evaluation session (`A0xE.mat`, variable `classlabel`, values
// 1..4, one per trial). Throws EegError naming the file or the missing variable.
std::vector<int> read_true_labels(const std::string& path);
void write_true_labels(const std::vector<int>& labels, const std::string& path);

}  // namespace bla::eeg
