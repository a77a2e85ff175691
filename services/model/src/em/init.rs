//! EM's three initialisations: pbdlib's time-based bins, pbdlib's kbins (equal runs of
//! samples per demo) and a seeded k-means++, each a partition of the samples ([`groups`])
//! ending in its moments.

use nalgebra::{DMatrix, DVector};

use super::kernels::{weighted_moments, MAX_DIM};
use super::EmError;
use skillspring_proto::InitKind;

use crate::demos::TrainingData;
use crate::gmm::TpGmm;
use crate::linalg::add_to_diagonal;
use crate::rng::Rng;

/// The initial model of a partition of the samples: each group's sample mean and covariance
/// (N - 1) per frame, plus `init_reg I`; priors proportional to the group sizes. [`groups`]
/// gives every group the V + 1 samples of a full-rank covariance.
fn model_from_groups(data: &TrainingData, groups: &[Vec<usize>], init_reg: f64) -> TpGmm {
    let (n, v) = (data.samples(), data.dim());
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
    gmm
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
/// The samples each of the `k` initial components starts from, by `kind`; each group holds at
/// least `needed` samples or the error names it.
pub(crate) fn groups(
    data: &TrainingData,
    kind: InitKind,
    k: usize,
    seed: u64,
    needed: usize,
) -> Result<Vec<Vec<usize>>, EmError> {
    let groups = match kind {
        InitKind::Time => {
            let (groups, sep) = time_groups(data, k);
            if let Some((i, g)) = sparse(&groups, needed) {
                return Err(EmError::SparseInitBin {
                    needed,
                    component: i,
                    count: g.len(),
                    from: sep[i],
                    to: sep[i + 1],
                });
            }
            groups
        }
        InitKind::Kbins => {
            let groups = kbins_groups(&data.demo_lengths, k);
            if let Some((i, g)) = sparse(&groups, needed) {
                let t = |s: Option<&usize>| s.map_or(f64::NAN, |&s| data.local[0][(0, s)]);
                return Err(EmError::SparseInitBin {
                    needed,
                    component: i,
                    count: g.len(),
                    from: t(g.first()),
                    to: t(g.last()),
                });
            }
            groups
        }
        InitKind::Kmeans => {
            let points = Points::stacked(data);
            let mut centers = seed_centers(&points, k, &mut Rng::seed(seed));
            let assignment = lloyd(&points, &mut centers, k);
            let groups: Vec<Vec<usize>> = (0..k)
                .map(|i| (0..points.n).filter(|&c| assignment[c] == i).collect())
                .collect();
            if let Some((i, g)) = sparse(&groups, needed) {
                return Err(EmError::SparseCluster {
                    needed,
                    component: i,
                    count: g.len(),
                });
            }
            groups
        }
    };
    Ok(groups)
}

/// The first group with fewer than `needed` samples.
fn sparse(groups: &[Vec<usize>], needed: usize) -> Option<(usize, &Vec<usize>)> {
    groups.iter().enumerate().find(|(_, g)| g.len() < needed)
}

/// pbdlib's time bins: K equal bins between the first input's min and max, bin i holding
/// `sep_i <= u < sep_{i+1}` (the max itself falls in no bin); the groups and the edges.
fn time_groups(data: &TrainingData, k: usize) -> (Vec<Vec<usize>>, Vec<f64>) {
    let t = data.local[0].row(0);
    let (lo, hi) = t
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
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
    (groups, sep)
}

/// pbdlib's `init_GMM_kbins` partition: each demo (of `lengths` samples, in order) cut into K
/// runs with edges `round(linspace(0, N, K + 1))` (MATLAB's round, half away from zero, as
/// f64's), bin i pooling its run from every demo.
pub(crate) fn kbins_groups(lengths: &[usize], k: usize) -> Vec<Vec<usize>> {
    let mut groups = vec![Vec::new(); k];
    let mut start = 0;
    for &len in lengths {
        let edge = |i: usize| (len as f64 * i as f64 / k as f64).round() as usize;
        for (i, group) in groups.iter_mut().enumerate() {
            group.extend(start + edge(i)..start + edge(i + 1));
        }
        start += len;
    }
    groups
}

/// The initial model of `kind` with `k` components: every group's moments in every frame
/// (normalised by n − 1, + `init_reg` I), priors proportional to the group sizes.
pub fn init(
    data: &TrainingData,
    kind: InitKind,
    k: usize,
    init_reg: f64,
    seed: u64,
) -> Result<TpGmm, EmError> {
    check_sample_count(data, k)?;
    let groups = groups(data, kind, k, seed, data.dim() + 1)?;
    Ok(model_from_groups(data, &groups, init_reg))
}

/// pbdlib's `init_tensorGMM_timeBased` ([`init`] with time bins).
pub fn init_time_based(data: &TrainingData, k: usize, init_reg: f64) -> Result<TpGmm, EmError> {
    init(data, InitKind::Time, k, init_reg, 0)
}

/// Seeded k-means++ then Lloyd iterations ([`init`] with k-means).
pub fn init_kmeans(
    data: &TrainingData,
    k: usize,
    init_reg: f64,
    seed: u64,
) -> Result<TpGmm, EmError> {
    init(data, InitKind::Kmeans, k, init_reg, seed)
}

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

#[cfg(test)]
mod tests {
    use super::kbins_groups;

    #[test]
    fn kbins_edges_round_like_matlab() {
        // round(linspace(0, 50, 6)) = 0 10 20 30 40 50; round(linspace(0, 7, 2 + 1)) = 0 4 7
        // (3.5 rounds away from zero); a second demo's samples follow the first's.
        let g = kbins_groups(&[50], 5);
        assert_eq!(g.iter().map(Vec::len).collect::<Vec<_>>(), vec![10; 5]);
        assert_eq!(g[1].first(), Some(&10));
        let g = kbins_groups(&[7, 7], 2);
        assert_eq!(g[0], vec![0, 1, 2, 3, 7, 8, 9, 10]);
        assert_eq!(g[1], vec![4, 5, 6, 11, 12, 13]);
    }
}
