// GdfStreamWriter (eeg/io.h): a GDF file written as the samples come, read back through the
// project's reader (libbiosig): samples within the int16 quantisation step, events at their
// samples, the file as a crash leaves it (after a flush, during one) still opens, and an
// existing file is never overwritten.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include "bla_drone/eeg/io.h"

namespace {

using namespace bla::eeg;
namespace fs = std::filesystem;

class GdfStream : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() / ("bla_gdf_stream_" + std::string(info->name()) + "_" + std::to_string(::getpid()));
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

// 3 channels at 250 Hz with distinct sines, n samples.
Recording make_signal(std::int64_t n) {
  Recording rec;
  rec.source = "test";
  rec.patient_id = "S07";
  rec.recording_id = "calibration-2";
  rec.start_unix_seconds = 1700000000;
  rec.sample_rate = 250.0;
  for (const char* l : {"C3", "Cz", "C4"}) {
    Channel c;
    c.label = l;
    c.physical_min = -250;
    c.physical_max = 250;
    rec.channels.push_back(c);
  }
  rec.samples.resize(n, 3);
  for (std::int64_t i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k)
      rec.samples(i, k) = static_cast<float>(40.0 * std::sin(0.05 * (k + 1) * i + k) + 0.37 * k);
  return rec;
}

std::vector<char> read_bytes(const std::string& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}
void write_bytes(const std::string& p, const std::vector<char>& b) {
  std::ofstream(p, std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size()));
}

// Feeds `rec` in chunks of 10 samples, with an event every 100 samples.
void feed(GdfStreamWriter& w, const Recording& rec, std::int64_t from, std::int64_t to) {
  for (std::int64_t i = from; i < to; i += 10) {
    const std::int64_t n = std::min<std::int64_t>(10, to - i);
    w.append(rec.samples.data() + i * 3, n);
    if (i % 100 == 0) w.add_event({static_cast<std::uint16_t>(768 + (i / 100) % 5), i + 3, 25, ""});
  }
}

double step_of(const Channel& c) { return (c.physical_max - c.physical_min) / 65535.0; }

TEST_F(GdfStream, RoundTripSamplesEventsAndHeader) {
  const Recording rec = make_signal(1000);
  {
    GdfStreamWriter w(path("a.gdf"), rec);
    EXPECT_EQ(w.samples_per_record(), 25);
    feed(w, rec, 0, 1000);
    w.close();
  }
  const Recording r = read_biosig(path("a.gdf"));
  ASSERT_EQ(r.n_samples(), 1000);
  ASSERT_EQ(r.n_channels(), 3);
  EXPECT_DOUBLE_EQ(r.sample_rate, 250.0);
  EXPECT_EQ(r.patient_id, "S07");
  EXPECT_EQ(r.recording_id, "calibration-2");
  EXPECT_EQ(r.channels[1].label, "Cz");
  double worst = 0;
  for (std::int64_t i = 0; i < 1000; ++i)
    for (int k = 0; k < 3; ++k) worst = std::max(worst, std::abs(double(r.samples(i, k)) - rec.samples(i, k)));
  EXPECT_LE(worst, step_of(rec.channels[0]) * 0.5 + 1e-6) << "worst " << worst;
  std::printf("round trip: worst error %.5f uV, int16 step %.5f uV\n", worst, step_of(rec.channels[0]));
  ASSERT_EQ(r.events.size(), 10u);
  for (std::size_t i = 0; i < r.events.size(); ++i) {
    EXPECT_EQ(r.events[i].sample, static_cast<std::int64_t>(i) * 100 + 3);
    EXPECT_EQ(r.events[i].code, 768 + i % 5);
    EXPECT_EQ(r.events[i].duration, 25);
  }
}

TEST_F(GdfStream, SameBytesAsWriteGdfForWholeRecords) {
  Recording rec = make_signal(500);
  rec.events = {{768, 10, 1500, ""}, {770, 490, 312, ""}};
  GdfWriteOptions o;
  o.samples_per_record = 25;
  write_gdf(rec, path("whole.gdf"), o);
  {
    GdfStreamWriter w(path("stream.gdf"), rec, o);
    w.append(rec.samples);
    for (const Event& e : rec.events) w.add_event(e);
  }  // the destructor closes
  EXPECT_EQ(read_bytes(path("stream.gdf")), read_bytes(path("whole.gdf")));
}

TEST_F(GdfStream, FileCutAfterAFlushOpensWithEverythingFlushed) {
  const Recording rec = make_signal(2000);
  GdfStreamWriter w(path("live.gdf"), rec);
  feed(w, rec, 0, 1010);
  w.flush();
  EXPECT_EQ(w.samples_on_disk(), 1000);  // whole records only
  EXPECT_EQ(w.events_on_disk(), 10);  // the one at 1003 waits for its sample
  EXPECT_EQ(w.events_pending(), 1);
  feed(w, rec, 1010, 1500);  // appended, not flushed: what a kill -9 loses
  // The file as a process killed now leaves it.
  write_bytes(path("cut.gdf"), read_bytes(path("live.gdf")));
  const Recording r = read_biosig(path("cut.gdf"));
  ASSERT_EQ(r.n_samples(), 1000);
  EXPECT_NEAR(r.samples(999, 2), rec.samples(999, 2), step_of(rec.channels[2]));
  ASSERT_EQ(r.events.size(), 10u);
  EXPECT_EQ(r.events.back().sample, 903);
  // Flushing again extends the same file in place.
  w.flush();
  EXPECT_EQ(read_biosig(path("live.gdf")).n_samples(), 1500);
  w.close();
  const Recording done = read_biosig(path("live.gdf"));
  EXPECT_EQ(done.n_samples(), 1500);
  EXPECT_EQ(done.events.size(), 15u);
}

TEST_F(GdfStream, FreshFileAndCountMinusOneOpen) {
  const Recording rec = make_signal(1000);
  GdfStreamWriter w(path("new.gdf"), rec);
  // Header only, count -1: opens with no samples... or is refused with a message naming it.
  write_bytes(path("header_only.gdf"), read_bytes(path("new.gdf")));
  try {
    const Recording r = read_biosig(path("header_only.gdf"));
    EXPECT_EQ(r.n_samples(), 0);
  } catch (const EegError& e) {
    EXPECT_NE(std::string(e.what()).find("header_only.gdf"), std::string::npos) << e.what();
  }
  feed(w, rec, 0, 1000);
  w.flush();
  // The state during a flush: records written, the count still -1, the table after them.
  std::vector<char> b = read_bytes(path("new.gdf"));
  for (int i = 0; i < 8; ++i) b[236 + i] = static_cast<char>(0xff);
  write_bytes(path("minus_one.gdf"), b);
  const Recording r = read_biosig(path("minus_one.gdf"));
  EXPECT_EQ(r.n_samples(), 1000);
  EXPECT_NEAR(r.samples(500, 0), rec.samples(500, 0), step_of(rec.channels[0]));
  std::printf("count -1 with table: %lld samples, %zu events\n", static_cast<long long>(r.n_samples()), r.events.size());
}

TEST_F(GdfStream, RefusesToOverwrite) {
  const Recording rec = make_signal(10);
  { std::ofstream(path("taken.gdf")) << "precious"; }
  try {
    GdfStreamWriter w(path("taken.gdf"), rec);
    FAIL() << "no exception";
  } catch (const EegError& e) {
    EXPECT_NE(std::string(e.what()).find("exists"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("taken.gdf"), std::string::npos) << e.what();
  }
  EXPECT_EQ(read_bytes(path("taken.gdf")).size(), 8u);
  EXPECT_THROW(GdfStreamWriter(path("no/such/dir.gdf"), rec), EegError);
}

}  // namespace
