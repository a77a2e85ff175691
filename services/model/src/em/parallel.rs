//! EM on both cores: the E-step's samples and the M-step's components split over threads, so
//! that every number is computed by the same arithmetic whichever thread computes it.

use super::kernels::{accumulate_log_pdf, exp_non_positive, KernelGaussian};

/// Samples x components x frames from which EM splits its components over both cores: below,
/// starting a thread per step costs more than it saves.
pub const PARALLEL_WORK: usize = 100_000;

/// The threads EM uses for `samples` of `components` in `frames`: one, or from
/// [`PARALLEL_WORK`] on two (at most the machine's). Each component's arithmetic is the same
/// on any thread, so the model's bits do not depend on it.
pub fn threads_for(samples: usize, components: usize, frames: usize) -> usize {
    let work = samples.saturating_mul(components).saturating_mul(frames);
    if work < PARALLEL_WORK || components < 2 {
        return 1;
    }
    std::thread::available_parallelism().map_or(1, |n| n.get().min(2))
}

/// Runs `f(i, item)` on every item, the items split into `threads` contiguous runs, each run on
/// a thread of its own (the first on the caller's).
pub(super) fn split_over<T: Send>(
    items: &mut [T],
    threads: usize,
    f: impl Fn(usize, &mut T) + Sync,
) {
    if threads <= 1 || items.len() < 2 {
        items.iter_mut().enumerate().for_each(|(i, t)| f(i, t));
        return;
    }
    let per = items.len().div_ceil(threads);
    std::thread::scope(|scope| {
        let mut runs = items.chunks_mut(per).enumerate();
        let first = runs.next();
        for (r, run) in runs {
            let f = &f;
            scope.spawn(move || {
                run.iter_mut()
                    .enumerate()
                    .for_each(|(i, t)| f(r * per + i, t))
            });
        }
        if let Some((_, run)) = first {
            run.iter_mut().enumerate().for_each(|(i, t)| f(i, t));
        }
    });
}

/// One thread's run of samples in the E-step: from sample `lo`, each component's log joint
/// and responsibilities there, and the per-sample max, sum and reciprocal.
pub(super) struct SampleRun<'a> {
    pub lo: usize,
    pub log_joint: Vec<&'a mut [f64]>,
    pub gamma: Vec<&'a mut [f64]>,
    pub max: &'a mut [f64],
    pub sum: &'a mut [f64],
    pub inv: &'a mut [f64],
    pub finite: bool,
}

impl SampleRun<'_> {
    /// `log pi_i + sum_j log N(X_sj | ...)` for the run's samples (`gaussians[i * P + j]`).
    #[inline(always)]
    pub fn log_joints(
        &mut self,
        priors: &[f64],
        gaussians: &[KernelGaussian],
        local: &[Vec<f64>],
        (v, p): (usize, usize),
    ) {
        let (lo, len) = (self.lo, self.max.len());
        for (i, lj) in self.log_joint.iter_mut().enumerate() {
            lj.fill(priors[i].ln());
            for (j, x) in local.iter().enumerate() {
                let x = &x[lo * v..(lo + len) * v];
                with_const_dim!(v, accumulate_log_pdf(&gaussians[i * p + j], x, lj));
            }
        }
    }

    /// `gamma_is = exp(log_joint_is - max_s) / sum_s` for the run's samples; `finite` false
    /// when a sample's max is not finite.
    #[inline(always)]
    pub fn responsibilities(&mut self) {
        self.max.fill(f64::NEG_INFINITY);
        for lj in &self.log_joint {
            self.max
                .iter_mut()
                .zip(lj.iter())
                .for_each(|(m, l)| *m = m.max(*l));
        }
        if self.max.iter().any(|m| !m.is_finite()) {
            self.finite = false;
            return;
        }
        self.sum.fill(0.0);
        for (g, lj) in self.gamma.iter_mut().zip(&self.log_joint) {
            let terms = g.iter_mut().zip(lj.iter());
            for ((g, l), (m, s)) in terms.zip(self.max.iter().zip(self.sum.iter_mut())) {
                *g = exp_non_positive(l - m);
                *s += *g;
            }
        }
        self.inv
            .iter_mut()
            .zip(self.sum.iter())
            .for_each(|(r, s)| *r = 1.0 / s);
        for g in &mut self.gamma {
            g.iter_mut().zip(self.inv.iter()).for_each(|(g, r)| *g *= r);
        }
    }
}
