//! How close the fused path comes to the hardware: the GEMMs a training step or an action makes
//! ([`record_gemms`]), their floating-point operations ([`GemmTrace::flops`], 2·m·n·k each:
//! GEMMs are nearly all of the arithmetic; the elementwise passes, the codebook search and AdamW
//! are not counted), and the same calls replayed alone ([`replay_seconds`]): the speed this
//! machine's GEMM kernel reaches on exactly those shapes, strides and reuse of memory, which is
//! the step's ceiling.

use super::kernels::{gemm_into, GemmCall, Mat, OperandAt, Recorded, RECORDED};
use std::collections::HashMap;

/// The GEMMs recorded by [`record_gemms`], in order, with where their operands lived.
#[derive(Clone, Debug, Default)]
pub struct GemmTrace {
    records: Vec<Recorded>,
}

impl GemmTrace {
    /// The calls' shapes.
    pub fn calls(&self) -> Vec<GemmCall> {
        self.records.iter().map(Recorded::call).collect()
    }
    pub fn len(&self) -> usize {
        self.records.len()
    }
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }
    /// Floating-point operations: a multiply and an add per term, 2·m·n·k a call.
    pub fn flops(&self) -> f64 {
        self.records
            .iter()
            .map(|r| 2.0 * r.m as f64 * r.n as f64 * r.k as f64)
            .sum()
    }
    /// One contiguous `n × n × n` GEMM on operands of its own: the kernel's best case.
    pub fn square(n: usize) -> Self {
        let contiguous = |addr: usize, rows: usize, cols: usize| OperandAt {
            addr,
            extent: rows * cols,
            rs: cols,
            cs: 1,
        };
        GemmTrace {
            records: vec![Recorded {
                m: n,
                n,
                k: n,
                accumulate: false,
                a: contiguous(1, n, n),
                b: contiguous(2, n, n),
                dst: contiguous(3, n, n),
            }],
        }
    }
}

/// Runs `f` and returns what it returned with every GEMM the fused path made on this thread
/// meanwhile. Only this thread's calls are seen (a fused trainer or policy with one thread runs
/// on the caller's); a recording inside another one keeps its calls to itself.
pub fn record_gemms<T>(f: impl FnOnce() -> T) -> (T, GemmTrace) {
    let outer = RECORDED.with(|r| r.borrow_mut().replace(Vec::new()));
    let out = f();
    let records = RECORDED.with(|r| std::mem::replace(&mut *r.borrow_mut(), outer));
    (
        out,
        GemmTrace {
            records: records.unwrap_or_default(),
        },
    )
}

/// A thread's memory for a replay: one buffer per address the recording saw (weights used by
/// many calls, pooled buffers used again), as long as its longest use.
struct Arena {
    buffers: HashMap<usize, Vec<f32>>,
}

impl Arena {
    fn new(trace: &GemmTrace) -> Self {
        let mut sizes: HashMap<usize, usize> = HashMap::new();
        for r in &trace.records {
            for o in [r.a, r.b, r.dst] {
                let e = sizes.entry(o.addr).or_default();
                *e = (*e).max(o.extent);
            }
        }
        // Small values that neither overflow nor reach subnormals over repeated accumulation.
        let buffers = sizes
            .into_iter()
            .map(|(addr, n)| {
                let v = (0..n)
                    .map(|i| ((i * 7 + addr % 5) % 13) as f32 * 1e-3 - 6e-3)
                    .collect();
                (addr, v)
            })
            .collect();
        Arena { buffers }
    }

    fn run(&mut self, trace: &GemmTrace) {
        for r in &trace.records {
            // The destination never shares an address with an operand (the call borrowed it
            // mutably), so it can be taken out while the operands are read.
            let mut dst = self.buffers.remove(&r.dst.addr).expect("sized in new");
            {
                let a = Mat::strided(&self.buffers[&r.a.addr], r.m, r.k, r.a);
                let b = Mat::strided(&self.buffers[&r.b.addr], r.k, r.n, r.b);
                gemm_into(&mut dst, a, b, r.accumulate);
            }
            self.buffers.insert(r.dst.addr, dst);
        }
    }
}

/// Seconds for one pass over `trace` when `threads` threads each replay all of it at the same
/// time on memory of their own (the median of `repeats` timed rounds, each at least
/// `min_seconds` long): `threads · trace.flops() / seconds` is what the GEMM kernel reaches on
/// these calls with that many cores busy. Returns 0 for an empty trace.
pub fn replay_seconds(trace: &GemmTrace, threads: usize, repeats: usize, min_seconds: f64) -> f64 {
    if trace.is_empty() {
        return 0.0;
    }
    let threads = threads.max(1);
    let mut arenas: Vec<Arena> = (0..threads).map(|_| Arena::new(trace)).collect();
    let passes = |arena: &mut Arena, n: usize| {
        for _ in 0..n {
            arena.run(trace);
        }
    };
    // Calibrate on one thread (after a first pass that touches the memory).
    passes(&mut arenas[0], 1);
    let t0 = std::time::Instant::now();
    passes(&mut arenas[0], 1);
    let one = t0.elapsed().as_secs_f64().max(1e-9);
    let n = ((min_seconds / one).ceil() as usize).clamp(1, 1_000_000);
    let mut rounds = Vec::with_capacity(repeats.max(1));
    for _ in 0..repeats.max(1) {
        let barrier = std::sync::Barrier::new(threads);
        let t0 = std::time::Instant::now();
        std::thread::scope(|s| {
            for arena in arenas.iter_mut() {
                let barrier = &barrier;
                s.spawn(move || {
                    barrier.wait();
                    passes(arena, n);
                });
            }
        });
        rounds.push(t0.elapsed().as_secs_f64() / n as f64);
    }
    rounds.sort_by(|a, b| a.total_cmp(b));
    rounds[rounds.len() / 2]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gemm(a: &[f32], b: &[f32], dst: &mut [f32], n: usize) {
        gemm_into(dst, Mat::new(a, n, n), Mat::new(b, n, n), false);
    }

    /// A recording sees only the calls made inside it (a nested one keeps its own), keeps where
    /// their operands lived, and a replay reuses memory as they did and takes time.
    #[test]
    fn a_recording_sees_its_own_calls_and_a_replay_takes_time() {
        let ((), empty) = record_gemms(|| ());
        assert!(empty.is_empty());
        let (w, x) = (vec![0.5f32; 16], vec![1.0f32; 16]);
        let (mut y, mut z) = (vec![0f32; 16], vec![0f32; 9]);
        let ((), outer) = record_gemms(|| {
            let ((), inner) = record_gemms(|| gemm(&w, &x, &mut y, 4));
            assert_eq!(inner.calls(), GemmTrace::square(4).calls());
            gemm(&w, &y, &mut z, 3);
            gemm(&w, &x, &mut z, 3);
        });
        assert_eq!(outer.calls(), vec![GemmTrace::square(3).calls()[0]; 2]);
        assert_eq!(outer.flops(), 2.0 * 2.0 * 27.0);
        assert_eq!(GemmTrace::square(10).flops(), 2000.0);
        // w is read by both calls and z written by both: four buffers (w, y, x, z), not six.
        assert_eq!(Arena::new(&outer).buffers.len(), 4);
        assert_eq!(replay_seconds(&GemmTrace::default(), 1, 1, 0.01), 0.0);
        let s = replay_seconds(&outer, 2, 3, 0.005);
        assert!(s > 0.0 && s < 0.01, "{s} s per pass");
    }
}
