#include "bla_drone/train/threads.h"

#include <dlfcn.h>
#include <torch/torch.h>

#include <algorithm>

namespace bla::train {

void set_training_threads(int threads) {
  at::set_num_threads(std::max(1, threads));
  using SetThreads = void (*)(int);
  if (void* sym = dlsym(RTLD_DEFAULT, "openblas_set_num_threads")) reinterpret_cast<SetThreads>(sym)(1);
}

}  // namespace bla::train
