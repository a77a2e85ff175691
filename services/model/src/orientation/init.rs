//! pbdlib's `init_GMM_kbins` (docs/method.md, item 12): every demo cut into K equal runs of
//! samples, bin i pooling its run from every demo, in every frame.

use nalgebra::{DMatrix, DVector};
use skillspring_proto::quat;

use super::OrientedData;
use crate::em::EmError;
use crate::gmm::TpGmm;

/// The bin edges of a demo of `n` samples: `round(linspace(0, n, k + 1))` (MATLAB's round,
/// half away from zero, as f64's).
fn edges(n: usize, k: usize) -> Vec<usize> {
    (0..=k)
        .map(|i| (n as f64 * i as f64 / k as f64).round() as usize)
        .collect()
}

/// The initial model of `k` components: per bin and frame, the mean and covariance
/// (normalised by n − 1, + `init_reg` I) of `[u; y; logmap(q, base)]`, the orientation mean
/// mapped back by `expmap(·, base)`; priors proportional to the bin sizes. Item 12's base is
/// the identity; pbdlib's S³ demo uses `[1, 0, 0, 0]` (its `(w, x, y, z) = (0, 1, 0, 0)`).
pub fn init_kbins(
    data: &OrientedData,
    k: usize,
    base: [f64; 4],
    init_reg: f64,
) -> Result<TpGmm, EmError> {
    let d = &data.data;
    let (e, p) = (d.dim(), d.frames());
    let v = e + 3;
    let needed = 2;
    let mut bins: Vec<Vec<usize>> = vec![Vec::new(); k];
    let mut start = 0;
    for &len in &d.demo_lengths {
        let cut = edges(len, k);
        for (i, bin) in bins.iter_mut().enumerate() {
            bin.extend(start + cut[i]..start + cut[i + 1]);
        }
        start += len;
    }
    let total: usize = bins.iter().map(Vec::len).sum();
    let mut gmm = TpGmm {
        priors: Vec::with_capacity(k),
        mu: Vec::with_capacity(k),
        sigma: Vec::with_capacity(k),
        input_dim: d.input_dim,
        mu_q: Some(Vec::with_capacity(k)),
    };
    for (i, bin) in bins.iter().enumerate() {
        if bin.len() < needed {
            let edge = |s: Option<&usize>| s.map_or(f64::NAN, |&s| d.local[0][(0, s)]);
            return Err(EmError::SparseInitBin {
                needed,
                component: i,
                count: bin.len(),
                from: edge(bin.first()),
                to: edge(bin.last()),
            });
        }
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

#[cfg(test)]
mod tests {
    use super::edges;

    #[test]
    fn edges_round_like_matlab() {
        // round(linspace(0, 50, 6)) = 0 10 20 30 40 50; round(linspace(0, 7, 3)) = 0 4 7
        // (3.5 rounds away from zero).
        assert_eq!(edges(50, 5), vec![0, 10, 20, 30, 40, 50]);
        assert_eq!(edges(7, 2), vec![0, 4, 7]);
    }
}
