//! Training settings checked once, at the edge, into a type that cannot be invalid (the
//! `Params` -> `ValidParams` pattern of linfa).

use skillspring_proto::{InitKind, InputKind, TrainingSettings};

/// Largest K accepted; beyond it the EM is slow and the model meaningless for a few demos.
pub const MAX_COMPONENTS: usize = 256;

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
    non_negative("kv", kv)?;
    non_negative("reg", settings.reg)?;
    non_negative("init_reg", settings.init_reg)?;
    non_negative("tol", settings.tol)?;
    positive("phase_alpha", settings.phase_alpha)?;
    if settings.max_iter < settings.min_iter + 2 {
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
    /// The settings as given (for the model file).
    pub fn as_settings(&self) -> &TrainingSettings {
        &self.settings
    }
}
