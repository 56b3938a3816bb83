//! How the CPU work shares the cores: candle's own element-wise ops on the calling thread, everything heavy
//! (GEMMs, the fused ops) on rayon's pool.

/// Runs candle's element-wise CPU ops on the calling thread (`CANDLE_NUM_THREADS=1`) unless the variable is
/// set. candle otherwise keeps a pool of as many threads as cores that spin between ops beside rayon's
/// threads; on 2 cores that cost a ResNet34 training step 20–30 % (the `train_step` benchmark with the
/// variable at 1 and 2), and it leaves the results' bits unchanged. Call it first, while the process has
/// one thread: candle reads the variable when its pool starts.
pub fn candle_ops_on_the_calling_thread() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
}
