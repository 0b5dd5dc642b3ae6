// GDF 2.20 / EDF+ / BDF+ writers and the libbiosig reader: round trips through our reader,
// through MNE-Python (Debian's python3-mne) and through BioSig's save2gdf, plus the errors
// a reader must raise on missing, truncated and corrupt files.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <vector>

#include "bla_drone/eeg/io.h"

namespace {

using namespace bla::eeg;
namespace fs = std::filesystem;
using json = nlohmann::json;

const char* kPython = "/usr/bin/python3";  // the default python3 on PATH has no mne

// A per-test scratch folder, removed afterwards.
class EegFiles : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("bla_gdf_" + std::string(info->test_suite_name()) + "_" + info->name() + "_" +
            std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }
  fs::path dir_;
};

// 4 channels (3 EEG, 1 EOG) at 250 Hz, 4 s: sines of distinct frequencies plus noise, so
// each channel and each sample differ; one value beyond the range tests clipping.
Recording make_recording(std::int64_t n = 1000, double rate = 250.0) {
  Recording rec;
  rec.source = "test";
  rec.patient_id = "A01";
  rec.recording_id = "session-T";
  rec.start_unix_seconds = 1120000000;  // 2005-06-28 23:06:40 UTC
  rec.sample_rate = rate;
  const std::vector<std::string> labels = {"EEG-Fz", "EEG-C3", "EEG-Cz", "EOG-left"};
  for (const auto& l : labels) {
    Channel c;
    c.label = l;
    c.kind = kind_from_label(l);
    c.unit = "uV";
    c.physical_min = -200.0;
    c.physical_max = 200.0;
    rec.channels.push_back(c);
  }
  rec.samples.resize(n, static_cast<Eigen::Index>(labels.size()));
  std::mt19937 gen(7);
  std::normal_distribution<float> noise(0.f, 5.f);
  for (std::int64_t r = 0; r < n; ++r)
    for (int c = 0; c < 4; ++c)
      rec.samples(r, c) = static_cast<float>(
          60.0 * std::sin(2 * M_PI * (3.0 + 4 * c) * r / rate) + noise(gen) + 10 * c);
  rec.events = {{32766, 0, 0, ""},  {768, 100, 500, ""}, {769, 600, 313, ""},
                {1023, 600, 0, ""}, {276, 999, 1, ""}};
  return rec;
}

std::vector<std::uint8_t> read_bytes(const std::string& p) {
  std::ifstream in(p, std::ios::binary);
  return std::vector<std::uint8_t>(std::istreambuf_iterator<char>(in), {});
}

void write_bytes(const std::string& p, const std::vector<std::uint8_t>& b) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

// Runs a shell command; returns its exit status and stdout.
int run(const std::string& cmd, std::string& out) {
  out.clear();
  FILE* p = ::popen(cmd.c_str(), "r");
  if (!p) return -1;
  std::array<char, 4096> buf;
  std::size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) out.append(buf.data(), n);
  const int status = ::pclose(p);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

bool have_mne() {
  std::string out;
  return run(std::string(kPython) + " -c 'import mne' 2>/dev/null", out) == 0;
}

bool have_save2gdf() {
  std::string out;
  return run("command -v save2gdf >/dev/null 2>&1", out) == 0;
}

// Opens `file` with MNE's reader `reader` and returns what it saw as JSON: channel names,
// rate, length, the samples at `rows` (in volts, as MNE returns them) and the annotations.
json mne_view(const std::string& script_dir, const std::string& reader, const std::string& file,
              const std::vector<int>& rows) {
  const std::string script = script_dir + "/mne_view.py";
  {
    std::ofstream py(script);
    py << "import json, sys, warnings\n"
          "warnings.simplefilter('ignore')\n"
          "import mne\n"
          "mne.set_log_level('ERROR')\n"
          "reader, path = sys.argv[1], sys.argv[2]\n"
          "rows = [int(r) for r in sys.argv[3:]]\n"
          "raw = getattr(mne.io, reader)(path, preload=True)\n"
          "data = raw.get_data()\n"
          "print(json.dumps({'ch_names': raw.ch_names, 'sfreq': float(raw.info['sfreq']),\n"
          "  'n_times': int(raw.n_times),\n"
          "  'samples': [[float(data[c, r]) for c in range(data.shape[0])] for r in rows],\n"
          "  'onsets': [float(x) for x in raw.annotations.onset],\n"
          "  'durations': [float(x) for x in raw.annotations.duration],\n"
          "  'descriptions': [str(x) for x in raw.annotations.description],\n"
          "  'meas_date': (raw.info['meas_date'].timestamp() if raw.info['meas_date'] else None)}))\n";
  }
  std::string cmd = std::string(kPython) + " " + script + " " + reader + " '" + file + "'";
  for (int r : rows) cmd += " " + std::to_string(r);
  std::string out;
  const int rc = run(cmd + " 2>&1", out);
  EXPECT_EQ(rc, 0) << "MNE failed on " << file << ":\n" << out;
  if (rc != 0) return json();
  const auto brace = out.rfind("\n{");
  return json::parse(brace == std::string::npos ? out : out.substr(brace + 1));
}

void expect_events_equal(const std::vector<Event>& got, const std::vector<Event>& want) {
  ASSERT_EQ(got.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(got[i].code, want[i].code) << "event " << i;
    EXPECT_EQ(got[i].sample, want[i].sample) << "event " << i;
    EXPECT_EQ(got[i].duration, want[i].duration) << "event " << i;
    EXPECT_EQ(got[i].text, want[i].text) << "event " << i;
  }
}

// Events in file order: sorted by sample, ties in their original order (what readers return).
std::vector<Event> sorted(std::vector<Event> ev) {
  std::stable_sort(ev.begin(), ev.end(),
                   [](const Event& a, const Event& b) { return a.sample < b.sample; });
  return ev;
}

// MNE's annotations as (onset, duration, description), sorted; MNE orders ties at one onset
// its own way, so compare as sorted lists.
struct Annot {
  double onset, duration;
  std::string description;
  bool operator<(const Annot& o) const {
    return onset != o.onset ? onset < o.onset : description < o.description;
  }
};
std::vector<Annot> mne_annotations(const json& v) {
  std::vector<Annot> out;
  for (std::size_t i = 0; i < v["onsets"].size(); ++i)
    out.push_back({v["onsets"][i].get<double>(), v["durations"][i].get<double>(),
                   v["descriptions"][i].get<std::string>()});
  std::sort(out.begin(), out.end());
  return out;
}
// What MNE should report for `events` at `rate`: onset and duration in seconds (GDF zero
// durations raised to one sample by MNE when `min_one`), descriptions the text or the code.
std::vector<Annot> expected_annotations(const std::vector<Event>& events, double rate, bool min_one) {
  std::vector<Annot> out;
  for (const Event& e : events)
    out.push_back({e.sample / rate,
                   (min_one ? std::max<std::int64_t>(1, e.duration) : e.duration) / rate,
                   e.text.empty() ? std::to_string(e.code) : e.text});
  std::sort(out.begin(), out.end());
  return out;
}
void expect_annotations_equal(const std::vector<Annot>& got, const std::vector<Annot>& want) {
  ASSERT_EQ(got.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_NEAR(got[i].onset, want[i].onset, 1e-9) << i;
    EXPECT_NEAR(got[i].duration, want[i].duration, 1e-9) << i;
    EXPECT_EQ(got[i].description, want[i].description) << i;
  }
}

// Asserts `got` equals `want` within `tol` microvolts for every sample, except where the
// original lies outside the physical range (it must then read as the clipped limit).
void expect_samples_near(const Recording& got, const Recording& want, double tol) {
  ASSERT_EQ(got.n_samples(), want.n_samples());
  ASSERT_EQ(got.n_channels(), want.n_channels());
  double worst = 0;
  for (std::int64_t r = 0; r < want.n_samples(); ++r)
    for (int c = 0; c < want.n_channels(); ++c) {
      const double lo = want.channels[c].physical_min, hi = want.channels[c].physical_max;
      const double expected = std::clamp<double>(want.samples(r, c), lo, hi);
      worst = std::max(worst, std::abs(got.samples(r, c) - expected));
    }
  EXPECT_LE(worst, tol);
}

// ------------------------------------------------------------------------------ GDF

TEST_F(EegFiles, GdfInt16RoundTripWithinQuantisationStep) {
  Recording rec = make_recording();
  rec.samples(10, 1) = 450.f;   // beyond +200: must clip to the physical maximum
  rec.samples(11, 2) = -999.f;  // beyond -200
  const std::string p = path("a01.gdf");
  write_gdf(rec, p);
  const Recording back = read_biosig(p);

  EXPECT_EQ(back.source, p);
  EXPECT_DOUBLE_EQ(back.sample_rate, 250.0);
  ASSERT_EQ(back.n_channels(), 4);
  for (int c = 0; c < 4; ++c) {
    EXPECT_EQ(back.channels[c].label, rec.channels[c].label);
    EXPECT_EQ(back.channels[c].unit, "uV");
    EXPECT_NEAR(back.channels[c].physical_min, -200.0, 1e-9);
    EXPECT_NEAR(back.channels[c].physical_max, 200.0, 1e-9);
  }
  EXPECT_EQ(back.channels[0].kind, ChannelKind::Eeg);
  EXPECT_EQ(back.channels[3].kind, ChannelKind::Eog);
  const double step = 400.0 / 65535.0;
  expect_samples_near(back, rec, step / 2 + 1e-4);
  EXPECT_NEAR(back.samples(10, 1), 200.0, step);
  EXPECT_NEAR(back.samples(11, 2), -200.0, step);
  // Not merely "close": the error must be larger than float noise somewhere, i.e. int16
  // quantisation really happened (guards against a writer silently storing floats).
  double max_err = 0;
  for (std::int64_t r = 20; r < rec.n_samples(); ++r)
    max_err = std::max(max_err, std::abs(double(back.samples(r, 0)) - rec.samples(r, 0)));
  EXPECT_GT(max_err, step / 10);

  expect_events_equal(back.events, rec.events);
  EXPECT_EQ(back.patient_id, "A01");
  EXPECT_EQ(back.recording_id, "session-T");
  EXPECT_EQ(back.start_unix_seconds, rec.start_unix_seconds);
}

TEST_F(EegFiles, GdfFloat32RoundTripIsExact) {
  Recording rec = make_recording(777);  // 777 = 3 x 7 x 37: records of 111 samples
  rec.events.back().sample = 700;
  GdfWriteOptions o;
  o.sample_type = GdfWriteOptions::SampleType::Float32;
  const std::string p = path("f32.gdf");
  write_gdf(rec, p, o);
  const Recording back = read_biosig(p);
  ASSERT_EQ(back.n_samples(), 777);
  ASSERT_EQ(back.n_channels(), 4);
  for (std::int64_t r = 0; r < rec.n_samples(); ++r)
    for (int c = 0; c < 4; ++c) ASSERT_EQ(back.samples(r, c), rec.samples(r, c)) << r << "," << c;
  expect_events_equal(back.events, rec.events);
}

TEST_F(EegFiles, GdfHeaderFieldsAndDeterminism) {
  const Recording rec = make_recording();
  write_gdf(rec, path("one.gdf"));
  write_gdf(rec, path("two.gdf"));
  const auto a = read_bytes(path("one.gdf")), b = read_bytes(path("two.gdf"));
  ASSERT_FALSE(a.empty());
  EXPECT_EQ(a, b);
  EXPECT_EQ(std::string(a.begin(), a.begin() + 8), "GDF 2.20");
  EXPECT_EQ(a[184] | (a[185] << 8), 5);  // header length in 256-byte blocks: NS + 1, no header 3
  EXPECT_EQ(a[252] | (a[253] << 8), 4);  // NS
  // Size: header + 4 records x 4 channels x 250 samples x 2 bytes + event table (8 + 12 / event).
  EXPECT_EQ(a.size(), 256u * 5 + 4 * 4 * 250 * 2 + 8 + 12 * rec.events.size());
  // Event positions are stored 1-based: the 768 at sample 100 is written as 101.
  const std::size_t et = 256 * 5 + 4 * 4 * 250 * 2;
  EXPECT_EQ(a[et], 3);  // event table mode 3
  const std::size_t pos1 = et + 8 + 4;  // second event's position
  EXPECT_EQ(a[pos1] | (a[pos1 + 1] << 8), 101);
  // A different recording gives different bytes.
  Recording other = rec;
  other.samples(500, 2) += 10.f;
  write_gdf(other, path("three.gdf"));
  EXPECT_NE(read_bytes(path("three.gdf")), a);
}

TEST_F(EegFiles, GdfOpensInMne) {
  ASSERT_TRUE(have_mne()) << "python3-mne is not installed for " << kPython
                          << " (apt-get install python3-mne)";
  const Recording rec = make_recording();
  const std::string p = path("mne.gdf");
  write_gdf(rec, p);
  const json v = mne_view(dir_.string(), "read_raw_gdf", p, {0, 123, 999});
  ASSERT_FALSE(v.is_null());
  EXPECT_EQ(v["ch_names"].size(), 4u);
  EXPECT_EQ(v["ch_names"][1], "EEG-C3");
  EXPECT_DOUBLE_EQ(v["sfreq"].get<double>(), 250.0);
  EXPECT_EQ(v["n_times"].get<int>(), 1000);
  const double step = 400.0 / 65535.0;
  const std::vector<int> rows = {0, 123, 999};
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (int c = 0; c < 4; ++c)
      EXPECT_NEAR(v["samples"][i][c].get<double>() * 1e6, rec.samples(rows[i], c), step)
          << "row " << rows[i] << " channel " << c;  // MNE returns volts
  // Onsets from 1-based GDF positions, descriptions the codes; MNE raises zero durations to
  // one sample.
  expect_annotations_equal(mne_annotations(v), expected_annotations(rec.events, 250.0, true));
  EXPECT_NEAR(v["meas_date"].get<double>(), double(rec.start_unix_seconds), 1.0);
}

TEST_F(EegFiles, GdfParsesInBiosigSave2gdf) {
  ASSERT_TRUE(have_save2gdf()) << "save2gdf is not installed (apt-get install biosig-tools)";
  const Recording rec = make_recording();
  const std::string p = path("biosig.gdf");
  write_gdf(rec, p);
  std::string out;
  const int rc = run("save2gdf -JSON '" + p + "' 2>/dev/null", out);
  ASSERT_EQ(rc, 0) << out;
  const auto brace = out.find('{');
  ASSERT_NE(brace, std::string::npos) << out;
  const json j = json::parse(out.substr(brace));
  EXPECT_EQ(j["TYPE"], "GDF");
  EXPECT_NEAR(j["VERSION"].get<double>(), 2.20, 1e-9);
  EXPECT_EQ(j["NumberOfChannels"].get<int>(), 4) << j.dump(1);
  EXPECT_EQ(j["NumberOfRecords"].get<int>(), 4);
  EXPECT_EQ(j["NumberOfSamples"].get<int>(), 1000);
  EXPECT_DOUBLE_EQ(j["Samplingrate"].get<double>(), 250.0);
  EXPECT_EQ(j["Patient"]["Id"], "A01");
  ASSERT_EQ(j["CHANNEL"].size(), 4u);
  EXPECT_EQ(j["CHANNEL"][0]["Label"], "EEG-Fz");
  EXPECT_EQ(j["CHANNEL"][3]["Label"], "EOG-left");
  EXPECT_EQ(j["CHANNEL"][0]["PhysicalUnit"], "uV");
  EXPECT_DOUBLE_EQ(j["CHANNEL"][0]["PhysicalMaximum"].get<double>(), 200.0);
  // save2gdf prints events in seconds with the type in hex.
  ASSERT_EQ(j["EVENT"].size(), rec.events.size());
  for (std::size_t i = 0; i < rec.events.size(); ++i) {
    EXPECT_EQ(std::stoi(j["EVENT"][i]["TYP"].get<std::string>(), nullptr, 16), rec.events[i].code) << i;
    EXPECT_NEAR(j["EVENT"][i]["POS"].get<double>(), rec.events[i].sample / 250.0, 1e-6) << i;
    EXPECT_NEAR(j["EVENT"][i]["DUR"].get<double>(), rec.events[i].duration / 250.0, 1e-6) << i;
  }
  EXPECT_EQ(j["EVENT"][1]["Description"], "Start of Trial, Trigger at t=0s");
}

TEST_F(EegFiles, ReadsBiosigWrittenGdfWithEventTexts) {
  // libbiosig's own writer makes GDF 2.51 with a header 3 holding the free-text event table
  // (the kind of file MNE 1.3 rejects); our reader must take texts from it.
  ASSERT_TRUE(have_save2gdf()) << "save2gdf is not installed (apt-get install biosig-tools)";
  Recording rec = make_recording();
  rec.events = {{768, 100, 0, ""}, {7, 300, 20, "stimulus on"}, {769, 400, 313, ""}};
  write_edf(rec, path("src.edf"));
  std::string out;
  ASSERT_EQ(run("save2gdf -f=GDF '" + path("src.edf") + "' '" + path("biosig.gdf") + "' 2>&1", out), 0)
      << out;
  const auto bytes = read_bytes(path("biosig.gdf"));
  ASSERT_GE(bytes.size(), 8u);
  EXPECT_EQ(std::string(bytes.begin(), bytes.begin() + 8), "GDF 2.51");
  const Recording back = read_biosig(path("biosig.gdf"));
  EXPECT_DOUBLE_EQ(back.sample_rate, 250.0);
  ASSERT_EQ(back.n_channels(), 4);
  expect_samples_near(back, rec, 400.0 / 65535.0 + 1e-4);
  ASSERT_EQ(back.events.size(), 3u);
  EXPECT_EQ(back.events[0].code, 768);
  EXPECT_EQ(back.events[1].text, "stimulus on");
  EXPECT_EQ(back.events[1].sample, 300);
  EXPECT_EQ(back.events[1].duration, 20);
  EXPECT_EQ(back.events[2].code, 769);
  EXPECT_EQ(back.events[2].duration, 313);
  EXPECT_EQ(back.patient_id, "A01");
}

// ------------------------------------------------------------------------------ EDF+ / BDF+

TEST_F(EegFiles, EdfPlusRoundTripThroughBiosigAndMne) {
  Recording rec = make_recording();
  rec.events.push_back({7, 800, 25, "stimulus on"});  // free text survives as text
  const std::string p = path("rec.edf");
  write_edf(rec, p);
  const Recording back = read_biosig(p);
  EXPECT_DOUBLE_EQ(back.sample_rate, 250.0);
  ASSERT_EQ(back.n_channels(), 4);  // the annotation channel is not a data channel
  EXPECT_EQ(back.channels[2].label, "EEG-Cz");
  EXPECT_EQ(back.channels[2].unit, "uV");
  expect_samples_near(back, rec, 400.0 / 65535.0 / 2 + 1e-4);
  // Code-only events come back with their codes; the free-text one with its text (biosig
  // gives it a user code of its own choosing, 1..255).
  const std::vector<Event> want = sorted(rec.events);
  ASSERT_EQ(back.events.size(), want.size());
  for (std::size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(back.events[i].sample, want[i].sample) << i;
    EXPECT_EQ(back.events[i].duration, want[i].duration) << i;
    EXPECT_EQ(back.events[i].text, want[i].text) << i;
    if (want[i].text.empty()) {
      EXPECT_EQ(back.events[i].code, want[i].code) << i;
    } else {
      EXPECT_GE(back.events[i].code, 1);
      EXPECT_LE(back.events[i].code, 255);
    }
  }
  EXPECT_EQ(back.events[4].text, "stimulus on");
  EXPECT_EQ(back.patient_id, "A01");
  EXPECT_EQ(back.recording_id, "session-T");
  EXPECT_EQ(back.start_unix_seconds, rec.start_unix_seconds);

  ASSERT_TRUE(have_mne()) << "python3-mne is not installed for " << kPython;
  const json v = mne_view(dir_.string(), "read_raw_edf", p, {0, 500});
  ASSERT_FALSE(v.is_null());
  EXPECT_EQ(v["ch_names"].size(), 4u);
  EXPECT_DOUBLE_EQ(v["sfreq"].get<double>(), 250.0);
  EXPECT_EQ(v["n_times"].get<int>(), 1000);
  for (int c = 0; c < 4; ++c)
    EXPECT_NEAR(v["samples"][1][c].get<double>() * 1e6, rec.samples(500, c), 400.0 / 65535.0);
  expect_annotations_equal(mne_annotations(v), expected_annotations(rec.events, 250.0, false));
  EXPECT_NEAR(v["meas_date"].get<double>(), double(rec.start_unix_seconds), 1.0);
}

TEST_F(EegFiles, BdfPlusRoundTripThroughBiosigAndMne) {
  Recording rec = make_recording(1000, 500.0);  // 2 s at 500 Hz
  const std::string p = path("rec.bdf");
  write_edf(rec, p, /*bdf=*/true);
  const auto bytes = read_bytes(p);
  ASSERT_GE(bytes.size(), 8u);
  EXPECT_EQ(bytes[0], 0xFF);
  EXPECT_EQ(std::string(bytes.begin() + 1, bytes.begin() + 8), "BIOSEMI");
  const Recording back = read_biosig(p);
  EXPECT_DOUBLE_EQ(back.sample_rate, 500.0);
  ASSERT_EQ(back.n_channels(), 4);
  // 24 bits: a step of 400 / 2^24 uV.
  expect_samples_near(back, rec, 400.0 / 16777215.0 / 2 + 1e-4);
  expect_events_equal(back.events, rec.events);

  ASSERT_TRUE(have_mne()) << "python3-mne is not installed for " << kPython;
  const json v = mne_view(dir_.string(), "read_raw_bdf", p, {3, 777});
  ASSERT_FALSE(v.is_null());
  EXPECT_EQ(v["ch_names"].size(), 4u);
  EXPECT_DOUBLE_EQ(v["sfreq"].get<double>(), 500.0);
  EXPECT_EQ(v["n_times"].get<int>(), 1000);
  for (int c = 0; c < 4; ++c)
    EXPECT_NEAR(v["samples"][1][c].get<double>() * 1e6, rec.samples(777, c), 1e-3);
  expect_annotations_equal(mne_annotations(v), expected_annotations(rec.events, 500.0, false));
}

// ------------------------------------------------------------------------------ errors

TEST_F(EegFiles, MissingFileNamesTheFile) {
  const std::string p = path("nope.gdf");
  try {
    read_biosig(p);
    FAIL() << "no exception";
  } catch (const EegError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("cannot open " + p), std::string::npos) << m;
    EXPECT_NE(m.find("No such file"), std::string::npos) << m;
  }
  EXPECT_THROW(read_recording(p), EegError);
}

TEST_F(EegFiles, TruncatedGdfNamesFileAndOffset) {
  const std::string full = path("full.gdf"), cut = path("cut.gdf");
  write_gdf(make_recording(), full);
  auto bytes = read_bytes(full);
  const std::size_t header = 256 * 5, data = 4 * 4 * 250 * 2;
  bytes.resize(header + data / 2 + 3);  // middle of the data section
  write_bytes(cut, bytes);
  try {
    read_biosig(cut);
    FAIL() << "no exception";
  } catch (const EegError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find(cut), std::string::npos) << m;
    EXPECT_NE(m.find("truncated"), std::string::npos) << m;
    EXPECT_NE(m.find(std::to_string(bytes.size())), std::string::npos) << m;      // where it ends
    EXPECT_NE(m.find(std::to_string(header + data)), std::string::npos) << m;     // what was promised
  }
  // Cut inside the variable header.
  bytes.resize(700);
  write_bytes(cut, bytes);
  try {
    read_biosig(cut);
    FAIL() << "no exception";
  } catch (const EegError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find(cut), std::string::npos) << m;
    EXPECT_NE(m.find("700"), std::string::npos) << m;
  }
}

TEST_F(EegFiles, TruncatedEdfNamesFileAndOffset) {
  const std::string full = path("full.edf"), cut = path("cut.edf");
  write_edf(make_recording(), full);
  auto bytes = read_bytes(full);
  bytes.resize(bytes.size() - 1000);
  write_bytes(cut, bytes);
  try {
    read_biosig(cut);
    FAIL() << "no exception";
  } catch (const EegError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find(cut), std::string::npos) << m;
    EXPECT_NE(m.find(std::to_string(bytes.size())), std::string::npos) << m;
    EXPECT_NE(m.find(std::to_string(bytes.size() + 1000)), std::string::npos) << m;
  }
}

TEST_F(EegFiles, CorruptFilesNameTheFile) {
  auto expect_error = [&](const std::string& p, const std::string& also) {
    try {
      read_biosig(p);
      ADD_FAILURE() << "no exception for " << p;
    } catch (const EegError& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find(p), std::string::npos) << m;
      if (!also.empty()) {
        EXPECT_NE(m.find(also), std::string::npos) << m;
      }
    }
  };
  // Random bytes under a GDF name.
  std::vector<std::uint8_t> junk(4096);
  std::mt19937 gen(3);
  for (auto& b : junk) b = static_cast<std::uint8_t>(gen());
  write_bytes(path("junk.gdf"), junk);
  expect_error(path("junk.gdf"), "not a GDF file");
  // A valid file whose magic was overwritten.
  write_gdf(make_recording(), path("good.gdf"));
  auto bytes = read_bytes(path("good.gdf"));
  bytes[0] = 'X';
  bytes[1] = 'Y';
  write_bytes(path("magic.gdf"), bytes);
  expect_error(path("magic.gdf"), "not a GDF file");
  // Right magic, channel count zeroed.
  bytes = read_bytes(path("good.gdf"));
  bytes[252] = bytes[253] = 0;
  write_bytes(path("zero.gdf"), bytes);
  expect_error(path("zero.gdf"), "zero channels");
  // Right magic, unknown sample data type in the variable header.
  bytes = read_bytes(path("good.gdf"));
  bytes[256 + 220 * 4] = 99;
  write_bytes(path("type.gdf"), bytes);
  expect_error(path("type.gdf"), "data type");
  // Text under an EDF name, and text with an extension biosig has to guess at.
  const std::string text = "this is not an EEG recording, just some text\n";
  std::vector<std::uint8_t> t;
  for (int i = 0; i < 50; ++i) t.insert(t.end(), text.begin(), text.end());
  write_bytes(path("text.edf"), t);
  expect_error(path("text.edf"), "not a EDF file");
  write_bytes(path("text.dat"), t);
  expect_error(path("text.dat"), "");
  // Empty file.
  write_bytes(path("empty.bdf"), {});
  expect_error(path("empty.bdf"), "");
}

// Sizes libbiosig would trust are checked against the file first: the GDF event count, the
// header-3 tag lengths, and a record count whose data would pass 2^64 bytes. (Before, an event
// count of 16 million made biosig allocate 200 MB for a 10 kB file, and an overlong tag made
// it read past its buffer and crash.)
TEST_F(EegFiles, GdfDeclaredSizesAreCheckedAgainstTheFile) {
  write_gdf(make_recording(), path("good.gdf"));
  const auto good = read_bytes(path("good.gdf"));
  const std::size_t table = 256 * 5 + 4 * 4 * 250 * 2;  // header + 4 records of 4 x 250 int16
  ASSERT_EQ(good.at(table), 3);                          // event table mode 3
  auto expect_error = [&](const std::string& name, const std::vector<std::uint8_t>& bytes,
                          const std::vector<std::string>& needles) {
    write_bytes(path(name), bytes);
    try {
      read_biosig(path(name));
      ADD_FAILURE() << "no exception for " << name;
    } catch (const EegError& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find(path(name)), std::string::npos) << m;
      for (const auto& n : needles) EXPECT_NE(m.find(n), std::string::npos) << "'" << n << "' not in: " << m;
    }
  };
  // 16 million events declared in a table that holds 5.
  auto b = good;
  b[table + 1] = b[table + 2] = b[table + 3] = 0xff;
  expect_error("events.gdf", b, {"truncated event table at byte " + std::to_string(table), "16777215 events"});
  // A mode GDF does not define.
  b = good;
  b[table] = 9;
  expect_error("mode.gdf", b, {"event table", "mode 9"});
  // One more 256-byte header block (header 3) whose first tag claims 16 MB.
  b = good;
  b[184] = 6;  // header length in blocks, 5 -> 6
  std::vector<std::uint8_t> h3(256, 0);
  h3[0] = 1;
  h3[1] = h3[2] = h3[3] = 0xff;
  b.insert(b.begin() + 256 * 5, h3.begin(), h3.end());
  expect_error("tag.gdf", b, {"header 3", "tag 1 at byte 1280", "16777215 bytes"});
  // The same block holding only the end tag reads as the file without it.
  std::fill(b.begin() + 256 * 5, b.begin() + 256 * 6, 0);
  write_bytes(path("h3.gdf"), b);
  const Recording r = read_biosig(path("h3.gdf"));
  EXPECT_EQ(r.n_samples(), 1000);
  EXPECT_EQ(r.events.size(), 5u);
  // 2^62 records of 2000 bytes.
  b = good;
  for (int i = 0; i < 8; ++i) b[236 + i] = i == 7 ? 0x40 : 0;
  expect_error("records.gdf", b, {"truncated", "more than 2^64"});
}

// EDF fields libbiosig reads unchecked: a start date or time it cannot parse left part of the
// start time uninitialised (read as the recording's start), and annotation bytes that do not
// end in a 0 (here: a signal's samples per record changed, so the annotation signal's bytes
// moved into the samples) made it read past its buffer with strlen and strtok.
TEST_F(EegFiles, EdfClockFieldsAndAnnotationEndsAreChecked) {
  write_edf(make_recording(), path("good.edf"));
  const auto good = read_bytes(path("good.edf"));
  auto expect_error = [&](const std::string& name, const std::vector<std::uint8_t>& bytes,
                          const std::vector<std::string>& needles) {
    write_bytes(path(name), bytes);
    try {
      read_biosig(path(name));
      ADD_FAILURE() << "no exception for " << name;
    } catch (const EegError& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find(path(name)), std::string::npos) << m;
      for (const auto& n : needles) EXPECT_NE(m.find(n), std::string::npos) << "'" << n << "' not in: " << m;
    }
  };
  auto b = good;
  std::copy_n("-1      ", 8, b.begin() + 168);
  expect_error("date.edf", b, {"malformed header field 'start date' at byte 168: '-1      ' (dd.mm.yy)"});
  b = good;
  std::copy_n("12:30:00", 8, b.begin() + 176);
  expect_error("time.edf", b, {"malformed header field 'start time' at byte 176", "hh.mm.ss"});
  b = good;
  const std::size_t ns = std::stoul(std::string(b.begin() + 252, b.begin() + 256));
  ASSERT_EQ(ns, 5u);  // 4 signals and the annotations
  std::copy_n("0       ", 8, b.begin() + 256 + 216 * ns);  // signal 1: no samples
  expect_error("shifted.edf", b, {"malformed annotations: data record 1 does not end its annotation text with a 0 byte"});
}

TEST_F(EegFiles, VoltageUnitsBecomeMicrovoltsOthersKeepTheirUnit) {
  Recording rec = make_recording(500);
  rec.events.clear();
  // Channel 1 in millivolts, channel 3 a dimensionless "-" status-like channel.
  rec.channels[1].unit = "mV";
  rec.channels[1].physical_min = -0.2;
  rec.channels[1].physical_max = 0.2;
  rec.channels[3].label = "Status";
  rec.channels[3].unit = "-";
  rec.channels[3].physical_min = 0;
  rec.channels[3].physical_max = 255;
  for (std::int64_t r = 0; r < 500; ++r) {
    rec.samples(r, 1) = static_cast<float>(0.001 * r / 5.0);  // 0 .. 0.0998 mV
    rec.samples(r, 3) = static_cast<float>(r % 7);
  }
  for (bool gdf : {true, false}) {
    const std::string p = path(gdf ? "units.gdf" : "units.edf");
    if (gdf) {
      GdfWriteOptions o;
      o.sample_type = GdfWriteOptions::SampleType::Float32;
      write_gdf(rec, p, o);
    } else {
      write_edf(rec, p);
    }
    const Recording back = read_biosig(p);
    ASSERT_EQ(back.n_channels(), 4) << p;
    EXPECT_EQ(back.channels[1].unit, "uV") << p;
    EXPECT_NEAR(back.channels[1].physical_min, -200.0, 1e-6) << p;
    EXPECT_NEAR(back.channels[1].physical_max, 200.0, 1e-6) << p;
    EXPECT_NEAR(back.samples(250, 1), 50.0, 0.01) << p;  // 0.05 mV
    EXPECT_EQ(back.channels[3].unit, "-") << p;
    EXPECT_EQ(back.channels[3].kind, ChannelKind::Other) << p;
    EXPECT_NEAR(back.samples(13, 3), 6.0, 0.01) << p;
    EXPECT_NEAR(back.channels[3].physical_max, 255.0, 1e-9) << p;
  }
}

TEST_F(EegFiles, DifferentChannelRatesAreRejected) {
  write_gdf(make_recording(), path("good.gdf"));
  auto bytes = read_bytes(path("good.gdf"));
  // Rebuild the file with channel 2 at 125 samples per record (half the others' rate):
  // header patched, each record's channel-2 block cut to its first 125 samples, event table
  // kept, so the file is a valid mixed-rate GDF.
  const std::size_t header = 256 * 5, spr = 250, nrec = 4, ns = 4;
  const std::size_t spr_at = 256 + 216 * ns + 4 * 1;
  bytes[spr_at] = 125;
  bytes[spr_at + 1] = 0;
  std::vector<std::uint8_t> rebuilt(bytes.begin(), bytes.begin() + header);
  for (std::size_t r = 0; r < nrec; ++r)
    for (std::size_t c = 0; c < ns; ++c) {
      const auto start = bytes.begin() + header + (r * ns + c) * spr * 2;
      rebuilt.insert(rebuilt.end(), start, start + (c == 1 ? spr : 2 * spr));
    }
  rebuilt.insert(rebuilt.end(), bytes.begin() + header + nrec * ns * spr * 2, bytes.end());
  bytes = rebuilt;
  write_bytes(path("rates.gdf"), bytes);
  try {
    read_biosig(path("rates.gdf"));
    FAIL() << "no exception";
  } catch (const EegError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find(path("rates.gdf")), std::string::npos) << m;
    EXPECT_NE(m.find("different sample rates"), std::string::npos) << m;
    EXPECT_NE(m.find("EEG-C3"), std::string::npos) << m;
  }
}

TEST_F(EegFiles, EdfWithLongAnnotationChannelKeepsTheDataRate) {
  // 120 events in the first second need more annotation bytes per record than the data
  // channels have samples, so biosig's block length is a multiple of the data rate.
  Recording rec = make_recording();
  rec.events.clear();
  for (int i = 0; i < 120; ++i)
    rec.events.push_back({static_cast<std::uint16_t>(768 + i % 5), 2 * i, i % 3, ""});
  const std::string p = path("dense.edf");
  write_edf(rec, p);
  const Recording back = read_biosig(p);
  EXPECT_DOUBLE_EQ(back.sample_rate, 250.0);
  expect_samples_near(back, rec, 400.0 / 65535.0 / 2 + 1e-4);
  expect_events_equal(back.events, rec.events);
}

TEST_F(EegFiles, EdfRecordLengthDividesOddLengths) {
  // 1001 samples = 7 x 11 x 13: EDF records of 143 samples (0.572 s) hold it exactly.
  Recording rec = make_recording(1001);
  const std::string p = path("odd.edf");
  write_edf(rec, p);
  const Recording back = read_biosig(p);
  EXPECT_EQ(back.n_samples(), 1001);
  expect_samples_near(back, rec, 400.0 / 65535.0 / 2 + 1e-4);
  write_gdf(rec, path("odd.gdf"));
  EXPECT_EQ(read_biosig(path("odd.gdf")).n_samples(), 1001);
}

TEST_F(EegFiles, WritersRejectBadRecordings) {
  Recording rec = make_recording();
  rec.channels[1].physical_min = rec.channels[1].physical_max;  // empty range
  EXPECT_THROW(write_gdf(rec, path("bad.gdf")), EegError);
  EXPECT_THROW(write_edf(rec, path("bad.edf")), EegError);
  Recording none = make_recording();
  none.channels.clear();
  none.samples.resize(10, 0);
  EXPECT_THROW(write_gdf(none, path("none.gdf")), EegError);
  EXPECT_THROW(write_gdf(make_recording(), dir_.string() + "/no/such/dir/x.gdf"), EegError);
}

TEST_F(EegFiles, ReadRecordingDispatchesOnExtension) {
  const Recording rec = make_recording();
  write_gdf(rec, path("x.gdf"));
  write_edf(rec, path("x.edf"));
  EXPECT_EQ(read_recording(path("x.gdf")).n_samples(), 1000);
  EXPECT_EQ(read_recording(path("x.edf")).n_samples(), 1000);
  // .mat goes to the BNCI reader, whose error names the file.
  write_bytes(path("x.mat"), {1, 2, 3, 4});
  try {
    read_recording(path("x.mat"));
    ADD_FAILURE() << "no exception for a garbage .mat";
  } catch (const EegError& e) {
    EXPECT_NE(std::string(e.what()).find(path("x.mat")), std::string::npos) << e.what();
  }
}

}  // namespace
