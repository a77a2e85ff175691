//! EM's two initialisations: pbdlib's time-based bins and a seeded k-means++, both ending in
//! the moments of a partition of the samples.

use nalgebra::{DMatrix, DVector};

use super::kernels::{weighted_moments, MAX_DIM};
use super::EmError;
use crate::demos::TrainingData;
use crate::gmm::TpGmm;
use crate::linalg::add_to_diagonal;
use crate::rng::Rng;

/// The initial model of a partition of the samples: each group's sample mean and covariance
/// (N - 1) per frame, plus `init_reg I`; priors proportional to the group sizes. A group with
/// fewer than the V + 1 samples of a full-rank covariance is refused with
/// `sparse(group, count, needed)`.
fn model_from_groups(
    data: &TrainingData,
    groups: &[Vec<usize>],
    init_reg: f64,
    sparse: impl FnOnce(usize, usize, usize) -> EmError,
) -> Result<TpGmm, EmError> {
    let (n, v) = (data.samples(), data.dim());
    if let Some((i, g)) = groups.iter().enumerate().find(|(_, g)| g.len() < v + 1) {
        return Err(sparse(i, g.len(), v + 1));
    }
    let total: usize = groups.iter().map(Vec::len).sum();
    let mut gmm = TpGmm {
        priors: vec![],
        mu: vec![],
        sigma: vec![],
        input_dim: data.input_dim,
    };
    let mut w = vec![0.0; n];
    let (mut s1, mut s2) = ([0.0; MAX_DIM], [0.0; MAX_DIM * MAX_DIM]);
    for cols in groups {
        let m = cols.len() as f64;
        gmm.priors.push(m / total as f64);
        w.fill(0.0);
        cols.iter().for_each(|&c| w[c] = 1.0 / m);
        let (mut mus, mut sigmas) = (vec![], vec![]);
        for x in &data.local {
            // Moments about the group's first sample: close enough to avoid cancellation.
            let mut c = [0.0; MAX_DIM];
            c[..v].copy_from_slice(x.column(cols[0]).as_slice());
            with_const_dim!(v, weighted_moments(x.as_slice(), &w, &c, &mut s1, &mut s2));
            let mean = DVector::from_fn(v, |a, _| c[a] + s1[a]);
            let mut cov = DMatrix::from_fn(v, v, |a, b| {
                let (a, b) = if b <= a { (a, b) } else { (b, a) };
                (s2[a * MAX_DIM + b] - s1[a] * s1[b]) * m / (m - 1.0)
            });
            add_to_diagonal(&mut cov, init_reg);
            mus.push(mean);
            sigmas.push(cov);
        }
        gmm.mu.push(mus);
        gmm.sigma.push(sigmas);
    }
    Ok(gmm)
}

/// Each component needs V + 1 samples for a full-rank covariance estimate.
pub(super) fn check_sample_count(data: &TrainingData, k: usize) -> Result<(), EmError> {
    let needed = (data.dim() + 1) * k;
    if data.samples() < needed {
        return Err(EmError::TooFewSamples {
            components: k,
            needed,
            samples: data.samples(),
        });
    }
    Ok(())
}

/// pbdlib's `init_tensorGMM_timeBased`: K equal bins of the first input dimension between its
/// min and max, bin i holding `sep_i <= u < sep_{i+1}` (so the samples at the max fall in no
/// bin), each bin's sample mean and covariance (N - 1) per frame plus `init_reg I`, priors
/// proportional to the bin counts.
pub fn init_time_based(data: &TrainingData, k: usize, init_reg: f64) -> Result<TpGmm, EmError> {
    check_sample_count(data, k)?;
    let t = data.local[0].row(0);
    let (lo, hi) = t
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    // numpy's linspace: start + i * step, the last one exactly `hi`.
    let step = (hi - lo) / k as f64;
    let sep: Vec<f64> = (0..=k)
        .map(|i| if i == k { hi } else { lo + i as f64 * step })
        .collect();
    let mut groups = vec![Vec::new(); k];
    for (n, &u) in t.iter().enumerate() {
        if let Some(i) = (0..k).find(|&i| sep[i] <= u && u < sep[i + 1]) {
            groups[i].push(n);
        }
    }
    model_from_groups(data, &groups, init_reg, |component, count, needed| {
        EmError::SparseInitBin {
            needed,
            component,
            count,
            from: sep[component],
            to: sep[component + 1],
        }
    })
}

/// k-means++ seeding (Arthur and Vassilvitskii 2007) on the samples stacked over all frames,
/// deterministic for a seed, then Lloyd iterations until the assignment is stable (at most 100);
/// each cluster's moments plus `init_reg I` as in [`init_time_based`].
// `c` is a sample index shared by `p(c)`, `nearest` and `assignment`, as in the k-means sums.
#[allow(clippy::needless_range_loop)]
pub fn init_kmeans(
    data: &TrainingData,
    k: usize,
    init_reg: f64,
    seed: u64,
) -> Result<TpGmm, EmError> {
    check_sample_count(data, k)?;
    let n = data.samples();
    let v = data.dim();
    let dim = v * data.frames();
    let point = |c: usize, out: &mut [f64]| {
        for (j, x) in data.local.iter().enumerate() {
            out[j * v..(j + 1) * v].copy_from_slice(x.column(c).as_slice());
        }
    };
    let mut points = vec![0.0; n * dim];
    for c in 0..n {
        point(c, &mut points[c * dim..(c + 1) * dim]);
    }
    let p = |c: usize| &points[c * dim..(c + 1) * dim];
    let dist2 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();

    let mut rng = Rng::seed(seed);
    let mut centers: Vec<Vec<f64>> = vec![p(rng.below(n)).to_vec()];
    let mut nearest: Vec<f64> = (0..n).map(|c| dist2(p(c), &centers[0])).collect();
    while centers.len() < k {
        let total: f64 = nearest.iter().sum();
        let next = if total > 0.0 {
            let mut target = rng.uniform() * total;
            let mut chosen = n - 1;
            for (c, d) in nearest.iter().enumerate() {
                if target < *d {
                    chosen = c;
                    break;
                }
                target -= d;
            }
            chosen
        } else {
            rng.below(n)
        };
        centers.push(p(next).to_vec());
        let last = centers.last().expect("just pushed");
        for c in 0..n {
            nearest[c] = nearest[c].min(dist2(p(c), last));
        }
    }
    let mut assignment = vec![usize::MAX; n];
    for _ in 0..100 {
        let mut changed = false;
        for c in 0..n {
            let best = (0..k)
                .min_by(|&a, &b| dist2(p(c), &centers[a]).total_cmp(&dist2(p(c), &centers[b])))
                .expect("k >= 1");
            if assignment[c] != best {
                assignment[c] = best;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        for (i, center) in centers.iter_mut().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&c| assignment[c] == i).collect();
            if members.is_empty() {
                continue;
            }
            center.fill(0.0);
            for &c in &members {
                for (x, y) in center.iter_mut().zip(p(c)) {
                    *x += y / members.len() as f64;
                }
            }
        }
    }
    let groups: Vec<Vec<usize>> = (0..k)
        .map(|i| (0..n).filter(|&c| assignment[c] == i).collect())
        .collect();
    model_from_groups(data, &groups, init_reg, |component, count, needed| {
        EmError::SparseCluster {
            needed,
            component,
            count,
        }
    })
}
