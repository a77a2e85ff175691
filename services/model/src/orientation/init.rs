//! pbdlib's `init_GMM_kbins` (docs/method.md, item 12): every demo cut into K equal runs of
//! samples, bin i pooling its run from every demo, in every frame.

use nalgebra::{DMatrix, DVector};
use skillspring_proto::quat;

use super::OrientedData;
use skillspring_proto::InitKind;

use crate::em::{groups, EmError};
use crate::gmm::TpGmm;

/// The initial model of `kind` with `k` components (docs/method.md, item 12): per group of
/// [`crate::em::groups`] and frame, the mean and covariance (normalised by n − 1, + `init_reg`
/// I) of `[u; y; logmap(q, base)]`, the orientation mean mapped back by `expmap(·, base)`;
/// priors proportional to the group sizes. Item 12's base is the identity; pbdlib's S³ demo
/// uses `[1, 0, 0, 0]` (its `(w, x, y, z) = (0, 1, 0, 0)`).
pub fn init(
    data: &OrientedData<'_>,
    kind: InitKind,
    k: usize,
    base: [f64; 4],
    init_reg: f64,
    seed: u64,
) -> Result<TpGmm, EmError> {
    let d = &data.data;
    let (e, p) = (d.dim(), d.frames());
    let v = e + 3;
    let bins = groups(d, kind, k, seed, v + 1)?;
    let total: usize = bins.iter().map(Vec::len).sum();
    let mut gmm = TpGmm {
        priors: Vec::with_capacity(k),
        mu: Vec::with_capacity(k),
        sigma: Vec::with_capacity(k),
        input_dim: d.input_dim,
        mu_q: Some(Vec::with_capacity(k)),
    };
    for bin in &bins {
        let (mut mus, mut sigmas, mut qs) = (Vec::new(), Vec::new(), Vec::new());
        for j in 0..p {
            let rows = DMatrix::from_fn(v, bin.len(), |r, c| {
                let n = bin[c];
                if r < e {
                    d.local[j][(r, n)]
                } else {
                    quat::logmap(data.q[j][n], base)[r - e]
                }
            });
            let mean: DVector<f64> = rows.column_mean();
            let centred = DMatrix::from_fn(v, bin.len(), |r, c| rows[(r, c)] - mean[r]);
            let mut sigma = &centred * centred.transpose() / (bin.len() - 1) as f64;
            for a in 0..v {
                sigma[(a, a)] += init_reg;
            }
            let u = [mean[e], mean[e + 1], mean[e + 2]];
            qs.push(quat::expmap(u, base));
            mus.push(mean.rows(0, e).into_owned());
            sigmas.push(sigma);
        }
        gmm.priors.push(bin.len() as f64 / total as f64);
        gmm.mu.push(mus);
        gmm.sigma.push(sigmas);
        gmm.mu_q.as_mut().expect("set above").push(qs);
    }
    Ok(gmm)
}

/// pbdlib's `init_GMM_kbins` on the manifold: [`init`] with kbins.
pub fn init_kbins(
    data: &OrientedData<'_>,
    k: usize,
    base: [f64; 4],
    init_reg: f64,
) -> Result<TpGmm, EmError> {
    init(data, InitKind::Kbins, k, base, init_reg, 0)
}
