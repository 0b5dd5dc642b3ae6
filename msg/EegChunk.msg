# A block of consecutive EEG samples, as acquired.
# header.stamp is the acquisition time of the FIRST sample of the chunk; it is never
# rewritten downstream, so every later stage can measure its latency against it.
Header header
uint64 first_sample      # index of the first sample in the recording (0-based)
float32 sample_rate      # Hz
string[] channels        # channel labels, in column order of data
uint32 n_samples         # rows of data
float32[] data           # n_samples x channels, sample-major (row = one sample), microvolts
