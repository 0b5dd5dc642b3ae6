// Thread counts of the training layer, set in one place.
#pragma once

namespace bla::train {

// LibTorch's intra-op threads = `threads`, and OpenBLAS's own pool (where Debian's libtorch
// does its matrix products, with threads of its own) = 1: otherwise both pools spin on the
// same cores and a small model spends half its time yielding (measured on 2 cores: the tiny
// LM's stage-2 training 165 -> 391 examples/s, compact EEG-Inception 45 -> 56 windows/s).
// OpenBLAS is looked up at run time, so nothing links it directly.
void set_training_threads(int threads);

}  // namespace bla::train
