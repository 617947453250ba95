//! Branch-free `exp` and `d_arc` for the prediction hot loop.
//!
//! `f64::exp`, `acos` and `atan2` call libm, which the compiler cannot vectorise; these
//! versions are straight-line arithmetic, so loops over training points compile to SIMD.
//!
//! [`d_arc`]: SPEC 3's stable form `2 atan2(|q - s q'|, |q + s q'|)`, `s = sign(<q, q'>)`, with
//! one half-angle step: for unit quaternions `|q - s q'| = 2 sin(phi/2)` and
//! `|q + s q'| = 2 cos(phi/2)`, so `t = |q - s q'| / (2 + |q + s q'|) = tan(phi/4) <= tan(pi/8)`
//! and `d_arc = phi = 4 atan(t)`, with `atan` by its odd Taylor series to `t^39` (truncation
//! below `2e-17` relative since `t^2 <= 0.172`). Agrees with [`crate::geometry::d_arc_raw`] to
//! a few ulp (tested).
//!
//! [`exp`]: method (Cody & Waite 1980 range
//! reduction, as in fdlibm's `e_exp.c`):
//! `x = k ln 2 + r`, `|r| <= ln 2 / 2`, `k` rounded with the `1.5 * 2^52` trick;
//! `e^r` by its Taylor polynomial to degree 13 (truncation error below `4e-18` relative),
//! evaluated with Estrin's scheme;
//! `2^k` assembled in the exponent bits. Inputs are clamped to `[-708, 709]` (below that the
//! result is < 4e-308, i.e. an exactly negligible kernel value). Relative error against
//! `f64::exp`: a few ulp (tested below 1e-15).

const LOG2_E: f64 = std::f64::consts::LOG2_E;
/// `ln 2` split so that `k * LN2_HI` is exact for `|k| < 2^11` (fdlibm's constants).
#[allow(clippy::excessive_precision)]
const LN2_HI: f64 = 6.931_471_803_691_238_164_90e-1;
#[allow(clippy::excessive_precision)]
const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;
/// `1.5 * 2^52`: adding it rounds to an integer held in the low mantissa bits.
const ROUND: f64 = 6_755_399_441_055_744.0;

/// `1 / j!` for `j = 0, 1, ..., 13`.
const INV_FACT: [f64; 14] = [
    1.0,
    1.0,
    0.5,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5_040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
    1.0 / 6_227_020_800.0,
];

/// `e^x`, vectorisable; see the module docs for accuracy and range.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    let x = if x < -708.0 { -708.0 } else { x };
    let x = if x > 709.0 { 709.0 } else { x };
    let t = x * LOG2_E + ROUND;
    let k = t - ROUND;
    let ki = (t.to_bits() as i64).wrapping_sub(ROUND.to_bits() as i64);
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // Estrin's scheme: a shallow dependency tree instead of Horner's chain of 13 steps
    // (about 1.5x faster in the prediction loop, where latency, not throughput, bounds it).
    let c = &INV_FACT;
    let (r2, r4) = (r * r, r * r * r * r);
    let r8 = r4 * r4;
    let q0 = (c[0] + c[1] * r) + (c[2] + c[3] * r) * r2;
    let q1 = (c[4] + c[5] * r) + (c[6] + c[7] * r) * r2;
    let q2 = (c[8] + c[9] * r) + (c[10] + c[11] * r) * r2;
    let q3 = c[12] + c[13] * r;
    let p = (q0 + q1 * r4) + (q2 + q3 * r4) * r8;
    let scale = f64::from_bits((ki.wrapping_add(1023) as u64) << 52);
    p * scale
}

/// `(-1)^k / (2k + 1)` for `k = 0, 1, ..., 19`: `atan(t) = t sum_k c_k t^2k`.
const ATAN_SERIES: [f64; 20] = {
    let mut c = [0.0; 20];
    let mut k = 0;
    while k < 20 {
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        c[k] = sign / (2 * k + 1) as f64;
        k += 1;
    }
    c
};

/// `sum_k c_k z^k` for 20 coefficients by Estrin's scheme (depth 5 instead of Horner's 19).
#[inline(always)]
fn estrin20(c: &[f64; 20], z: f64) -> f64 {
    let z2 = z * z;
    let z4 = z2 * z2;
    let z8 = z4 * z4;
    let z16 = z8 * z8;
    let p: [f64; 10] = std::array::from_fn(|i| c[2 * i] + c[2 * i + 1] * z);
    let q: [f64; 5] = std::array::from_fn(|i| p[2 * i] + p[2 * i + 1] * z2);
    let r0 = q[0] + q[1] * z4;
    let r1 = q[2] + q[3] * z4;
    (r0 + r1 * z8) + q[4] * z16
}

/// `d_arc(q, q')` (SPEC 3) of unit quaternions `[w, x, y, z]`, vectorisable.
#[inline(always)]
pub fn d_arc(a: [f64; 4], b: [f64; 4]) -> f64 {
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    let s = if dot < 0.0 { -1.0 } else { 1.0 };
    let mut minus = 0.0;
    let mut plus = 0.0;
    for k in 0..4 {
        let m = a[k] - s * b[k];
        let p = a[k] + s * b[k];
        minus += m * m;
        plus += p * p;
    }
    let t = minus.sqrt() / (2.0 + plus.sqrt());
    4.0 * t * estrin20(&ATAN_SERIES, t * t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::d_arc_raw;

    #[test]
    fn d_arc_matches_the_geometry_module() {
        let mut worst: f64 = 0.0;
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for i in 0..20000 {
            let mut a = [rnd(), rnd(), rnd(), rnd()];
            let na = a.iter().map(|x| x * x).sum::<f64>().sqrt();
            a.iter_mut().for_each(|x| *x /= na);
            // Mix of arbitrary pairs and pairs very close to each other (or to -each other).
            let eps = [1.0, 1e-3, 1e-7, 1e-10][i % 4];
            let mut b = [0.0; 4];
            for k in 0..4 {
                b[k] = a[k] + eps * rnd();
            }
            let nb = b.iter().map(|x| x * x).sum::<f64>().sqrt();
            let sign = if i % 3 == 0 { -1.0 } else { 1.0 };
            b.iter_mut().for_each(|x| *x *= sign / nb);
            worst = worst.max((d_arc(a, b) - d_arc_raw(a, b)).abs());
        }
        assert!(worst < 2e-15, "worst absolute difference {worst:e}");
        let q = [0.5, 0.5, 0.5, 0.5];
        assert!(d_arc(q, q).abs() < 1e-300);
        let r = [0.5, -0.5, 0.5, -0.5];
        assert!((d_arc(q, r) - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    }

    #[test]
    fn matches_std_exp_to_a_few_ulp() {
        let mut worst: f64 = 0.0;
        let mut x = -700.0;
        while x <= 700.0 {
            let rel = ((exp(x) - x.exp()) / x.exp()).abs();
            worst = worst.max(rel);
            x += 0.012_345_6;
        }
        for x in [0.0, -1e-300, 1e-12, -1e-8, -0.346, 0.347, -1.0, 1.0] {
            let rel = ((exp(x) - x.exp()) / x.exp()).abs();
            worst = worst.max(rel);
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
    }

    #[test]
    fn clamps_far_tails() {
        assert!(exp(-1e6) < 1e-300 && exp(-1e6) >= 0.0);
        assert!(exp(-f64::INFINITY) < 1e-300);
        assert!(exp(1e6).is_finite());
    }
}
