//! NumPy-compatible random number generator, so that level generation draws exactly the numbers
//! MiniGrid draws for the same seed.
//!
//! Gymnasium seeds every MiniGrid env with
//! `np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))` and MiniGrid's helpers
//! (`_rand_int`, `_rand_float`, `_rand_bool`, `_rand_elem`, `_rand_subset`) sit on top of
//! `Generator.integers` and `Generator.uniform`. [`NpRng`] re-implements that stack bit for bit:
//!
//! - `SeedSequence` entropy pool mixing and `generate_state` (the seed as a Python int, split into
//!   32-bit little-endian words);
//! - PCG64 (128-bit LCG with XSL-RR output), including numpy's `next_uint32` buffering, where one
//!   64-bit output serves two 32-bit draws (low half first) and the spare half survives other draws;
//! - `integers` with numpy's choice of Lemire's rejection method: the 32-bit variant (buffered
//!   `uint32`) whenever the range fits in 32 bits, the 64-bit variant otherwise;
//! - `uniform` as `lo + (hi - lo) * next_double`, with `next_double` taking the top 53 bits of a
//!   raw 64-bit output.
//!
//! See `../shared/PORTING_NOTES.md` §10. The unit tests compare against values produced by
//! numpy 2.4.6 and minigrid themselves.

/// PCG64's 128-bit LCG multiplier (`PCG_DEFAULT_MULTIPLIER_128`).
const PCG_MULT: u128 = 0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645;

/// `SeedSequence` constants (numpy `bit_generator.pyx`).
const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
/// `XSHIFT = 4 * 8 // 2` for 32-bit words.
const XSHIFT: u32 = 16;
/// `SeedSequence.pool_size` default.
const POOL_SIZE: usize = 4;

/// `SeedSequence(entropy).generate_state(4, np.uint64)` for entropy given as 32-bit words, with no
/// spawn key. These four words seed PCG64.
fn seed_sequence_state(entropy: &[u32]) -> [u64; 4] {
    // `hash_const` is shared by every `hashmix` call of one `mix_entropy` run.
    let mut hash_const = INIT_A;
    let mut hashmix = |value: u32| -> u32 {
        let mut v = value ^ hash_const;
        hash_const = hash_const.wrapping_mul(MULT_A);
        v = v.wrapping_mul(hash_const);
        v ^ (v >> XSHIFT)
    };
    let mix = |x: u32, y: u32| -> u32 {
        let r = MIX_MULT_L
            .wrapping_mul(x)
            .wrapping_sub(MIX_MULT_R.wrapping_mul(y));
        r ^ (r >> XSHIFT)
    };

    let mut pool = [0u32; POOL_SIZE];
    for (i, slot) in pool.iter_mut().enumerate() {
        *slot = hashmix(entropy.get(i).copied().unwrap_or(0));
    }
    for src in 0..POOL_SIZE {
        for dst in 0..POOL_SIZE {
            if src != dst {
                let h = hashmix(pool[src]);
                pool[dst] = mix(pool[dst], h);
            }
        }
    }
    // Entropy beyond the pool size is folded into every pool entry.
    for &word in entropy.iter().skip(POOL_SIZE) {
        for slot in pool.iter_mut() {
            let h = hashmix(word);
            *slot = mix(*slot, h);
        }
    }

    // generate_state: 8 uint32 words, viewed as 4 little-endian uint64.
    let mut hash_const = INIT_B;
    let mut words = [0u32; 8];
    for (i, w) in words.iter_mut().enumerate() {
        let mut v = pool[i % POOL_SIZE] ^ hash_const;
        hash_const = hash_const.wrapping_mul(MULT_B);
        v = v.wrapping_mul(hash_const);
        *w = v ^ (v >> XSHIFT);
    }
    let mut out = [0u64; 4];
    for (k, o) in out.iter_mut().enumerate() {
        *o = u64::from(words[2 * k]) | (u64::from(words[2 * k + 1]) << 32);
    }
    out
}

/// Python's conversion of a non-negative int seed to `SeedSequence` entropy: 32-bit little-endian
/// words, at least one (so 0 is `[0]` and `2**32 + 7` is `[7, 1]`).
fn seed_words(seed: u64) -> Vec<u32> {
    if seed == 0 {
        return vec![0];
    }
    let mut words = Vec::with_capacity(2);
    let mut n = seed;
    while n > 0 {
        words.push(n as u32);
        n >>= 32;
    }
    words
}

/// NumPy `Generator(PCG64(SeedSequence(seed)))`.
///
/// Cloning snapshots the full stream state, including the buffered 32-bit half.
#[derive(Clone, Debug)]
pub struct NpRng {
    /// PCG64 128-bit LCG state.
    state: u128,
    /// PCG64 increment (always odd).
    inc: u128,
    /// numpy's `has_uint32`/`uinteger`: the unused high half of the last 64-bit output drawn by
    /// [`NpRng::next_u32`]. It lives in the bit generator, so it persists across `uniform` and
    /// 64-bit draws exactly as in numpy.
    buffered_u32: Option<u32>,
}

impl NpRng {
    /// Same stream as `np.random.default_rng(seed)` / gymnasium's `np_random` for `reset(seed=seed)`,
    /// with `seed` taken as a Python int (seeds above 32 bits become several entropy words).
    pub fn from_seed(seed: u64) -> Self {
        Self::from_entropy_words(&seed_words(seed))
    }

    /// PCG64 seeded from `SeedSequence` entropy words; `pcg64_set_seed` uses the four state words
    /// as `initstate = g0 << 64 | g1` and `initseq = g2 << 64 | g3`.
    fn from_entropy_words(entropy: &[u32]) -> Self {
        let g = seed_sequence_state(entropy);
        let initstate = (u128::from(g[0]) << 64) | u128::from(g[1]);
        let initseq = (u128::from(g[2]) << 64) | u128::from(g[3]);
        // pcg_setseq_128_srandom_r
        let mut rng = NpRng {
            state: 0,
            inc: (initseq << 1) | 1,
            buffered_u32: None,
        };
        rng.step();
        rng.state = rng.state.wrapping_add(initstate);
        rng.step();
        rng
    }

    fn step(&mut self) {
        self.state = self.state.wrapping_mul(PCG_MULT).wrapping_add(self.inc);
    }

    /// PCG64 raw output (`bit_generator.random_raw()`): advance, then XSL-RR of the new state.
    /// Does not touch the buffered 32-bit half.
    pub fn next_u64(&mut self) -> u64 {
        self.step();
        let hi = (self.state >> 64) as u64;
        let lo = self.state as u64;
        (hi ^ lo).rotate_right((self.state >> 122) as u32)
    }

    /// numpy's `next_uint32` for PCG64: one 64-bit output serves two calls, low half first, then
    /// the high half.
    pub fn next_u32(&mut self) -> u32 {
        if let Some(high) = self.buffered_u32.take() {
            return high;
        }
        let x = self.next_u64();
        self.buffered_u32 = Some((x >> 32) as u32);
        x as u32
    }

    /// numpy's `next_double`: top 53 bits of a raw output scaled to [0, 1).
    fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// `Generator.integers(lo, hi)` (hi exclusive, default int64 dtype), exactly as numpy draws it.
    ///
    /// numpy reduces to `off + bounded(rng)` with the inclusive span `rng = hi - lo - 1`
    /// (`random_bounded_uint64_fill`): a span of 0 (`hi == lo + 1`) returns `lo` **without
    /// consuming randomness**; a span that fits in 32 bits uses 32-bit Lemire on the buffered
    /// `next_u32` (a span of exactly `u32::MAX` takes one raw `next_u32`); wider spans use 64-bit
    /// Lemire on `next_u64`. numpy's extra case for a span of `u64::MAX` cannot arise from `i64`
    /// bounds.
    ///
    /// numpy raises on `hi <= lo`; to stay panic-free in release builds this debug-asserts and
    /// returns `lo` without drawing.
    pub fn integers(&mut self, lo: i64, hi: i64) -> i64 {
        debug_assert!(hi > lo, "integers: empty range [{lo}, {hi})");
        if hi <= lo {
            return lo;
        }
        // Fits in u64 because hi > lo; arithmetic wraps like numpy's uint64 `off + value`.
        let span = (hi as u64).wrapping_sub(lo as u64).wrapping_sub(1);
        let value = if span == 0 {
            0
        } else if span < u64::from(u32::MAX) {
            u64::from(self.lemire_u32(span as u32))
        } else if span == u64::from(u32::MAX) {
            u64::from(self.next_u32())
        } else {
            self.lemire_u64(span)
        };
        (lo as u64).wrapping_add(value) as i64
    }

    /// `buffered_bounded_lemire_uint32`: uniform in `0..=rng`, `rng < u32::MAX`.
    fn lemire_u32(&mut self, rng: u32) -> u32 {
        let rng_excl = rng + 1;
        let mut m = u64::from(self.next_u32()) * u64::from(rng_excl);
        let mut leftover = m as u32;
        if leftover < rng_excl {
            let threshold = (u32::MAX - rng) % rng_excl;
            while leftover < threshold {
                m = u64::from(self.next_u32()) * u64::from(rng_excl);
                leftover = m as u32;
            }
        }
        (m >> 32) as u32
    }

    /// `bounded_lemire_uint64`: uniform in `0..=rng`, `rng < u64::MAX`.
    fn lemire_u64(&mut self, rng: u64) -> u64 {
        let rng_excl = rng + 1;
        let mut m = u128::from(self.next_u64()) * u128::from(rng_excl);
        let mut leftover = m as u64;
        if leftover < rng_excl {
            let threshold = (u64::MAX - rng) % rng_excl;
            while leftover < threshold {
                m = u128::from(self.next_u64()) * u128::from(rng_excl);
                leftover = m as u64;
            }
        }
        (m >> 64) as u64
    }

    /// `Generator.uniform(lo, hi)`: `lo + (hi - lo) * next_double` (one raw 64-bit output; the
    /// buffered 32-bit half is left alone). Like numpy, the bounds are not validated.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let range = hi - lo;
        lo + range * self.next_f64()
    }

    /// MiniGrid `_rand_int(low, high)` = `np_random.integers(low, high)`.
    pub fn rand_int(&mut self, lo: i64, hi: i64) -> i64 {
        self.integers(lo, hi)
    }

    /// MiniGrid `_rand_float(low, high)` = `np_random.uniform(low, high)`.
    pub fn rand_float(&mut self, lo: f64, hi: f64) -> f64 {
        self.uniform(lo, hi)
    }

    /// MiniGrid `_rand_bool()` = `np_random.integers(0, 2) == 0` (so a drawn 0 means `true`).
    pub fn rand_bool(&mut self) -> bool {
        self.integers(0, 2) == 0
    }

    /// MiniGrid `_rand_elem(items)` = `items[integers(0, len(items))]`.
    ///
    /// # Panics
    /// If `items` is empty (Python raises as well).
    pub fn rand_elem<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        assert!(!items.is_empty(), "rand_elem: empty slice");
        &items[self.integers(0, items.len() as i64) as usize]
    }

    /// MiniGrid `_rand_subset(items, k)`: `k` repeated `_rand_elem` draws from a shrinking copy,
    /// each pick removed before the next draw; returns picks in draw order.
    ///
    /// Python removes with `lst.remove(elem)` (first element equal to the pick); this removes the
    /// picked index, which is the same whenever the items are pairwise distinct, as in every
    /// MiniGrid/BabyAI call (distinct colour names, objects compared by identity).
    ///
    /// # Panics
    /// If `k > items.len()` (MiniGrid asserts the same).
    pub fn rand_subset<T: Clone>(&mut self, items: &[T], k: usize) -> Vec<T> {
        assert!(k <= items.len(), "rand_subset: k = {k} > {}", items.len());
        let mut pool: Vec<T> = items.to_vec();
        let mut out = Vec::with_capacity(k);
        while out.len() < k {
            let idx = self.integers(0, pool.len() as i64) as usize;
            out.push(pool.remove(idx));
        }
        out
    }
}

#[cfg(test)]
mod tests;
