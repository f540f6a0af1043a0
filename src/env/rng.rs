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
mod tests {
    use super::*;

    // Reference vectors from numpy 2.4.6 and minigrid (a venv outside the repository), with
    // `g = lambda s: np.random.Generator(np.random.PCG64(np.random.SeedSequence(s)))`:
    // - RAW: `g(s).bit_generator.random_raw(8)` for each seed.
    // - SEED_STATE: `np.random.SeedSequence(s).generate_state(4, np.uint64)` for
    //   s in [0, 5, 2**32 + 7, 2**150 + 3, 2**200 - 1], entropy words = s in 32-bit LE words.
    // - MIXED: `r = g(s)`; for i in range(200): `op = OPS[i % 12]`; `r.uniform(0, 1)` if op is None
    //   else `int(r.integers(*op))`; ints and floats listed separately, in draw order.
    // - MINIGRID: `env = gym.make("BabyAI-GoToLocal-v0").unwrapped; env.np_random = g(s)`, then
    //   `env._rand_subset(COLOR_NAMES, 4)`, `env._rand_bool()`, `env._rand_subset(list(range(10)), 3)`,
    //   `env._rand_float(0, 1)`, `env._rand_elem(COLOR_NAMES)`, `env._rand_subset(COLOR_NAMES, 6)`,
    //   `env._rand_int(3, 9)`, `env._rand_subset(list(range(3)), 2)`,
    //   `[env._rand_bool() for _ in range(8)]`, `env._rand_float(2.5, 7.0)`,
    //   `env._rand_subset(list(range(50)), 5)`.
    // - WIDE: `r = g(7)`; two `int(r.integers(lo, hi))` per listed range, then
    //   `r.bit_generator.random_raw()` (WIDE_FINAL_RAW).
    // - REJECT: same with `r = g(99)` and ranges whose Lemire rejection rate is about 1/2 (numpy
    //   consumed 32 raw outputs where 18 would do without rejection).
    // - UNIFORM_WIDE: `r = g(5)`; `[r.uniform(-3.7, 11.3) for _ in range(20)]`.

    /// Pattern of draws for MIXED: `(lo, hi)` for `integers`, `None` for `uniform(0, 1)`.
    const OPS: [Option<(i64, i64)>; 12] = [
        Some((1, 2)),
        Some((0, 2)),
        Some((0, 3)),
        None,
        Some((0, 4)),
        Some((0, 6)),
        Some((0, 7)),
        Some((1, 7)),
        None,
        Some((0, 22)),
        Some((0, 1000)),
        Some((0, 1 << 31)),
    ];

    /// `sorted(COLORS)` as in MiniGrid's `COLOR_NAMES`.
    const COLOR_NAMES: [&str; 6] = ["blue", "green", "grey", "purple", "red", "yellow"];

    struct MiniGridRef {
        seed: u64,
        colors4: [&'static str; 4],
        bool1: bool,
        range10_3: [i32; 3],
        float01: f64,
        elem: &'static str,
        colors6: [&'static str; 6],
        int_3_9: i64,
        range3_2: [i32; 2],
        bools: [bool; 8],
        float_2_5_7: f64,
        range50_5: [i32; 5],
    }

    const RAW: [(u64, [u64; 8]); 6] = [
        (
            0,
            [
                0xa30febcfd9c2825f,
                0x4510bdf882d9d721,
                0x0a7d3da94ecde8b8,
                0x043b27b61342f01d,
                0xd0327a782cde513b,
                0xe9aa5979a6401c4e,
                0x9b4c7b7180edb27f,
                0xbac0495ff8829a45,
            ],
        ),
        (
            1,
            [
                0x8306bdf37922e4ff,
                0xf35196bbc152a866,
                0x24e7a4f608ec18cd,
                0xf2dab0aed2ac6fd2,
                0x4fd42fa03fcd72a9,
                0x6c5f1f45de787048,
                0xd3e4513345ee6d24,
                0x68c1464c41ca3aca,
            ],
        ),
        (
            42,
            [
                0xc621fbcd16d92688,
                0x705a5661a791ffc1,
                0xdbcd12c26eda1624,
                0xb286b60e1600888d,
                0x181c01b5339381eb,
                0xf9c262ed86c7538c,
                0xc2da0d2fbc5a4471,
                0xc93b82a3b7ac9740,
            ],
        ),
        (
            12345,
            [
                0x3a32b18db2ffc19d,
                0x51171315c9e4c4de,
                0xcc2024823444efd9,
                0xad1f06aea486e910,
                0x641fc168fd0b7b0d,
                0x55334b27d6e48f43,
                0x992ac3319147e59d,
                0x2fcdcfc436908a5f,
            ],
        ),
        (
            4294967303,
            [
                0xc527f515dec95ccd,
                0x1ca7438de0381dec,
                0x3068b5844246d312,
                0x28f2d3f9382089e3,
                0x6e95823b89712074,
                0x807146f093a9e2fe,
                0xfe29e227da8295df,
                0x4e6f004e5ed0d868,
            ],
        ),
        (
            9223372036854775813,
            [
                0x7af08e89d1f1456d,
                0xe777e80c301c2fd6,
                0xa44875755450c1c0,
                0x0ff81ef497d16368,
                0x2befa4de3ad25e6f,
                0xc7559f58074b74c6,
                0xb8372d815fa55e90,
                0x948c8d056a6c7db8,
            ],
        ),
    ];
    const SEED_STATE: [(&[u32], [u64; 4]); 5] = [
        (
            &[0x00000000],
            [
                0xdb2cd7e7b0f478be,
                0xabf4641a2c71ba49,
                0x20c6ed6d9d7b8d41,
                0x2c4099de223c39d4,
            ],
        ),
        (
            &[0x00000005],
            [
                0xaf4c069d0100b467,
                0x3df59fb9887ebd60,
                0x57b7bdc649b55a52,
                0x278105bd968811a6,
            ],
        ),
        (
            &[0x00000007, 0x00000001],
            [
                0x5c15e68f16073898,
                0x473d7918d1803233,
                0xf3e9cae3c4907c0f,
                0xdd958930099c820f,
            ],
        ),
        (
            &[0x00000003, 0x00000000, 0x00000000, 0x00000000, 0x00400000],
            [
                0x1b5310f00088170d,
                0xc3cc3f875b8f7f85,
                0x6d391f3a5458a91d,
                0x99c620ed0005d6ff,
            ],
        ),
        (
            &[
                0xffffffff, 0xffffffff, 0xffffffff, 0xffffffff, 0xffffffff, 0xffffffff, 0x000000ff,
            ],
            [
                0x348b1e0ce75f9964,
                0x41c954e700c04c5b,
                0x450ad58d743639cd,
                0x2f782da677b13b4a,
            ],
        ),
    ];
    const MIXED: [(u64, &[i64], &[f64]); 6] = [
        (
            0,
            &[
                1, 1, 1, 1, 0, 0, 1, 14, 912, 1081530687, 1, 1, 2, 2, 3, 6, 2, 17, 394, 1841261663,
                1, 1, 0, 3, 1, 0, 6, 1, 299, 1033071480, 1, 0, 1, 0, 0, 4, 4, 14, 764, 823941273,
                1, 0, 2, 1, 4, 6, 4, 15, 388, 1879383517, 1, 0, 1, 2, 2, 2, 3, 10, 72, 2005843177,
                1, 1, 1, 1, 1, 5, 4, 16, 391, 704750837, 1, 1, 0, 0, 0, 0, 3, 18, 316, 514041964,
                1, 1, 2, 2, 2, 4, 1, 19, 796, 1514711734, 1, 0, 2, 0, 5, 1, 6, 1, 898, 641445060,
                1, 1, 2, 3, 5, 0, 3, 11, 629, 1640650567, 1, 1, 1, 1, 1, 3, 1, 9, 349, 2136953473,
                1, 1, 2, 3, 4, 2, 3, 5, 785, 166879142, 1, 0, 0, 2, 5, 6, 2, 2, 970, 1991627721, 1,
                1, 2, 0, 5, 0, 6, 7, 148, 1109958448, 1, 1, 1, 3, 1, 3, 2, 5, 139, 1983265916, 1,
                1, 0, 2, 2, 1, 6,
            ],
            &[
                0.2697867137638703,
                0.8132702392002724,
                0.5436249914654229,
                0.002738500170148095,
                0.7296554464299441,
                0.5414612202490917,
                0.12428327649956394,
                0.6153851114812539,
                0.9808353387762301,
                0.6884467305709401,
                0.5253543224757259,
                0.8894878343490003,
                0.5715298307297609,
                0.33791122550713326,
                0.6231871446860424,
                0.7870983074886834,
                0.05856803480519435,
                0.450339366649287,
                0.4045518398215282,
                0.5803323859868507,
                0.1995154439682133,
                0.10549527957022953,
                0.9545904936907372,
                0.6202134520153778,
                0.4600451393090961,
                0.5293121601967704,
                0.7111428779897498,
                0.7290151170763094,
                0.014706304965369288,
                0.9572101796109636,
                0.8223738275430704,
                0.8018805787183079,
                0.5389344076221869,
            ],
        ),
        (
            1,
            &[
                1, 0, 1, 0, 0, 5, 6, 19, 423, 586626706, 1, 1, 0, 1, 0, 0, 6, 16, 817, 708093469,
                1, 0, 2, 0, 2, 6, 1, 19, 203, 1078591222, 1, 0, 0, 3, 2, 3, 1, 21, 92, 1556474546,
                1, 0, 1, 2, 0, 2, 6, 6, 115, 911820706, 1, 1, 1, 3, 4, 6, 3, 0, 872, 986416297, 1,
                0, 0, 3, 5, 1, 4, 7, 839, 1248920238, 1, 1, 2, 2, 0, 1, 4, 18, 759, 1690277811, 1,
                1, 0, 1, 1, 3, 1, 14, 861, 1803912903, 1, 1, 0, 1, 5, 0, 6, 14, 413, 1794371229, 1,
                1, 0, 2, 3, 5, 5, 19, 150, 90638392, 1, 0, 1, 3, 3, 4, 6, 0, 453, 1973727781, 1, 1,
                2, 0, 3, 1, 2, 19, 211, 1871892949, 1, 1, 0, 0, 2, 1, 1, 8, 31, 1484634978, 1, 1,
                0, 2, 0, 4, 2, 13, 105, 781986533, 1, 1, 2, 1, 3, 4, 1, 9, 316, 1357499828, 1, 0,
                2, 3, 3, 6, 2,
            ],
            &[
                0.9504636963259353,
                0.31183145201048545,
                0.5495936876730595,
                0.5381433132192782,
                0.303194829291645,
                0.40311298644712923,
                0.2804087579860399,
                0.9616571936637868,
                0.2768912040453708,
                0.5160685855478787,
                0.6130033010530405,
                0.5285892632600216,
                0.641328169139375,
                0.2600974477372232,
                0.7530302077021779,
                0.6832869060032571,
                0.80236416113453,
                0.8552269742870702,
                0.2740483886137183,
                0.719909383508693,
                0.2152181671629736,
                0.9636708728449709,
                0.4227169069454373,
                0.6734598871529389,
                0.8855202667099468,
                0.7685169988962544,
                0.8254878133935558,
                0.3167381665569643,
                0.39625616221698645,
                0.42118881422895527,
                0.7252939380762389,
                0.8673205056421992,
                0.341794723940113,
            ],
        ),
        (
            42,
            &[
                1, 0, 2, 1, 5, 0, 5, 11, 975, 1580016184, 1, 1, 2, 3, 5, 3, 4, 8, 781, 1382689816,
                1, 0, 2, 1, 1, 0, 4, 18, 827, 594336918, 1, 1, 0, 3, 0, 6, 3, 19, 759, 417983442,
                1, 0, 1, 2, 0, 5, 5, 8, 967, 882294417, 1, 0, 2, 1, 4, 1, 3, 2, 330, 487284116, 1,
                1, 2, 0, 4, 4, 5, 16, 832, 934620677, 1, 1, 2, 1, 1, 4, 4, 3, 804, 15810353, 1, 1,
                2, 1, 4, 1, 5, 11, 568, 80020205, 1, 0, 0, 0, 3, 3, 6, 12, 574, 1363047213, 1, 1,
                1, 3, 1, 4, 1, 21, 214, 593883019, 1, 0, 2, 3, 4, 0, 6, 6, 434, 1421454891, 1, 0,
                1, 3, 3, 2, 3, 7, 166, 717885406, 1, 0, 0, 0, 4, 3, 5, 3, 938, 327087749, 1, 0, 2,
                0, 2, 1, 2, 13, 361, 2060924130, 1, 0, 1, 0, 2, 6, 3, 15, 764, 2081290422, 1, 0, 2,
                3, 2, 5, 2,
            ],
            &[
                0.4388784397520523,
                0.09417734788764953,
                0.12811363267554587,
                0.9267649888486018,
                0.44341419882733113,
                0.06381725610417532,
                0.35452596812986836,
                0.7783834970737619,
                0.04380376578722878,
                0.7447621559078171,
                0.4695558112758079,
                0.47570492622593374,
                0.43715191887233074,
                0.31236664138204107,
                0.2883281039302441,
                0.19990820247510832,
                0.6648508565920321,
                0.45891577553833995,
                0.6684029617904717,
                0.7649988574160256,
                0.5592071607454135,
                0.43671738923236236,
                0.23393948586534075,
                0.2935937577666836,
                0.7838982091064135,
                0.8140203846660347,
                0.7223593505964503,
                0.5010447751033635,
                0.4461562755740307,
                0.6302825931188885,
                0.9618976645495145,
                0.2658699614595196,
                0.7168901891589956,
            ],
        ),
        (
            12345,
            &[
                1, 1, 0, 0, 4, 4, 5, 18, 332, 1218704078, 1, 1, 0, 0, 3, 6, 5, 5, 732, 1432881519,
                1, 0, 0, 0, 5, 3, 5, 2, 733, 1662748501, 1, 0, 2, 0, 4, 2, 3, 10, 558, 1751866486,
                1, 0, 0, 0, 0, 0, 4, 14, 601, 712292068, 1, 1, 1, 2, 4, 6, 4, 12, 552, 1062978507,
                1, 0, 0, 2, 3, 6, 2, 10, 257, 623566272, 1, 0, 1, 1, 0, 0, 1, 13, 610, 146217199,
                1, 1, 1, 1, 1, 6, 3, 17, 217, 1647913985, 1, 0, 1, 1, 0, 2, 6, 6, 837, 1036722626,
                1, 1, 0, 2, 1, 4, 6, 1, 862, 1084556789, 1, 0, 0, 3, 4, 1, 6, 16, 344, 183763895,
                1, 0, 1, 0, 3, 0, 2, 12, 684, 1763790483, 1, 0, 2, 3, 1, 4, 5, 6, 256, 20856635, 1,
                0, 0, 3, 5, 4, 3, 10, 275, 1488505755, 1, 1, 0, 0, 2, 1, 1, 5, 472, 437587580, 1,
                0, 1, 0, 3, 0, 3,
            ],
            &[
                0.31675833970975287,
                0.391109550601909,
                0.6727560440146213,
                0.9488811518333182,
                0.4418396661678128,
                0.3264728640701121,
                0.15989560107504752,
                0.26642102829077097,
                0.12946907617720027,
                0.8547419043740013,
                0.8605513173932924,
                0.9376729587677569,
                0.4517787074747607,
                0.9034540068082391,
                0.355446479944286,
                0.2823827074251183,
                0.17632632028120343,
                0.1502023410627008,
                0.25523235381950027,
                0.26057921249129756,
                0.49563059667304066,
                0.18013059009503507,
                0.6111204038305652,
                0.2492605695349125,
                0.5369683310323355,
                0.24816448985645245,
                0.42869438153999184,
                0.1789628552928676,
                0.8700006787716521,
                0.37874949480925335,
                0.40873389886185485,
                0.7800078563342119,
                0.36699414205166747,
            ],
        ),
        (
            4294967303,
            &[
                1, 1, 2, 1, 1, 1, 1, 12, 501, 1832995567, 1, 1, 1, 1, 2, 3, 4, 5, 68, 1679966314,
                1, 1, 2, 3, 2, 3, 3, 17, 209, 965626690, 1, 1, 1, 1, 3, 0, 1, 8, 549, 49675480, 1,
                0, 1, 3, 1, 6, 1, 21, 976, 1689918116, 1, 0, 0, 2, 4, 3, 1, 1, 656, 1217194952, 1,
                0, 1, 1, 4, 1, 3, 3, 390, 1330191755, 1, 0, 2, 3, 0, 1, 5, 16, 323, 718126698, 1,
                0, 2, 0, 5, 3, 4, 18, 57, 98255380, 1, 1, 0, 1, 1, 6, 1, 16, 972, 1316495801, 1, 1,
                0, 3, 4, 6, 6, 9, 346, 989669019, 1, 0, 0, 2, 3, 5, 6, 13, 876, 1698065847, 1, 1,
                2, 0, 1, 3, 5, 19, 139, 95513572, 1, 1, 0, 3, 5, 4, 6, 1, 620, 1327341790, 1, 1, 1,
                1, 2, 3, 5, 4, 642, 1654816541, 1, 0, 0, 2, 0, 4, 3, 15, 456, 930534658, 1, 1, 0,
                2, 3, 5, 4,
            ],
            &[
                0.1119272443176843,
                0.43196882203614395,
                0.32585403002444413,
                0.03557349128265652,
                0.8458644543103364,
                0.5213835466475704,
                0.5147604082463657,
                0.12867248856582258,
                0.09262878399465901,
                0.8186355332655276,
                0.7427759760437634,
                0.22530247958462002,
                0.7146622826309764,
                0.47113054387509834,
                0.5695941781670033,
                0.15860501786478143,
                0.08549917205984836,
                0.7364298016119821,
                0.84919767921771,
                0.012200728845352393,
                0.6942969916972219,
                0.30694087584810126,
                0.5699406340733484,
                0.3507900474725939,
                0.46679329970706795,
                0.10625737662144275,
                0.07739652946219,
                0.902094509669161,
                0.7205877833430803,
                0.21009173558650374,
                0.1910393843598195,
                0.18994657411902804,
                0.7320837914137052,
            ],
        ),
        (
            9223372036854775813,
            &[
                1, 1, 1, 1, 3, 4, 1, 0, 778, 802336584, 1, 1, 1, 2, 5, 2, 6, 6, 735, 718636444, 1,
                1, 2, 3, 3, 2, 6, 9, 751, 381834769, 1, 0, 1, 0, 3, 6, 1, 3, 908, 67507327, 1, 1,
                2, 2, 1, 3, 5, 13, 274, 564437765, 1, 1, 0, 3, 4, 3, 5, 0, 575, 1744372900, 1, 0,
                2, 2, 2, 0, 4, 18, 754, 484145758, 1, 1, 0, 0, 5, 4, 4, 7, 834, 1789197810, 1, 0,
                2, 1, 5, 3, 1, 11, 784, 18518401, 1, 1, 2, 3, 1, 2, 2, 20, 777, 683798994, 1, 0, 0,
                0, 5, 6, 4, 20, 353, 260417449, 1, 0, 1, 3, 4, 3, 3, 15, 157, 1085273471, 1, 1, 2,
                2, 5, 3, 4, 9, 291, 1218254189, 1, 0, 1, 3, 1, 4, 5, 9, 44, 1393998605, 1, 1, 2, 1,
                0, 4, 4, 16, 541, 1381525602, 1, 1, 1, 2, 5, 0, 6, 20, 599, 1255858135, 1, 0, 2, 3,
                0, 5, 3,
            ],
            &[
                0.9041733770137489,
                0.17162542748958154,
                0.29290625431183204,
                0.5761528142636256,
                0.2838408349271315,
                0.2242198274337026,
                0.8132309795132755,
                0.9444055744867587,
                0.14750986826453039,
                0.18261294010110607,
                0.1802398290390438,
                0.6228337995903345,
                0.5007289326399395,
                0.5817725464093728,
                0.16310549321871048,
                0.5255227679084391,
                0.4643157260352574,
                0.9816556341128904,
                0.14736801396710464,
                0.9293640784002268,
                0.4665703337543011,
                0.042879956163417665,
                0.16929693813886915,
                0.7358057549498906,
                0.21560800375680522,
                0.2089285144460412,
                0.9916088911748127,
                0.8546511186696264,
                0.7188504571820591,
                0.7260688511415099,
                0.8164477460947992,
                0.7694638336867745,
                0.19931518656506753,
            ],
        ),
    ];
    const MINIGRID: [MiniGridRef; 3] = [
        MiniGridRef {
            seed: 0,
            colors4: ["yellow", "purple", "grey", "blue"],
            bool1: true,
            range10_3: [0, 1, 2],
            float01: 0.8132702392002724,
            elem: "purple",
            colors6: ["yellow", "grey", "purple", "red", "green", "blue"],
            int_3_9: 6,
            range3_2: [1, 2],
            bools: [false, true, false, false, true, true, false, false],
            float_2_5_7: 5.783449508934748,
            range50_5: [1, 42, 9, 5, 43],
        },
        MiniGridRef {
            seed: 3,
            colors4: ["red", "blue", "green", "grey"],
            bool1: true,
            range10_3: [8, 7, 4],
            float01: 0.09412864224039919,
            elem: "green",
            colors6: ["grey", "red", "green", "blue", "purple", "yellow"],
            int_3_9: 7,
            range3_2: [2, 0],
            bools: [true, true, true, false, false, true, true, false],
            float_2_5_7: 5.820270042814721,
            range50_5: [29, 38, 47, 37, 13],
        },
        MiniGridRef {
            seed: 1099511627777,
            colors4: ["blue", "green", "red", "grey"],
            bool1: false,
            range10_3: [5, 1, 4],
            float01: 0.28898188634415434,
            elem: "red",
            colors6: ["red", "green", "blue", "purple", "yellow", "grey"],
            int_3_9: 4,
            range3_2: [0, 2],
            bools: [false, true, true, true, false, false, false, false],
            float_2_5_7: 6.0398110563923995,
            range50_5: [42, 21, 48, 5, 20],
        },
    ];
    const WIDE: [(i64, i64, i64); 18] = [
        (0, 4294967296, 4058335883),
        (0, 4294967296, 2684764585),
        (0, 4294967297, 3853503933),
        (0, 4294967297, 3331544672),
        (0, 1099511627776, 247617924053),
        (0, 1099511627776, 330036320526),
        (-5, 5, -3),
        (-5, 5, 3),
        (i64::MIN, 9223372036854775807, -9126244311063483281),
        (i64::MIN, 9223372036854775807, 5925618423109387996),
        (1000000000000, 1000000000003, 1000000000000),
        (1000000000000, 1000000000003, 1000000000002),
        (0, 4294967295, 511457568),
        (0, 4294967295, 2009765318),
        (i64::MIN, -9223372036854775806, -9223372036854775807),
        (i64::MIN, -9223372036854775806, i64::MIN),
        (0, 4611686018427400249, 1284011502497227278),
        (0, 4611686018427400249, 1175378513906883590),
    ];
    const WIDE_FINAL_RAW: u64 = 0x71f08551fd8ec592;
    const REJECT: [(i64, i64, i64); 24] = [
        (0, 2147483649, 2022759187),
        (0, 2147483649, 1320494442),
        (0, 2147483649, 1220379519),
        (0, 2147483649, 615869797),
        (0, 2147483649, 1190804278),
        (0, 2147483649, 228466717),
        (0, 3221225473, 1965134395),
        (0, 3221225473, 1103985886),
        (0, 3221225473, 2997165074),
        (0, 3221225473, 966605252),
        (0, 3221225473, 792052260),
        (0, 3221225473, 1940830211),
        (i64::MIN, 1, -588177283984983086),
        (i64::MIN, 1, -2078494186038008229),
        (i64::MIN, 1, -8849205286232474187),
        (i64::MIN, 1, -2743112501427810938),
        (i64::MIN, 1, -5052077860092099809),
        (i64::MIN, 1, -1015881652819254234),
        (i64::MIN, 4611686018427387904, -3203737840283210589),
        (i64::MIN, 4611686018427387904, -1124609688473705727),
        (i64::MIN, 4611686018427387904, -934349572270985487),
        (i64::MIN, 4611686018427387904, -151922931937866735),
        (i64::MIN, 4611686018427387904, -6543801400699169289),
        (i64::MIN, 4611686018427387904, -8269204300042845364),
    ];
    const REJECT_FINAL_RAW: u64 = 0x40861104079557f5;
    const UNIFORM_WIDE: [f64; 20] = [
        8.375043856180703,
        8.419111846047407,
        4.0298834156321295,
        0.5870207013221238,
        -2.8910394642751536,
        2.0505332117827733,
        2.42709808129998,
        -3.020872091463323,
        -2.968634339092479,
        11.287641725976073,
        6.085536673819816,
        -0.18234697495264118,
        2.82421328337713,
        10.912792898888831,
        9.765164121628231,
        8.963465564131113,
        2.186069965021672,
        3.695345280976139,
        6.450340277465991,
        -2.787959305629159,
    ];

    #[test]
    fn raw_u64_matches_numpy() {
        for (seed, expected) in RAW {
            let mut rng = NpRng::from_seed(seed);
            let got: Vec<u64> = (0..8).map(|_| rng.next_u64()).collect();
            assert_eq!(got, expected, "seed {seed}");
        }
    }

    #[test]
    fn seed_sequence_matches_numpy() {
        for (words, expected) in SEED_STATE {
            assert_eq!(seed_sequence_state(words), expected, "entropy {words:x?}");
        }
        assert_eq!(seed_words(0), vec![0]);
        assert_eq!(seed_words(5), vec![5]);
        assert_eq!(seed_words((1 << 32) + 7), vec![7, 1]);
        assert_eq!(seed_words(u64::MAX), vec![u32::MAX, u32::MAX]);
    }

    #[test]
    fn mixed_integers_and_uniform_match_numpy() {
        for (seed, ints, floats) in MIXED {
            let mut rng = NpRng::from_seed(seed);
            let (mut ni, mut nf) = (0, 0);
            for i in 0..200 {
                match OPS[i % OPS.len()] {
                    Some((lo, hi)) => {
                        assert_eq!(rng.integers(lo, hi), ints[ni], "seed {seed} draw {i}");
                        ni += 1;
                    }
                    None => {
                        let x = rng.uniform(0.0, 1.0);
                        assert_eq!(x.to_bits(), floats[nf].to_bits(), "seed {seed} draw {i}");
                        nf += 1;
                    }
                }
            }
            assert_eq!((ni, nf), (ints.len(), floats.len()), "seed {seed}");
        }
    }

    #[test]
    fn minigrid_helpers_match_minigrid() {
        let range = |n: i32| (0..n).collect::<Vec<i32>>();
        for r in &MINIGRID {
            let s = r.seed;
            let mut rng = NpRng::from_seed(s);
            assert_eq!(rng.rand_subset(&COLOR_NAMES, 4), r.colors4, "seed {s}");
            assert_eq!(rng.rand_bool(), r.bool1, "seed {s}");
            assert_eq!(rng.rand_subset(&range(10), 3), r.range10_3, "seed {s}");
            assert_eq!(
                rng.rand_float(0.0, 1.0).to_bits(),
                r.float01.to_bits(),
                "seed {s}"
            );
            assert_eq!(*rng.rand_elem(&COLOR_NAMES), r.elem, "seed {s}");
            assert_eq!(rng.rand_subset(&COLOR_NAMES, 6), r.colors6, "seed {s}");
            assert_eq!(rng.rand_int(3, 9), r.int_3_9, "seed {s}");
            assert_eq!(rng.rand_subset(&range(3), 2), r.range3_2, "seed {s}");
            let bools: Vec<bool> = (0..8).map(|_| rng.rand_bool()).collect();
            assert_eq!(bools, r.bools, "seed {s}");
            let f = rng.rand_float(2.5, 7.0);
            assert_eq!(f.to_bits(), r.float_2_5_7.to_bits(), "seed {s}");
            assert_eq!(rng.rand_subset(&range(50), 5), r.range50_5, "seed {s}");
        }
    }

    #[test]
    fn wide_ranges_match_numpy() {
        let mut rng = NpRng::from_seed(7);
        for (i, &(lo, hi, expected)) in WIDE.iter().enumerate() {
            assert_eq!(rng.integers(lo, hi), expected, "draw {i}: [{lo}, {hi})");
        }
        assert_eq!(rng.next_u64(), WIDE_FINAL_RAW);
    }

    #[test]
    fn lemire_rejection_matches_numpy() {
        let mut rng = NpRng::from_seed(99);
        for (i, &(lo, hi, expected)) in REJECT.iter().enumerate() {
            assert_eq!(rng.integers(lo, hi), expected, "draw {i}: [{lo}, {hi})");
        }
        // Same number of raw outputs consumed as numpy, rejections included.
        assert_eq!(rng.next_u64(), REJECT_FINAL_RAW);
    }

    #[test]
    fn uniform_wide_range_matches_numpy() {
        let mut rng = NpRng::from_seed(5);
        for (i, &expected) in UNIFORM_WIDE.iter().enumerate() {
            let x = rng.uniform(-3.7, 11.3);
            assert_eq!(x.to_bits(), expected.to_bits(), "draw {i}");
        }
    }

    #[test]
    fn next_u32_is_buffered_low_half_first() {
        let raw = RAW[0].1;
        let mut rng = NpRng::from_seed(0);
        assert_eq!(rng.next_u32(), raw[0] as u32);
        // A 64-bit draw in between neither uses nor clears the buffered high half.
        assert_eq!(rng.next_u64(), raw[1]);
        assert_eq!(rng.next_u32(), (raw[0] >> 32) as u32);
        assert_eq!(rng.next_u32(), raw[2] as u32);
        assert_eq!(rng.next_u32(), (raw[2] >> 32) as u32);
        assert_eq!(rng.next_u32(), raw[3] as u32);
    }

    #[test]
    fn width_one_range_consumes_nothing() {
        let mut a = NpRng::from_seed(42);
        let mut b = a.clone();
        assert_eq!(a.integers(1, 2), 1);
        assert_eq!(a.integers(-9, -8), -9);
        assert_eq!(a.integers(i64::MAX - 1, i64::MAX), i64::MAX - 1);
        assert_eq!(a.rand_subset(&["only"], 1), ["only"]);
        assert_eq!(a.next_u32(), b.next_u32());
        assert_eq!(a.next_u64(), b.next_u64());
        assert_eq!(a.next_u32(), b.next_u32());
    }

    #[test]
    fn integers_stay_within_bounds() {
        // Ranges drawn from a separate stream: small, 32-bit-boundary and full-width spans.
        let mut meta = NpRng::from_seed(2024);
        let mut rng = NpRng::from_seed(31337);
        let fixed = [
            (0, 2),
            (-3, 4),
            (0, (1 << 32) - 1),
            (0, 1 << 32),
            (0, (1 << 32) + 1),
            (i64::MIN, i64::MAX),
            (i64::MIN, i64::MIN + 3),
            (i64::MAX - 3, i64::MAX),
        ];
        for &(lo, hi) in &fixed {
            for _ in 0..2000 {
                let x = rng.integers(lo, hi);
                assert!(lo <= x && x < hi, "{x} not in [{lo}, {hi})");
            }
        }
        let mut seen = [false; 7];
        for _ in 0..20_000 {
            let lo = meta.integers(-1000, 1000);
            let width = match meta.integers(0, 3) {
                0 => meta.integers(1, 30),
                1 => meta.integers(1, 1 << 33),
                _ => meta.integers(1, i64::MAX / 2),
            };
            let hi = lo + width;
            let x = rng.integers(lo, hi);
            assert!(lo <= x && x < hi, "{x} not in [{lo}, {hi})");
            seen[rng.integers(0, 7) as usize] = true;
        }
        assert!(seen.iter().all(|&s| s), "every value of 0..7 drawn");
        for _ in 0..1000 {
            let u = rng.uniform(0.0, 1.0);
            assert!((0.0..1.0).contains(&u));
        }
    }
}
