//! Training settings checked once, at the edge, into a type that cannot be invalid (the
//! `Params` -> `ValidParams` pattern of linfa).

use skillspring_proto::{InitKind, InputKind, KpRange, TrainingSettings};

/// Largest K accepted; beyond it the EM is slow and the model meaningless for a few demos.
pub const MAX_COMPONENTS: usize = 256;
/// Largest max_iter accepted: pbdlib's default is 100 and EM on demos converges in tens of
/// iterations; a larger bound only lets one request hold a worker for hours.
pub const MAX_ITERATIONS: usize = 10_000;
/// Longest smoothing window accepted (s): a window longer than a demonstration's motion fits
/// one parabola through all of it, and demos last seconds; beyond this it is a typo (ms?).
pub const MAX_SMOOTH: f64 = 10.0;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    #[error("components must be between 1 and {MAX_COMPONENTS}, got {0}")]
    Components(usize),
    #[error("{name} must be a positive finite number, got {value}")]
    NotPositive { name: &'static str, value: f64 },
    #[error("{name} must be a finite number >= 0, got {value}")]
    Negative { name: &'static str, value: f64 },
    #[error("max_iter ({max_iter}) must exceed min_iter ({min_iter}) + 1 so that EM can stop by its rule")]
    Iterations { min_iter: usize, max_iter: usize },
    #[error("min_iter must be at least 1 (EM compares each iteration with the one before), got 0")]
    MinIterations,
    #[error("max_iter must be at most {MAX_ITERATIONS}, got {0}")]
    MaxIterations(usize),
    #[error("smooth must be a window in seconds, above 0 and at most {MAX_SMOOTH}, got {0}")]
    Smooth(f64),
    #[error("variable stiffness needs 0 < kp_min <= kp_max, both finite, got kp_min = {kp_min}, kp_max = {kp_max}")]
    StiffnessRange { kp_min: f64, kp_max: f64 },
}

/// Settings that passed [`check`].
#[derive(Debug, Clone, PartialEq)]
pub struct ValidSettings {
    settings: TrainingSettings,
    kv: f64,
}

fn positive(name: &'static str, value: f64) -> Result<(), SettingsError> {
    if value > 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(SettingsError::NotPositive { name, value })
    }
}

fn non_negative(name: &'static str, value: f64) -> Result<(), SettingsError> {
    if value >= 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(SettingsError::Negative { name, value })
    }
}

/// Validates training settings.
pub fn check(settings: &TrainingSettings) -> Result<ValidSettings, SettingsError> {
    if settings.components == 0 || settings.components > MAX_COMPONENTS {
        return Err(SettingsError::Components(settings.components));
    }
    positive("kp", settings.kp)?;
    let kv = settings.kv_or_default();
    // kv = 0 would leave the spring undamped: the robot would oscillate about the attractor.
    positive("kv", kv)?;
    non_negative("reg", settings.reg)?;
    non_negative("init_reg", settings.init_reg)?;
    non_negative("tol", settings.tol)?;
    positive("phase_alpha", settings.phase_alpha)?;
    if let Some(window) = settings.smooth {
        if !(window > 0.0 && window <= MAX_SMOOTH) {
            return Err(SettingsError::Smooth(window));
        }
    }
    if let Some(KpRange { kp_min, kp_max }) = settings.variable_stiffness {
        if !(kp_min > 0.0 && kp_min <= kp_max && kp_max.is_finite()) {
            return Err(SettingsError::StiffnessRange { kp_min, kp_max });
        }
    }
    if settings.min_iter == 0 {
        return Err(SettingsError::MinIterations);
    }
    if settings.max_iter > MAX_ITERATIONS {
        return Err(SettingsError::MaxIterations(settings.max_iter));
    }
    if settings.max_iter < settings.min_iter.saturating_add(2) {
        return Err(SettingsError::Iterations {
            min_iter: settings.min_iter,
            max_iter: settings.max_iter,
        });
    }
    Ok(ValidSettings {
        settings: settings.clone(),
        kv,
    })
}

impl ValidSettings {
    pub fn components(&self) -> usize {
        self.settings.components
    }
    pub fn kp(&self) -> f64 {
        self.settings.kp
    }
    pub fn kv(&self) -> f64 {
        self.kv
    }
    pub fn variable_stiffness(&self) -> Option<KpRange> {
        self.settings.variable_stiffness
    }
    pub fn input(&self) -> InputKind {
        self.settings.input
    }
    pub fn init(&self) -> InitKind {
        self.settings.init
    }
    pub fn reg(&self) -> f64 {
        self.settings.reg
    }
    pub fn init_reg(&self) -> f64 {
        self.settings.init_reg
    }
    pub fn tol(&self) -> f64 {
        self.settings.tol
    }
    pub fn min_iter(&self) -> usize {
        self.settings.min_iter
    }
    pub fn max_iter(&self) -> usize {
        self.settings.max_iter
    }
    pub fn seed(&self) -> u64 {
        self.settings.seed
    }
    pub fn phase_alpha(&self) -> f64 {
        self.settings.phase_alpha
    }
    /// The smoothing window (s), or `None`: pbdlib's forward differences.
    pub fn smooth(&self) -> Option<f64> {
        self.settings.smooth
    }
    /// The settings as given (for the model file).
    pub fn as_settings(&self) -> &TrainingSettings {
        &self.settings
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The message expected and the change that should cause it.
    type Case = (&'static str, Box<dyn Fn(&mut TrainingSettings)>);

    fn with(f: impl FnOnce(&mut TrainingSettings)) -> Result<ValidSettings, SettingsError> {
        let mut s = TrainingSettings::with_components(3);
        f(&mut s);
        check(&s)
    }

    #[test]
    fn the_defaults_pass_and_every_bad_number_is_named() {
        assert!(with(|_| ()).is_ok());
        assert!(with(|s| s.smooth = Some(0.15)).is_ok());
        assert!(with(|s| s.smooth = Some(MAX_SMOOTH)).is_ok());
        let range = |kp_min, kp_max| Some(KpRange { kp_min, kp_max });
        assert!(with(|s| s.variable_stiffness = range(50.0, 200.0)).is_ok());
        assert!(with(|s| s.variable_stiffness = range(80.0, 80.0)).is_ok());
        let cases: [Case; 19] = [
            ("components must be between 1 and 256, got 0", Box::new(|s| s.components = 0)),
            ("components must be between 1 and 256, got 257", Box::new(|s| s.components = 257)),
            ("kp must be a positive finite number, got NaN", Box::new(|s| s.kp = f64::NAN)),
            ("kp must be a positive finite number, got 0", Box::new(|s| s.kp = 0.0)),
            ("kv must be a positive finite number, got 0", Box::new(|s| s.kv = Some(0.0))),
            ("kv must be a positive finite number, got inf", Box::new(|s| s.kv = Some(f64::INFINITY))),
            ("reg must be a finite number >= 0, got -1", Box::new(|s| s.reg = -1.0)),
            ("tol must be a finite number >= 0, got NaN", Box::new(|s| s.tol = f64::NAN)),
            ("phase_alpha must be a positive finite number, got -0.5", Box::new(|s| s.phase_alpha = -0.5)),
            (
                "min_iter must be at least 1 (EM compares each iteration with the one before), got 0",
                Box::new(|s| s.min_iter = 0),
            ),
            ("max_iter must be at most 10000, got 10001", Box::new(|s| s.max_iter = 10_001)),
            ("smooth must be a window in seconds, above 0 and at most 10, got 0", Box::new(|s| s.smooth = Some(0.0))),
            ("smooth must be a window in seconds, above 0 and at most 10, got -0.1", Box::new(|s| s.smooth = Some(-0.1))),
            ("smooth must be a window in seconds, above 0 and at most 10, got NaN", Box::new(|s| s.smooth = Some(f64::NAN))),
            ("smooth must be a window in seconds, above 0 and at most 10, got 150", Box::new(|s| s.smooth = Some(150.0))),
            (
                "variable stiffness needs 0 < kp_min <= kp_max, both finite, got kp_min = 0, kp_max = 200",
                Box::new(move |s| s.variable_stiffness = range(0.0, 200.0)),
            ),
            (
                "variable stiffness needs 0 < kp_min <= kp_max, both finite, got kp_min = 200, kp_max = 50",
                Box::new(move |s| s.variable_stiffness = range(200.0, 50.0)),
            ),
            (
                "variable stiffness needs 0 < kp_min <= kp_max, both finite, got kp_min = 50, kp_max = inf",
                Box::new(move |s| s.variable_stiffness = range(50.0, f64::INFINITY)),
            ),
            (
                "max_iter (10000) must exceed min_iter (18446744073709551615) + 1 so that EM can stop by its rule",
                Box::new(|s| {
                    s.min_iter = usize::MAX;
                    s.max_iter = 10_000
                }),
            ),
        ];
        for (message, change) in cases {
            let e = with(|s| change(s)).unwrap_err();
            assert_eq!(e.to_string(), message);
        }
    }
}
