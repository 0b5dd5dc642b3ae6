// Command-line pieces shared by the LibTorch trainers (`bla train-encoder`, `bla train-bla`).
#pragma once

#ifdef BLA_HAVE_TORCH

#include "bla_drone/eeg/dataset.h"
#include "bla_drone/eval/evaluation.h"
#include "bla_drone/train/distributed.h"
#include "support/cli.h"

namespace bla::tools {

// --world-size N --rank R --master-addr HOST --master-port P (defaults: one process alone).
void add_distributed_options(ArgParser& args);
// The parsed options; throws UsageError unless 0 <= rank < world size.
bla::train::DistributedOptions distributed_options(const ArgParser& args);

// --data DIR (A0<s>T/E.gdf or .mat, the competition's names) or --train-file FILE
// [--test-file FILE] (any GDF/EDF/BDF/.mat with BCI IV 2a events, e.g. an eeg_recorder file).
void add_data_options(ArgParser& args);
// The parsed sessions; throws UsageError when neither or both ways are given, when a file is
// missing, or when `protocol` session (train on T, test on E) has a training file alone.
bla::eeg::SessionFiles session_files(const ArgParser& args, bla::eval::Protocol protocol);
// The data for reports: the folder, or the files.
std::string describe(const bla::eeg::SessionFiles& files);

}  // namespace bla::tools

#endif  // BLA_HAVE_TORCH
