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
        mu_q: None,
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
pub fn init_kmeans(
    data: &TrainingData,
    k: usize,
    init_reg: f64,
    seed: u64,
) -> Result<TpGmm, EmError> {
    check_sample_count(data, k)?;
    let points = Points::stacked(data);
    let mut centers = seed_centers(&points, k, &mut Rng::seed(seed));
    let assignment = lloyd(&points, &mut centers, k);
    let groups: Vec<Vec<usize>> = (0..k)
        .map(|i| (0..points.n).filter(|&c| assignment[c] == i).collect())
        .collect();
    model_from_groups(data, &groups, init_reg, |component, count, needed| {
        EmError::SparseCluster {
            needed,
            component,
            count,
        }
    })
}

/// The samples as points of k-means: sample `c`'s columns of every frame, one after another.
struct Points {
    n: usize,
    dim: usize,
    flat: Vec<f64>,
}

impl Points {
    fn stacked(data: &TrainingData) -> Points {
        let (n, v) = (data.samples(), data.dim());
        let dim = v * data.frames();
        let mut flat = vec![0.0; n * dim];
        for c in 0..n {
            let out = &mut flat[c * dim..(c + 1) * dim];
            for (j, x) in data.local.iter().enumerate() {
                out[j * v..(j + 1) * v].copy_from_slice(x.column(c).as_slice());
            }
        }
        Points { n, dim, flat }
    }

    fn p(&self, c: usize) -> &[f64] {
        &self.flat[c * self.dim..(c + 1) * self.dim]
    }
}

fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>()
}

/// k-means++: the first center a uniform sample, each next one drawn with probability
/// proportional to its squared distance to the nearest center so far (uniform if all are 0).
fn seed_centers(points: &Points, k: usize, rng: &mut Rng) -> Vec<Vec<f64>> {
    let n = points.n;
    let mut centers: Vec<Vec<f64>> = vec![points.p(rng.below(n)).to_vec()];
    let mut nearest: Vec<f64> = (0..n).map(|c| dist2(points.p(c), &centers[0])).collect();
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
        centers.push(points.p(next).to_vec());
        let last = centers.last().expect("just pushed");
        for (c, near) in nearest.iter_mut().enumerate() {
            *near = near.min(dist2(points.p(c), last));
        }
    }
    centers
}

/// Lloyd's iterations: each sample to its nearest of the `k` centers (the first of equals), each center to
/// its members' mean (an empty cluster keeps its center), until no assignment changes (at most
/// 100 rounds). Returns each sample's cluster.
fn lloyd(points: &Points, centers: &mut [Vec<f64>], k: usize) -> Vec<usize> {
    let n = points.n;
    let mut assignment = vec![usize::MAX; n];
    for _ in 0..100 {
        let mut changed = false;
        for (c, assigned) in assignment.iter_mut().enumerate() {
            let p = points.p(c);
            let best = (0..k)
                .min_by(|&a, &b| dist2(p, &centers[a]).total_cmp(&dist2(p, &centers[b])))
                .expect("k >= 1");
            if *assigned != best {
                *assigned = best;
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
                for (x, y) in center.iter_mut().zip(points.p(c)) {
                    *x += y / members.len() as f64;
                }
            }
        }
    }
    assignment
}
