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
