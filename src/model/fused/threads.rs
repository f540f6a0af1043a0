//! Thread counts and the rayon pools that the fused trainer and policies share.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// `RAYON_NUM_THREADS` when set (as candle), else the available parallelism; at most
/// [`crate::limits::max_threads`] (each thread holds a gradient buffer of every weight).
pub fn default_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
        .min(crate::limits::max_threads())
}

/// A rayon pool of `threads` threads (none for 1), shared by every trainer and policy that asks
/// for that many, so that making many policies does not make many threads.
pub(super) fn make_pool(threads: usize) -> Option<Arc<rayon::ThreadPool>> {
    static POOLS: std::sync::OnceLock<Mutex<HashMap<usize, Arc<rayon::ThreadPool>>>> =
        std::sync::OnceLock::new();
    if threads <= 1 {
        return None;
    }
    let mut pools = POOLS
        .get_or_init(|| Mutex::new(HashMap::new()))
        .lock()
        .unwrap();
    if let Some(p) = pools.get(&threads) {
        return Some(p.clone());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("lcsd-model-{i}"))
        .build()
        .ok()
        .map(Arc::new)?;
    pools.insert(threads, pool.clone());
    Some(pool)
}

/// The number of threads candle's CPU matmuls use, set for as long as it lives: candle reads
/// `RAYON_NUM_THREADS` at every matmul (and splits it over the current rayon pool), so this sets
/// that variable and puts the old value back when dropped.
///
/// Used where rayon already runs work in parallel above candle (the evaluator's chunks of
/// environments, the DT benchmark's thread counts): a matmul that splits itself again inside a
/// busy pool waits on its own tasks, and a batched DT evaluation on 2 threads measured 6.7x
/// slower with the variable unset than at 1 (414 s against 62 s for 128 GoToSeq episodes).
/// Like every change of the environment it must not race another thread's `set_var`; the
/// evaluator and the benchmark set it from the thread that starts their pool, before the work.
#[must_use = "the setting lasts only as long as the guard"]
pub struct CandleThreads {
    before: Option<std::ffi::OsString>,
}

impl CandleThreads {
    /// Candle's matmuls on `threads` threads (at least 1) until the guard is dropped.
    pub fn set(threads: usize) -> CandleThreads {
        let before = std::env::var_os("RAYON_NUM_THREADS");
        std::env::set_var("RAYON_NUM_THREADS", threads.max(1).to_string());
        CandleThreads { before }
    }

    /// Candle's share when `chunks` pieces of work run in parallel on `threads` threads: the
    /// threads the chunks leave over (1 when there are at least as many chunks as threads).
    pub fn for_chunks(threads: usize, chunks: usize) -> CandleThreads {
        CandleThreads::set(threads / threads.min(chunks).max(1))
    }
}

impl Drop for CandleThreads {
    fn drop(&mut self) {
        match self.before.take() {
            Some(v) => std::env::set_var("RAYON_NUM_THREADS", v),
            None => std::env::remove_var("RAYON_NUM_THREADS"),
        }
    }
}
