// Command-line pieces shared by the LibTorch trainers (`bla train-encoder`, `bla train-bla`).
#pragma once

#ifdef BLA_HAVE_TORCH

#include "bla_drone/train/distributed.h"
#include "support/cli.h"

namespace bla::tools {

// --world-size N --rank R --master-addr HOST --master-port P (defaults: one process alone).
void add_distributed_options(ArgParser& args);
// The parsed options; throws UsageError unless 0 <= rank < world size.
bla::train::DistributedOptions distributed_options(const ArgParser& args);

}  // namespace bla::tools

#endif  // BLA_HAVE_TORCH
