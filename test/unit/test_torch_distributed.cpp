// Data-parallel training: two processes on loopback (c10d / Gloo) end with the same weights
// as one process with the same global batch.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "bla_drone/eeg/synthetic.h"
#include "bla_drone/io/safetensors.h"
#include "bla_drone/train/distributed.h"

namespace fs = std::filesystem;

namespace {

std::string train_command(const std::string& data, const std::string& out, int world, int rank, int port) {
  std::ostringstream cmd;
  // MLP: no BatchNorm (whose statistics are per process) and no dropout, so the runs must
  // agree to rounding.
  cmd << BLA_TOOL << " train-encoder --data " << data << " --subjects 2 --arch mlp --epochs 2"
      << " --batch 16 --seed 11 --threads 1 --quiet --out " << out << " --world-size " << world
      << " --rank " << rank << " --master-port " << port << " > " << out << ".log 2>&1";
  return cmd.str();
}

TEST(DataParallel, TwoProcessesMatchOneWithTheSameGlobalBatch) {
  const fs::path root = fs::temp_directory_path() / ("bla_ddp_" + std::to_string(::getpid()));
  fs::remove_all(root);
  bla::eeg::SynthFormats formats;
  formats.mat = false;
  bla::eeg::write_synthetic_dataset((root / "data").string(), {2}, 2025, nullptr, formats);
  const std::string data = (root / "data").string();
  const int port = 29500 + static_cast<int>(::getpid() % 2000);

  ASSERT_EQ(std::system(train_command(data, (root / "one").string(), 1, 0, port).c_str()), 0)
      << "single-process run failed, see " << (root / "one.log");
  // Rank 1 in the background, rank 0 in the foreground; both must exit 0.
  const std::string rank1 = "(" + train_command(data, (root / "rank1").string(), 2, 1, port) +
                            "; echo $? > " + (root / "rank1.rc").string() + ") &";
  ASSERT_EQ(std::system(rank1.c_str()), 0);
  ASSERT_EQ(std::system(train_command(data, (root / "two").string(), 2, 0, port).c_str()), 0)
      << "rank 0 failed, see " << (root / "two.log");
  for (int i = 0; i < 600 && !fs::exists(root / "rank1.rc"); ++i) ::usleep(100000);
  std::ifstream rc(root / "rank1.rc");
  int rank1_status = -1;
  rc >> rank1_status;
  EXPECT_EQ(rank1_status, 0) << "rank 1 failed, see " << (root / "rank1.log");

  const auto one = bla::io::SafetensorsFile::open((root / "one/mlp/A02/encoder.safetensors").string());
  const auto two = bla::io::SafetensorsFile::open((root / "two/mlp/A02/encoder.safetensors").string());
  ASSERT_EQ(one.names(), two.names());
  double max_diff = 0, sum_diff = 0, max_weight = 0;
  std::size_t count = 0;
  for (const auto& name : one.names()) {
    const auto a = bla::io::to_float(one.at(name));
    const auto b = bla::io::to_float(two.at(name));
    ASSERT_EQ(a.size(), b.size());
    for (std::size_t i = 0; i < a.size(); ++i) {
      const double d = std::fabs(double(a[i]) - double(b[i]));
      max_diff = std::max(max_diff, d);
      sum_diff += d;
      max_weight = std::max(max_weight, double(std::fabs(a[i])));
      ++count;
    }
  }
  // Summation order differs (two partial sums plus an all-reduce), so the gradients agree to
  // rounding only; AdamW normalises each update, so rounding in a near-zero gradient can
  // move that weight by up to lr per step. Measured: max 1.6e-4, mean ~1e-7, after 32
  // steps at lr 1e-3. A wrong shard, a missing all-reduce or a wrong scale gives differences
  // of the size of the updates themselves (1e-2).
  EXPECT_LT(max_diff, 1e-3) << "largest weight difference between 1 and 2 processes";
  EXPECT_LT(sum_diff / static_cast<double>(count), 1e-5) << "mean weight difference";
  EXPECT_GT(max_weight, 1e-2);
  // Only rank 0 writes outputs.
  EXPECT_FALSE(fs::exists(root / "rank1"));
  fs::remove_all(root);
}

TEST(DataParallel, ShardsCoverTheBatchAndBadRanksAreRejected) {
  bla::train::DataParallel alone;
  EXPECT_FALSE(alone.active());
  EXPECT_EQ(alone.shard(5), (std::vector<std::size_t>{0, 1, 2, 3, 4}));
  EXPECT_DOUBLE_EQ(alone.allreduce_sum(2.5), 2.5);
  bla::train::DistributedOptions bad;
  bad.world_size = 2;
  bad.rank = 2;
  EXPECT_THROW(bla::train::DataParallel{bad}, std::invalid_argument);
}

}  // namespace
