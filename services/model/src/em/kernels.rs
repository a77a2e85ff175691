//! The E- and M-step kernels: a Gaussian as the E-step reads it, a branch-free `exp` that
//! vectorises, and the per-frame log-density and weighted-moment loops over lanes of samples,
//! with the AVX2 + FMA dispatch.

use crate::gmm::PreparedGaussian;

/// Largest V = U + D the EM kernels take: they keep one sample in stack arrays of this size.
pub const MAX_DIM: usize = 16;

/// A Gaussian as the E-step kernel reads it: mean, lower Cholesky factor (row-major, V x V),
/// reciprocal diagonal, and `log pi_i`-free normaliser.
pub(super) struct KernelGaussian {
    mean: [f64; MAX_DIM],
    chol: [f64; MAX_DIM * MAX_DIM],
    inv_diag: [f64; MAX_DIM],
    log_norm: f64,
}

impl KernelGaussian {
    pub(super) fn new(g: &PreparedGaussian) -> Self {
        let v = g.mean.len();
        let mut k = KernelGaussian {
            mean: [0.0; MAX_DIM],
            chol: [0.0; MAX_DIM * MAX_DIM],
            inv_diag: [0.0; MAX_DIM],
            log_norm: g.log_norm,
        };
        for a in 0..v {
            k.mean[a] = g.mean[a];
            k.inv_diag[a] = 1.0 / g.chol[(a, a)];
            for b in 0..a {
                k.chol[a * MAX_DIM + b] = g.chol[(a, b)];
            }
        }
        k
    }

    /// `log N(x)` without the prior: forward substitution `L z = x - mu`, then `-|z|^2 / 2`.
    // Index loops: forward substitution as written, `z[b]` read while `z[a]` is being built.
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    fn log_pdf(&self, v: usize, x: &[f64]) -> f64 {
        let mut z = [0.0; MAX_DIM];
        let mut q = 0.0;
        for a in 0..v {
            let mut r = x[a] - self.mean[a];
            for b in 0..a {
                r -= self.chol[a * MAX_DIM + b] * z[b];
            }
            let za = r * self.inv_diag[a];
            z[a] = za;
            q += za * za;
        }
        self.log_norm - 0.5 * q
    }
}

/// `exp(x)` for `x <= 0`, branch-free so that loops over it vectorise: `x = k ln 2 + r` with
/// `|r| <= ln 2 / 2` (k rounded by the 1.5 * 2^52 shifter, which also leaves k in the low
/// bits), a degree-13 Taylor polynomial for `exp(r)` in Estrin's form (truncation below 1e-17
/// relative) and `2^k` built from its bits. Results below the smallest normal number
/// (`x < -708`) are returned as 0.
#[inline(always)]
pub fn exp_non_positive(x: f64) -> f64 {
    // ln 2 split as in fdlibm: LN2_HI's trailing zero bits keep `k * LN2_HI` exact. Written
    // with the digits an f64 holds; the assertion pins its bits.
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const _: () = assert!(LN2_HI.to_bits() == 0x3FE6_2E42_FEE0_0000);
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    const SHIFTER: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52
    let xc = x.max(-708.0);
    let t = xc * std::f64::consts::LOG2_E + SHIFTER;
    let k = t - SHIFTER;
    let r = (xc - k * LN2_HI) - k * LN2_LO;
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    const C: [f64; 14] = [
        1.0,
        1.0,
        1.0 / 2.0,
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
    let p01 = C[0] + C[1] * r;
    let p23 = C[2] + C[3] * r;
    let p45 = C[4] + C[5] * r;
    let p67 = C[6] + C[7] * r;
    let p89 = C[8] + C[9] * r;
    let p1011 = C[10] + C[11] * r;
    let p1213 = C[12] + C[13] * r;
    let p0_3 = p01 + p23 * r2;
    let p4_7 = p45 + p67 * r2;
    let p8_11 = p89 + p1011 * r2;
    let p0_7 = p0_3 + p4_7 * r4;
    let p8_13 = p8_11 + p1213 * r4;
    let p = p0_7 + p8_13 * r8;
    // t's bits are those of 1.5 * 2^52 plus k: subtract them, add the exponent bias, shift.
    let k_bits = t
        .to_bits()
        .wrapping_sub(SHIFTER.to_bits())
        .wrapping_add(1023)
        << 52;
    let value = p * f64::from_bits(k_bits);
    if x < -708.0 {
        0.0
    } else {
        value
    }
}

/// Samples processed together by the kernels: independent chains the CPU overlaps and the
/// compiler turns into SIMD lanes.
pub(super) const LANES: usize = 4;
/// Lanes of the M-step kernel, whose V (V + 3) / 2 accumulators per lane must fit in registers.
pub(super) const M_LANES: usize = 2;

/// `log_joint[s] += log N(X_sj)` for every sample s of one frame.
// Index loops over fixed-size lane arrays keep the kernel auto-vectorised (benchmarked vs numpy).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
pub(super) fn accumulate_log_pdf(v: usize, g: &KernelGaussian, x: &[f64], log_joint: &mut [f64]) {
    let mut lj = log_joint.chunks_exact_mut(LANES);
    let mut xs = x.chunks_exact(v * LANES);
    for (l4, x4) in (&mut lj).zip(&mut xs) {
        let mut z = [[0.0; LANES]; MAX_DIM];
        let mut q = [0.0; LANES];
        for a in 0..v {
            let mut r = [0.0; LANES];
            for l in 0..LANES {
                r[l] = x4[l * v + a] - g.mean[a];
            }
            for b in 0..a {
                let c = g.chol[a * MAX_DIM + b];
                for l in 0..LANES {
                    r[l] -= c * z[b][l];
                }
            }
            for l in 0..LANES {
                z[a][l] = r[l] * g.inv_diag[a];
                q[l] += z[a][l] * z[a][l];
            }
        }
        for l in 0..LANES {
            l4[l] += g.log_norm - 0.5 * q[l];
        }
    }
    for (l, xs) in lj
        .into_remainder()
        .iter_mut()
        .zip(xs.remainder().chunks_exact(v))
    {
        *l += g.log_pdf(v, xs);
    }
}

/// Weighted first and second moments about `c` of one frame's samples:
/// `s1 = sum_s w_s (x_s - c)`, `s2 = sum_s w_s (x_s - c)(x_s - c)^T` (lower triangle, row-major).
// Index loops over fixed-size lane arrays keep the kernel auto-vectorised (benchmarked vs numpy).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
pub(super) fn weighted_moments(
    v: usize,
    x: &[f64],
    w: &[f64],
    c: &[f64; MAX_DIM],
    s1: &mut [f64; MAX_DIM],
    s2: &mut [f64; MAX_DIM * MAX_DIM],
) {
    let mut l1 = [[0.0; M_LANES]; MAX_DIM];
    let mut l2 = [[0.0; M_LANES]; MAX_DIM * (MAX_DIM + 1) / 2];
    let mut xs = x.chunks_exact(v * M_LANES);
    let mut ws = w.chunks_exact(M_LANES);
    for (x4, w4) in (&mut xs).zip(&mut ws) {
        let mut d = [[0.0; M_LANES]; MAX_DIM];
        for a in 0..v {
            for l in 0..M_LANES {
                d[a][l] = x4[l * v + a] - c[a];
                l1[a][l] += w4[l] * d[a][l];
            }
        }
        let mut e = 0;
        for a in 0..v {
            let mut wd = [0.0; M_LANES];
            for l in 0..M_LANES {
                wd[l] = w4[l] * d[a][l];
            }
            for b in 0..=a {
                for l in 0..M_LANES {
                    l2[e][l] += wd[l] * d[b][l];
                }
                e += 1;
            }
        }
    }
    let mut e = 0;
    for a in 0..v {
        s1[a] = l1[a].iter().sum();
        for b in 0..=a {
            s2[a * MAX_DIM + b] = l2[e].iter().sum();
            e += 1;
        }
    }
    for (xs, &ws) in xs.remainder().chunks_exact(v).zip(ws.remainder()) {
        for a in 0..v {
            let da = xs[a] - c[a];
            s1[a] += ws * da;
            for b in 0..=a {
                s2[a * MAX_DIM + b] += ws * da * (xs[b] - c[b]);
            }
        }
    }
}

/// Whether this CPU runs the AVX2 + FMA builds of the EM kernels and of the fixed-size tick
/// (checked once, then cached by std: an atomic load, no lock). The portable build runs
/// everywhere else.
#[cfg(target_arch = "x86_64")]
pub(crate) fn wide_simd() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}
