#include "train_cli.h"

#include <filesystem>

#ifdef BLA_HAVE_TORCH

namespace bla::tools {

void add_distributed_options(ArgParser& args) {
  args.option("world-size", "N", "data-parallel processes in all (c10d / Gloo over TCP)", "1")
      .option("rank", "R", "this process's rank, 0 .. N-1 (rank 0 writes the outputs)", "0")
      .option("master-addr", "HOST", "address of rank 0 (its TCP store)", "127.0.0.1")
      .option("master-port", "P", "port of rank 0's TCP store", "29500");
}

bla::train::DistributedOptions distributed_options(const ArgParser& args) {
  bla::train::DistributedOptions dist;
  dist.world_size = static_cast<int>(args.get_int("world-size"));
  dist.rank = static_cast<int>(args.get_int("rank"));
  dist.master_addr = args.get("master-addr");
  dist.master_port = static_cast<int>(args.get_int("master-port"));
  if (dist.world_size < 1 || dist.rank < 0 || dist.rank >= dist.world_size)
    throw UsageError("--rank must be in 0 .. --world-size - 1");
  return dist;
}

void add_data_options(ArgParser& args) {
  args.option("data", "DIR", "folder with A0<s>T/E.gdf (or .mat) and true_labels/")
      .option("train-file", "FILE", "instead of --data: the training session (T), any GDF/EDF/BDF/.mat with\n"
              "BCI IV 2a events (768 trial starts, 769..772 cues), e.g. a calibrate.launch recording")
      .option("test-file", "FILE", "with --train-file: the test session (E; 783 cues need true_labels/<stem>.mat\n"
              "beside it); without it use --protocol pooled");
}

bla::eeg::SessionFiles session_files(const ArgParser& args, bla::eval::Protocol protocol) {
  bla::eeg::SessionFiles files;
  if (args.has("data") == args.has("train-file"))
    throw UsageError("give either --data DIR or --train-file FILE [--test-file FILE]");
  if (args.has("test-file") && !args.has("train-file")) throw UsageError("--test-file needs --train-file");
  if (args.has("data")) {
    files.dir = args.get("data");
    return files;
  }
  files.train_file = args.get("train-file");
  if (args.has("test-file")) files.test_file = args.get("test-file");
  for (const std::string& f : {files.train_file, files.test_file})
    if (!f.empty() && !std::filesystem::is_regular_file(f)) throw UsageError("no such file: " + f);
  if (files.test_file.empty() && protocol == bla::eval::Protocol::Session)
    throw UsageError("--protocol session tests on the E session: give --test-file FILE, or use --protocol pooled");
  return files;
}

std::string describe(const bla::eeg::SessionFiles& files) {
  if (!files.dir.empty()) return files.dir;
  return files.train_file + (files.test_file.empty() ? "" : " + " + files.test_file);
}

}  // namespace bla::tools

#endif  // BLA_HAVE_TORCH
