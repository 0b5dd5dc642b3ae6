#include "train_cli.h"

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

}  // namespace bla::tools

#endif  // BLA_HAVE_TORCH
