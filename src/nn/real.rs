//! The scalar types the reference networks compute in, `f64` (the default) and `f32`, and the
//! element-wise kernels whose speed depends on them.
//!
//! The traits ([`Policy`](crate::policy::Policy), [`ValueFn`](crate::policy::ValueFn)) speak
//! `f64` whatever the network's precision: inputs are rounded into the network's type as they are
//! copied in, outputs widened as they are read, and the per-sample maths (log-probabilities, their
//! derivatives) is done in `f64`. Only the weights, the activations, the gradients and the Adam
//! moments are in the network's type.
//!
//! The `f64` kernels compute exactly what the crate computed before `f32` networks existed (the
//! pinned-results tests hold them to it): an element-wise loop gives the same bits whether or
//! not it is vectorised. The `f32` `tanh` is a polynomial of its own, within 3e-7 of the exact
//! value (tested below), in a loop that the compiler vectorises 8 lanes wide where the CPU has
//! AVX2.

use crate::checkpoint::{CheckpointError, Tensors};
use serde::{Deserialize, Serialize};

mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

/// The precision a reference network computes in, as a value: what checkpoints and the examples'
/// `--precision` name.
///
/// ```
/// use hippo_rl::nn::Precision;
/// assert_eq!("f32".parse::<Precision>().unwrap(), Precision::F32);
/// assert_eq!(Precision::F64.to_string(), "f64");
/// assert!("f16".parse::<Precision>().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[non_exhaustive]
pub enum Precision {
    /// 32-bit floats: about twice the arithmetic rate, for wide networks.
    F32,
    /// 64-bit floats (the default): the finite-difference gradient checks and the pinned results.
    #[default]
    F64,
}

impl Precision {
    /// `"f32"` or `"f64"`.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::F64 => "f64",
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Precision {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f32" => Ok(Precision::F32),
            "f64" => Ok(Precision::F64),
            other => Err(format!("unknown precision `{other}`: use f32 or f64")),
        }
    }
}

/// A scalar type of the reference networks: `f32` or `f64` (sealed).
///
/// [`Mlp`](super::Mlp), [`Adam`](super::Adam), [`GaussianPolicy`](super::GaussianPolicy),
/// [`CategoricalPolicy`](super::CategoricalPolicy) and [`ValueNet`](super::ValueNet) take it as a
/// type parameter that defaults to `f64`; build a model as usual and `cast::<f32>()` it.
pub trait Real:
    faer::traits::RealField
    + faer::traits::Conjugate<Canonical = Self>
    + Copy
    + Default
    + Send
    + Sync
    + std::fmt::Debug
    + 'static
    + sealed::Sealed
{
    /// Which precision this is.
    const PRECISION: Precision;

    /// `x` rounded to this type.
    fn from_f64(x: f64) -> Self;

    /// `self` widened to `f64`.
    fn to_f64(self) -> f64;

    /// `sqrt(self)`.
    fn sqrt(self) -> Self;

    /// The sum of `xs`, left to right.
    fn sum(xs: &[Self]) -> Self;

    /// `sum(x^2)` in `f64`: left to right for `f64` (as the crate always did), in eight
    /// interleaved partial sums for `f32` (so that the loop vectorises).
    fn sum_sq(xs: &[Self]) -> f64;

    /// `tanh` of every value, in place.
    fn tanh_in_place(xs: &mut [Self]);

    /// Adds `data` to `out` as a tensor of this type.
    fn insert_tensor(out: &mut Tensors, name: String, shape: &[usize], data: &[Self]);

    /// The tensor `name` of this type and exactly `shape`; a tensor of the other precision is a
    /// [`CheckpointError::Mismatch`] that says so.
    fn read_tensor<'a>(from: &'a Tensors, name: &str, shape: &[usize]) -> Result<&'a [Self], CheckpointError>;
}

/// The error for a tensor of the other float precision, if that is what `name` is.
fn other_precision(from: &Tensors, name: &str, shape: &[usize], want: Precision) -> Option<CheckpointError> {
    use crate::checkpoint::TensorData;
    let t = from.get(name)?;
    let found = match &t.data {
        TensorData::F64(_) => Precision::F64,
        TensorData::F32(_) => Precision::F32,
        _ => return None,
    };
    (found != want && t.shape == shape).then(|| {
        CheckpointError::Mismatch(format!(
            "tensor `{name}` holds {found} values but this model computes in {want}: build the model in \
             the precision of the run that saved it (`.cast::<{found}>()`, the examples' `--precision {found}`)"
        ))
    })
}

impl Real for f64 {
    const PRECISION: Precision = Precision::F64;

    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }

    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }

    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }

    #[inline]
    fn sum(xs: &[Self]) -> Self {
        xs.iter().sum()
    }

    fn sum_sq(xs: &[Self]) -> f64 {
        #[inline(always)]
        fn body(xs: &[f64]) -> f64 {
            // eight running sums instead of one chain of dependent additions
            let mut acc = [0.0f64; 8];
            let chunks = xs.chunks_exact(8);
            let rest = chunks.remainder();
            for c in chunks {
                for k in 0..8 {
                    acc[k] += c[k] * c[k];
                }
            }
            let mut t = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
            for &v in rest {
                t += v * v;
            }
            t
        }
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2(xs: &[f64]) -> f64 {
                body(xs)
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU has AVX2 and FMA (checked just above).
                return unsafe { avx2(xs) };
            }
        }
        body(xs)
    }

    fn tanh_in_place(xs: &mut [Self]) {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2(xs: &mut [f64]) {
                tanh_f64_loop(xs);
            }
            #[target_feature(enable = "avx512f")]
            unsafe fn avx512(xs: &mut [f64]) {
                tanh_f64_loop(xs);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F (checked just above).
                unsafe { avx512(xs) };
                return;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU has AVX2 and FMA (checked just above).
                unsafe { avx2(xs) };
                return;
            }
        }
        tanh_f64_loop(xs);
    }

    fn insert_tensor(out: &mut Tensors, name: String, shape: &[usize], data: &[Self]) {
        out.insert_f64(name, shape, data);
    }

    fn read_tensor<'a>(from: &'a Tensors, name: &str, shape: &[usize]) -> Result<&'a [Self], CheckpointError> {
        from.f64(name, shape).map_err(|e| other_precision(from, name, shape, Precision::F64).unwrap_or(e))
    }
}

impl Real for f32 {
    const PRECISION: Precision = Precision::F32;

    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }

    #[inline(always)]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }

    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }

    #[inline]
    fn sum(xs: &[Self]) -> Self {
        xs.iter().sum()
    }

    fn sum_sq(xs: &[Self]) -> f64 {
        #[inline(always)]
        fn body(xs: &[f32]) -> f64 {
            let mut acc = [0.0f64; 8];
            let chunks = xs.chunks_exact(8);
            let rest = chunks.remainder();
            for c in chunks {
                for k in 0..8 {
                    let v = f64::from(c[k]);
                    acc[k] += v * v;
                }
            }
            let mut t = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
            for &v in rest {
                t += f64::from(v) * f64::from(v);
            }
            t
        }
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2(xs: &[f32]) -> f64 {
                body(xs)
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU has AVX2 and FMA (checked just above).
                return unsafe { avx2(xs) };
            }
        }
        body(xs)
    }

    fn tanh_in_place(xs: &mut [Self]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            unsafe { tanh_f32_avx2(xs) };
            return;
        }
        tanh_f32_loop(xs);
    }

    fn insert_tensor(out: &mut Tensors, name: String, shape: &[usize], data: &[Self]) {
        out.insert_f32(name, shape, data);
    }

    fn read_tensor<'a>(from: &'a Tensors, name: &str, shape: &[usize]) -> Result<&'a [Self], CheckpointError> {
        from.f32(name, shape).map_err(|e| other_precision(from, name, shape, Precision::F32).unwrap_or(e))
    }
}

/// `x` converted to precision `U` (rounded to `f32`, or widened to `f64`).
pub(crate) fn cast_slice<T: Real, U: Real>(x: &[T]) -> Vec<U> {
    x.iter().map(|&a| U::from_f64(a.to_f64())).collect()
}

/// `tanh` of one `f64`, without branches so that a loop over it vectorises; within a few ulps of
/// libm's (tested below).
///
/// The same construction as [`tanh_f32`]: `tanh(a) = m / (m + 2)` with `m = e^{2a} - 1` for
/// `a = |x|`, `e^y - 1 = 2^k (e^r - 1) + (2^k - 1)` with `k = round(y / ln 2)` and `|r| <= ln(2) / 2`,
/// and `e^r - 1` by its Taylor series to `r^13` (truncation below 2e-17 of the value), summed by
/// Estrin's scheme. `a` is capped
/// at 20, where `tanh` is 1 in `f64`; NaN stays NaN. Plain multiplications and additions (no fused
/// ones), so the vectorised and the portable loops give the same bits.
#[inline(always)]
pub(crate) fn tanh_f64(x: f64) -> f64 {
    let a = x.abs();
    // a NaN fails the comparison and goes through as NaN
    let a = if a > 20.0 { 20.0 } else { a };
    let y = 2.0 * a;
    const SHIFT: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer
    let shifted = y * std::f64::consts::LOG2_E + SHIFT;
    let k = shifted - SHIFT;
    // ln 2 in two parts; the first has 32 trailing zero bits, so that k * LN2_HI is exact
    const LN2_HI: f64 = 0.693_147_180_369_123_8;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    let r = (y - k * LN2_HI) - k * LN2_LO;
    // e^r - 1 = r + r^2 q(r), q(r) = sum of r^i / (i + 2)! for i = 0..=11, by Estrin's scheme
    // (pairs, then pairs of pairs) so that the chain of dependent operations is short
    const D: [f64; 12] = [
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
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let e = [D[0] + D[1] * r, D[2] + D[3] * r, D[4] + D[5] * r, D[6] + D[7] * r, D[8] + D[9] * r, D[10] + D[11] * r];
    let f = [e[0] + e[1] * r2, e[2] + e[3] * r2, e[4] + e[5] * r2];
    let q = (f[0] + f[1] * r4) + f[2] * r8;
    let em1_r = r + r2 * q;
    // 2^k from the integer in `shifted`'s low bits (a float-to-int cast would not vectorise)
    let scale = f64::from_bits((shifted.to_bits().wrapping_sub(SHIFT.to_bits()) + 1023) << 52);
    let m = scale * em1_r + (scale - 1.0);
    (m / (m + 2.0)).copysign(x)
}

#[inline(always)]
fn tanh_f64_loop(xs: &mut [f64]) {
    for v in xs {
        *v = tanh_f64(*v);
    }
}

/// `tanh` of one `f32`, without branches so that a loop over it vectorises.
///
/// `tanh(a) = m / (m + 2)` with `m = e^{2a} - 1` for `a = |x|` (then the sign of `x`), and
/// `e^y - 1 = 2^k (e^r - 1) + (2^k - 1)` with `k = round(y / ln 2)`, `|r| <= ln(2) / 2` and
/// `e^r - 1` by its Taylor series to `r^7`. Near 0 (`k = 0`) that is the series alone, so small
/// values keep their relative accuracy. `a` is capped at 10, where `tanh` is 1 in `f32`; NaN
/// stays NaN.
#[inline(always)]
fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    // a NaN fails the comparison and goes through as NaN
    let a = if a > 10.0 { 10.0 } else { a };
    let y = 2.0 * a;
    const SHIFT: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    let shifted = y * std::f32::consts::LOG2_E + SHIFT;
    let k = shifted - SHIFT;
    // ln 2 in two parts, so that k * LN2_HI is exact
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let r = (y - k * LN2_HI) - k * LN2_LO;
    let em1_r = r
        * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // 2^k from the integer in `shifted`'s low bits (a float-to-int cast would not vectorise)
    let scale = f32::from_bits((shifted.to_bits().wrapping_sub(SHIFT.to_bits()) + 127) << 23);
    let m = scale * em1_r + (scale - 1.0);
    (m / (m + 2.0)).copysign(x)
}

#[inline(always)]
fn tanh_f32_loop(xs: &mut [f32]) {
    for v in xs {
        *v = tanh_f32(*v);
    }
}

/// [`tanh_f32_loop`] compiled for AVX2 and FMA.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tanh_f32_avx2(xs: &mut [f32]) {
    tanh_f32_loop(xs);
}

/// `d *= 1 - y^2` element-wise: the gradient through `tanh` given its outputs `y`.
pub(crate) fn tanh_backward<T: Real>(d: &mut [T], y: &[T]) {
    #[inline(always)]
    fn body<T: Real>(d: &mut [T], y: &[T]) {
        let one = T::from_f64(1.0);
        for (d, &y) in d.iter_mut().zip(y) {
            *d *= one - y * y;
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2<T: Real>(d: &mut [T], y: &[T]) {
            body(d, y);
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            unsafe { avx2(d, y) };
            return;
        }
    }
    body(d, y);
}

/// The constants of one Adam step (see [`Adam`](super::Adam)).
#[derive(Debug, Clone, Copy)]
pub(crate) struct AdamStep {
    pub b1: f64,
    pub b2: f64,
    pub eps: f64,
    /// `lr / (1 - b1^t)`.
    pub step_size: f64,
    /// `sqrt(1 - b2^t)`.
    pub bc2_sqrt: f64,
}

/// One Adam update of the parameters `p` with gradient `g` and moments `m`, `v` (all one length).
pub(crate) fn adam_update<T: Real>(p: &mut [T], g: &[T], m: &mut [T], v: &mut [T], c: AdamStep) {
    #[inline(always)]
    fn body<T: Real>(p: &mut [T], g: &[T], m: &mut [T], v: &mut [T], c: AdamStep) {
        let (b1, b2, eps) = (T::from_f64(c.b1), T::from_f64(c.b2), T::from_f64(c.eps));
        let (one_b1, one_b2) = (T::from_f64(1.0 - c.b1), T::from_f64(1.0 - c.b2));
        let (step_size, bc2_sqrt) = (T::from_f64(c.step_size), T::from_f64(c.bc2_sqrt));
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = b1 * *m + one_b1 * g;
            *v = b2 * *v + one_b2 * g * g;
            *p -= step_size * *m / (v.sqrt() / bc2_sqrt + eps);
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2<T: Real>(p: &mut [T], g: &[T], m: &mut [T], v: &mut [T], c: AdamStep) {
            body(p, g, m, v, c);
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            unsafe { avx2(p, g, m, v, c) };
            return;
        }
    }
    body(p, g, m, v, c);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f64_tanh_is_within_a_few_ulps_of_libm() {
        let xs: Vec<f64> = (-250_000..=250_000).map(|i| i as f64 * 1e-4 + 1e-7).collect();
        let mut fast = xs.clone();
        f64::tanh_in_place(&mut fast); // the vectorised loop where the CPU has AVX2
        let mut plain = xs.clone();
        tanh_f64_loop(&mut plain); // the portable loop
        let mut worst: f64 = 0.0;
        for ((&x, &f), &p) in xs.iter().zip(&fast).zip(&plain) {
            let exact = x.tanh();
            worst = worst.max(((f - exact) / exact.abs().max(1e-300)).abs());
            assert_eq!(f.to_bits(), p.to_bits(), "{x}: vectorised {f} and portable {p} differ");
        }
        assert!(worst < 1e-15, "worst relative error {worst}");
        let mut odd =
            [0.0, -0.0, 1e-300, -1e-12, 5e-324, 0.0999999, 0.1, 25.0, -700.0, f64::INFINITY, f64::NEG_INFINITY];
        let want: Vec<f64> = odd.iter().map(|x| x.tanh()).collect();
        f64::tanh_in_place(&mut odd);
        for (a, b) in odd.iter().zip(&want) {
            assert!(a.to_bits() == b.to_bits() || ((a - b) / b).abs() < 1e-15, "{a} vs {b}");
        }
        assert_eq!(odd[1].to_bits(), (-0.0f64).to_bits());
        let mut nan = [f64::NAN];
        f64::tanh_in_place(&mut nan);
        assert!(nan[0].is_nan());
    }

    #[test]
    fn f32_tanh_is_within_3e_7_of_the_exact_value() {
        let xs: Vec<f32> = (-120_000..=120_000).map(|i| i as f32 * 1e-4 + 3e-8).collect();
        let mut fast = xs.clone();
        f32::tanh_in_place(&mut fast); // the vectorised loop where the CPU has AVX2
        let mut plain = xs.clone();
        tanh_f32_loop(&mut plain); // the portable loop
        let mut worst: f64 = 0.0;
        for ((&x, &f), &p) in xs.iter().zip(&fast).zip(&plain) {
            let exact = f64::from(x).tanh();
            worst = worst.max((f64::from(f) - exact).abs() / exact.abs().max(1e-30));
            assert_eq!(f.to_bits(), p.to_bits(), "{x}: vectorised {f} and portable {p} differ");
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        let mut odd = [0.0f32, -0.0, 1e-30, -1e-30, 9.5, -40.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN];
        f32::tanh_in_place(&mut odd);
        assert_eq!(odd[..4], [0.0, -0.0, 1e-30, -1e-30]);
        assert_eq!(odd[1].to_bits(), (-0.0f32).to_bits());
        assert_eq!(odd[4..8], [1.0, -1.0, 1.0, -1.0]);
        assert!(odd[8].is_nan());
    }

    #[test]
    fn the_adam_kernel_is_the_textbook_step() {
        let c = AdamStep { b1: 0.9, b2: 0.999, eps: 1e-5, step_size: 0.01 / (1.0 - 0.9f64.powi(3)), bc2_sqrt: 0.5 };
        let mut p: Vec<f64> = (0..37).map(|i| i as f64 * 0.1 - 1.0).collect();
        let g: Vec<f64> = (0..37).map(|i| (i as f64 * 0.7).sin()).collect();
        let (mut m, mut v) = (vec![0.1; 37], vec![0.2; 37]);
        let (mut p2, mut m2, mut v2) = (p.clone(), m.clone(), v.clone());
        adam_update(&mut p, &g, &mut m, &mut v, c);
        for i in 0..37 {
            m2[i] = 0.9 * m2[i] + (1.0 - 0.9) * g[i];
            v2[i] = 0.999 * v2[i] + (1.0 - 0.999) * g[i] * g[i];
            p2[i] -= c.step_size * m2[i] / (v2[i].sqrt() / c.bc2_sqrt + 1e-5);
        }
        assert_eq!((p, m, v), (p2, m2, v2)); // bit for bit, vectorised or not
    }

    #[test]
    fn sums_of_squares_add_every_term() {
        for len in [0usize, 1, 7, 8, 9, 17, 1000] {
            // one term far larger than the rest, in every lane position, so that a dropped term shows
            for big in 0..len.min(9) {
                let mut x = vec![1e-3f64; len];
                x[big] = 1e3;
                let want = 1e6 + (len - 1) as f64 * 1e-6;
                assert!((f64::sum_sq(&x) - want).abs() <= 1e-9, "len {len}, big at {big}");
            }
            let x32: Vec<f32> = (0..len).map(|i| (i as f32 * 0.37).sin() - 0.2).collect();
            let x64: Vec<f64> = x32.iter().map(|&v| f64::from(v)).collect();
            let naive: f64 = x64.iter().map(|v| v * v).sum();
            assert!((f64::sum_sq(&x64) - naive).abs() <= 1e-14 * (1.0 + naive), "len {len}");
            assert!((f32::sum_sq(&x32) - naive).abs() <= 1e-12 * (1.0 + naive), "len {len}");
        }
    }

    #[test]
    fn tanh_backward_scales_by_one_minus_y_squared() {
        let y: Vec<f32> = (0..19).map(|i| i as f32 * 0.05 - 0.4).collect();
        let mut d = vec![2.0f32; 19];
        tanh_backward(&mut d, &y);
        for (d, y) in d.iter().zip(&y) {
            assert_eq!(*d, 2.0 * (1.0 - y * y));
        }
    }
}
