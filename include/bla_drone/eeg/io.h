// Reading and writing recordings: GDF/EDF/BDF through libbiosig, GDF 2 written by our own
// encoder (so that MNE and BioSig both open it), and the BNCI Horizon .mat layout of BCI IV 2a.
#pragma once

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
