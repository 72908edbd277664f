//! A small, portable, seeded random number generator (xoshiro256++ seeded by SplitMix64).
//!
//! Every stream of randomness in a run comes from one of these, seeded from the scenario, so a
//! run is reproducible bit for bit on every platform.
//!
//! Why our own and not `rand`: a recording must stay byte-identical across versions of this
//! crate and of its dependencies. The `rand` family does not promise the same values across
//! its releases (seeding, float conversion and samplers may change); here the whole path from
//! seed to sample is in this file and changes only when we decide it does. The
//! generator itself is the published xoshiro256++ of Blackman and Vigna, seeded with SplitMix64
//! as its authors recommend; the tests check it, and the seeding, against `rand_xoshiro`'s
//! implementation of the reference.

/// xoshiro256++ with Gaussian sampling. Not cryptographic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rng {
    s: [u64; 4],
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator seeded from `seed`.
    pub fn seed_from_u64(seed: u64) -> Self {
        let mut st = seed;
        let s = [
            splitmix64(&mut st),
            splitmix64(&mut st),
            splitmix64(&mut st),
            splitmix64(&mut st),
        ];
        Rng { s }
    }

    /// An independent generator derived from this one's seed and a stream number, so each
    /// component of a rig gets its own stream regardless of how much the others draw.
    pub fn fork(seed: u64, stream: u64) -> Self {
        Rng::seed_from_u64(seed ^ stream.wrapping_mul(0xD6E8_FEB8_6659_FD93).rotate_left(17))
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[0]
            .wrapping_add(self.s[3])
            .rotate_left(23)
            .wrapping_add(self.s[0]);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in `[0, 1)` with 53 bits of precision.
    pub fn uniform(&mut self) -> f64 {
        // Below 2^53, so the signed conversion (one instruction on x86-64) is exact.
        ((self.next_u64() >> 11) as i64) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform_range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal sample, by the ziggurat method of Marsaglia and Tsang (2000) with 256
    /// layers (tables computed at compile time): one 64-bit draw picks a layer (low 8 bits) and a signed
    /// abscissa in it (high 53 bits), accepted at once about 99 % of the time; the rest pays
    /// one more uniform and an exponential (the wedge under the curve), or, in the base
    /// layer's tail beyond `r` = 3.654, Marsaglia's exact tail sampler (two logarithms).
    /// Exact up to the tables' rounding.
    #[inline]
    pub fn normal(&mut self) -> f64 {
        let (i, u, x) = self.ziggurat_draw();
        if x.abs() < ZIGGURAT.x[i + 1] {
            return x;
        }
        self.normal_rejected(i, u, x)
    }

    /// A layer `i`, `u` uniform in `[-1, 1)` and the abscissa `x = u x[i]`.
    #[inline(always)]
    fn ziggurat_draw(&mut self) -> (usize, f64, f64) {
        let bits = self.next_u64();
        let i = (bits & 0xff) as usize;
        let u = ((bits >> 11) as i64) as f64 * (2.0 / (1u64 << 53) as f64) - 1.0;
        (i, u, u * ZIGGURAT.x[i])
    }

    /// The rare rest of [`Rng::normal`] after a draw outside its layer's core.
    #[cold]
    #[inline(never)]
    fn normal_rejected(&mut self, mut i: usize, mut u: f64, mut x: f64) -> f64 {
        let z = &ZIGGURAT;
        loop {
            if i == 0 {
                return self.normal_tail(u < 0.0);
            }
            let y = z.f[i + 1] + (z.f[i] - z.f[i + 1]) * self.uniform();
            if y < (-0.5 * x * x).exp() {
                return x;
            }
            (i, u, x) = self.ziggurat_draw();
            if x.abs() < z.x[i + 1] {
                return x;
            }
        }
    }

    /// A normal deviate conditioned on `|x| > r`, with the given sign (Marsaglia's tail
    /// method: `x = -ln(u1) / r`, `y = -ln(u2)`, accept when `2 y > x^2`, return `r + x`).
    #[cold]
    fn normal_tail(&mut self, negative: bool) -> f64 {
        loop {
            let x = -(1.0 - self.uniform()).ln() / ZIGGURAT_R;
            let y = -(1.0 - self.uniform()).ln();
            if 2.0 * y > x * x {
                let t = ZIGGURAT_R + x;
                return if negative { -t } else { t };
            }
        }
    }
}

/// Start of the ziggurat's tail (`x_1`) for 256 layers (Marsaglia and Tsang).
#[allow(clippy::excessive_precision)] // digits as published
const ZIGGURAT_R: f64 = 3.654_152_885_361_008_8;
/// Area of each ziggurat layer under the unnormalised density `exp(-x^2 / 2)`.
const ZIGGURAT_V: f64 = 0.004_928_673_233_99;

/// The layers of the normal ziggurat: `x` falls from `x[0] = V / f(r)` (the base layer's
/// width, tail included) through `x[1] = r` to `x[256] = 0`, with every layer
/// `x[i] (f(x[i+1]) - f(x[i]))` of area `V`; `f[i] = f(x[i])`, `f(x) = exp(-x^2 / 2)`.
#[derive(Debug)]
pub(crate) struct Ziggurat {
    pub(crate) x: [f64; 257],
    pub(crate) f: [f64; 257],
}

/// The tables, computed at compile time by the recurrence `x[i+1] = sqrt(-2 ln(V / x[i] +
/// f(x[i])))` with the `const` functions below (std's `exp`, `ln` and `sqrt` are not
/// `const`); a test checks them against the same recurrence in std arithmetic.
pub(crate) static ZIGGURAT: Ziggurat = ziggurat_tables();

const fn ziggurat_tables() -> Ziggurat {
    let mut x = [0.0; 257];
    let mut f = [0.0; 257];
    x[0] = ZIGGURAT_V / const_exp(-0.5 * ZIGGURAT_R * ZIGGURAT_R);
    x[1] = ZIGGURAT_R;
    let mut i = 1;
    while i < 256 {
        let a = ZIGGURAT_V / x[i] + const_exp(-0.5 * x[i] * x[i]);
        // The top layer closes at 0; rounding may leave `a` a hair above 1 there.
        x[i + 1] = if i == 255 || a >= 1.0 {
            0.0
        } else {
            const_sqrt(-2.0 * const_ln(a))
        };
        i += 1;
    }
    let mut k = 0;
    while k < 257 {
        f[k] = const_exp(-0.5 * x[k] * x[k]);
        k += 1;
    }
    Ziggurat { x, f }
}

// ln 2 split (fdlibm): LN2_HI has its low 32 bits clear, so k * LN2_HI is exact.
#[allow(clippy::excessive_precision)] // fdlibm's digits
const LN2_HI: f64 = 6.931_471_803_691_238_164_9e-1;
#[allow(clippy::excessive_precision)]
const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;

/// `e^x` for `-700 <= x <= 0`: `x = k ln 2 + r`, `|r| <= ln 2 / 2`, Taylor series of `e^r` to
/// the 17th power (truncation below 1e-19), times `2^k`.
const fn const_exp(x: f64) -> f64 {
    let kf = x * core::f64::consts::LOG2_E - 0.5;
    let k = kf as i64; // truncation towards zero of a negative number: round to nearest
    let r = (x - k as f64 * LN2_HI) - k as f64 * LN2_LO;
    let mut s = 1.0;
    let mut n = 17;
    while n > 0 {
        s = 1.0 + s * r / n as f64;
        n -= 1;
    }
    s * f64::from_bits(((k + 1023) as u64) << 52)
}

/// `ln x` for normal `0 < x <= 1`: `x = m 2^e` with `m` in `[sqrt(1/2), sqrt(2))`, `ln m =
/// 2 atanh((m - 1) / (m + 1))` by its series (`|z| <= 0.172`, 16 terms, truncation below
/// 1e-25).
const fn const_ln(x: f64) -> f64 {
    let bits = x.to_bits();
    let mut e = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let mut m = f64::from_bits((bits & ((1u64 << 52) - 1)) | (1023u64 << 52));
    if m > core::f64::consts::SQRT_2 {
        m *= 0.5;
        e += 1;
    }
    let z = (m - 1.0) / (m + 1.0);
    let z2 = z * z;
    let mut s = 0.0;
    let mut n = 31;
    while n >= 1 {
        s = 1.0 / n as f64 + z2 * s;
        n -= 2;
    }
    (e as f64 * LN2_HI + 2.0 * z * s) + e as f64 * LN2_LO
}

/// `sqrt x` for normal `x > 0`: Newton's iteration from a bit-level first guess (within 4 %).
const fn const_sqrt(x: f64) -> f64 {
    let mut y = f64::from_bits((x.to_bits() >> 1) + (1023u64 << 51));
    let mut n = 0;
    while n < 8 {
        y = 0.5 * (y + x / y);
        n += 1;
    }
    y
}

#[cfg(test)]
mod tests {
    use proptest::prelude::{Strategy, any, prop_assert_eq, proptest};
    use rand_xoshiro::Xoshiro256PlusPlus;
    use rand_xoshiro::rand_core::{RngCore, SeedableRng};

    use super::*;

    /// The reference generator in the state `s` (its seed is the state words, little-endian).
    fn reference_from_state(s: [u64; 4]) -> Xoshiro256PlusPlus {
        let mut seed = [0u8; 32];
        for (bytes, word) in seed.chunks_exact_mut(8).zip(s) {
            bytes.copy_from_slice(&word.to_le_bytes());
        }
        Xoshiro256PlusPlus::from_seed(seed)
    }

    proptest! {
        #[test]
        fn next_u64_is_the_reference_xoshiro256plusplus_from_any_state(
            s in any::<[u64; 4]>().prop_filter("the all-zero state is excluded", |s| s != &[0; 4]),
        ) {
            let mut ours = Rng { s };
            let mut reference = reference_from_state(s);
            for _ in 0..64 {
                prop_assert_eq!(ours.next_u64(), reference.next_u64());
            }
        }

        #[test]
        fn seeding_is_the_reference_splitmix64_seeding(seed in any::<u64>()) {
            let mut ours = Rng::seed_from_u64(seed);
            let mut reference = Xoshiro256PlusPlus::seed_from_u64(seed);
            for _ in 0..16 {
                prop_assert_eq!(ours.next_u64(), reference.next_u64());
            }
        }
    }

    #[test]
    fn seed_zero_is_the_reference_stream() {
        let mut ours = Rng::seed_from_u64(0);
        let mut reference = Xoshiro256PlusPlus::seed_from_u64(0);
        let a: Vec<u64> = (0..1000).map(|_| ours.next_u64()).collect();
        let b: Vec<u64> = (0..1000).map(|_| reference.next_u64()).collect();
        assert_eq!(a, b);
    }

    #[test]
    fn same_seed_same_stream_and_different_seeds_differ() {
        let mut a = Rng::seed_from_u64(42);
        let mut b = Rng::seed_from_u64(42);
        let mut c = Rng::seed_from_u64(43);
        let va: Vec<u64> = (0..8).map(|_| a.next_u64()).collect();
        let vb: Vec<u64> = (0..8).map(|_| b.next_u64()).collect();
        let vc: Vec<u64> = (0..8).map(|_| c.next_u64()).collect();
        assert_eq!(va, vb);
        assert_ne!(va, vc);
    }

    #[test]
    fn normal_has_unit_variance_roughly() {
        let mut r = Rng::seed_from_u64(7);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }

    #[test]
    fn normal_matches_the_gaussian_distribution_function() {
        // Kolmogorov-Smirnov against Phi, with a stable erfc (Numerical Recipes' erfcc,
        // relative error below 1.2e-7, far below the statistic's resolution).
        fn phi(x: f64) -> f64 {
            let z = x.abs() / core::f64::consts::SQRT_2;
            let t = 1.0 / (1.0 + 0.5 * z);
            let poly = -z * z - 1.265_512_23
                + t * (1.000_023_68
                    + t * (0.374_091_96
                        + t * (0.096_784_18
                            + t * (-0.186_288_06
                                + t * (0.278_868_07
                                    + t * (-1.135_203_98
                                        + t * (1.488_515_87
                                            + t * (-0.822_152_23 + t * 0.170_872_77))))))));
            let erfc = t * poly.exp();
            if x >= 0.0 {
                1.0 - 0.5 * erfc
            } else {
                0.5 * erfc
            }
        }
        let mut r = Rng::seed_from_u64(3);
        let n = 20_000;
        let mut xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        xs.sort_by(f64::total_cmp);
        let d = xs
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let f = phi(x);
                (f - i as f64 / n as f64).max((i + 1) as f64 / n as f64 - f)
            })
            .fold(0.0, f64::max);
        // 1.63 / sqrt(n) is the 1 % critical value.
        assert!(d < 1.63 / (n as f64).sqrt(), "KS statistic {d}");
        // Tails: P(|x| > 3) = 0.27 %.
        let tail = xs.iter().filter(|x| x.abs() > 3.0).count() as f64 / n as f64;
        assert!((tail - 0.0027).abs() < 0.0015, "tail fraction {tail}");
    }

    #[test]
    fn successive_normals_are_uncorrelated() {
        let mut r = Rng::seed_from_u64(5);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        for lag in 1..3 {
            let c = xs.windows(lag + 1).map(|w| w[0] * w[lag]).sum::<f64>() / n as f64;
            assert!(c.abs() < 0.03, "lag-{lag} correlation {c}");
        }
        // Squares of neighbours (a shared magnitude would correlate them).
        let c2 = xs
            .chunks(2)
            .map(|p| (p[0] * p[0] - 1.0) * (p[1] * p[1] - 1.0))
            .sum::<f64>()
            / (n / 2) as f64;
        assert!(c2.abs() < 0.1, "pair square correlation {c2}");
    }

    #[test]
    fn const_math_matches_std() {
        for k in 0..=2000 {
            let x = -40.0 * k as f64 / 2000.0;
            let (a, b) = (const_exp(x), x.exp());
            assert!(
                (a - b).abs() <= 4.0 * f64::EPSILON * b,
                "exp({x}): {a} vs {b}"
            );
        }
        for k in 1..=2000 {
            let x = k as f64 / 2000.0;
            let (a, b) = (const_ln(x), x.ln());
            assert!(
                (a - b).abs() <= 4.0 * f64::EPSILON * b.abs().max(1e-3),
                "ln({x}): {a} vs {b}"
            );
            let y = 30.0 * x;
            let (a, b) = (const_sqrt(y), y.sqrt());
            assert!(
                (a - b).abs() <= 2.0 * f64::EPSILON * b,
                "sqrt({y}): {a} vs {b}"
            );
        }
    }

    #[test]
    fn ziggurat_tables_match_the_recurrence_in_std_arithmetic_and_have_equal_layers() {
        let z = &ZIGGURAT;
        let f = |x: f64| (-0.5 * x * x).exp();
        let mut x = ZIGGURAT_R;
        assert_eq!(z.x[1], x);
        assert!((z.x[0] - ZIGGURAT_V / f(ZIGGURAT_R)).abs() < 1e-14);
        for i in 1..255 {
            x = (-2.0 * (ZIGGURAT_V / x + f(x)).ln()).sqrt();
            assert!(
                (z.x[i + 1] - x).abs() <= 1e-12 * x,
                "x[{}]: {} vs {x}",
                i + 1,
                z.x[i + 1]
            );
        }
        assert_eq!(z.x[256], 0.0);
        for i in 0..257 {
            assert!((z.f[i] - f(z.x[i])).abs() <= 4.0 * f64::EPSILON, "f[{i}]");
        }
        // Every layer above the base has area V; the base (rectangle + tail) too.
        for i in 1..256 {
            let area = z.x[i] * (z.f[i + 1] - z.f[i]);
            assert!(
                (area - ZIGGURAT_V).abs() < 1e-9 * ZIGGURAT_V,
                "layer {i}: {area}"
            );
        }
        // Tail mass beyond r of exp(-x^2/2): sqrt(pi/2) erfc(r / sqrt 2), here by Simpson.
        let (n, hi) = (20_000, ZIGGURAT_R + 12.0);
        let h = (hi - ZIGGURAT_R) / n as f64;
        let tail: f64 = (0..=n)
            .map(|k| {
                let w = if k == 0 || k == n {
                    1.0
                } else if k % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                w * f(ZIGGURAT_R + k as f64 * h)
            })
            .sum::<f64>()
            * h
            / 3.0;
        let base = ZIGGURAT_R * f(ZIGGURAT_R) + tail;
        assert!((base - ZIGGURAT_V).abs() < 1e-9, "base layer {base}");
    }

    #[test]
    fn the_normal_tail_beyond_r_has_the_gaussian_shape() {
        // P(|x| > r) = 2.58e-4: draw enough to see the tail sampler at work.
        let mut rng = Rng::seed_from_u64(9);
        let (mut beyond, mut beyond_4) = (0u32, 0u32);
        let n = 2_000_000;
        for _ in 0..n {
            let x = rng.normal().abs();
            if x > ZIGGURAT_R {
                beyond += 1;
            }
            if x > 4.0 {
                beyond_4 += 1;
            }
        }
        // Expected 516 and 127 (Poisson sd 23 and 11).
        assert!(
            (beyond as f64 - 516.0).abs() < 5.0 * 23.0,
            "beyond r: {beyond}"
        );
        assert!(
            (beyond_4 as f64 - 126.7).abs() < 5.0 * 11.3,
            "beyond 4: {beyond_4}"
        );
    }

    #[test]
    fn uniform_stays_in_unit_interval() {
        let mut r = Rng::seed_from_u64(1);
        for _ in 0..10_000 {
            let u = r.uniform();
            assert!((0.0..1.0).contains(&u));
        }
    }
}
