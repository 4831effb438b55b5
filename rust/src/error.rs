//! The one error type of the core. Every fallible public function returns
//! [`Result`]; the Python layer maps each variant to one exception class under
//! `shsph.ShsphError` (see `python/shsph/errors.py`).

/// Everything that can go wrong in the numerics, with the data a user needs to
/// find the cause: the field, the particle, the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CoreError {
    /// Bad input: a shape, a non-finite or out-of-range value, an unknown name.
    /// `field` names the argument (with an index where one applies).
    #[error("{field}: {message}")]
    Input { field: String, message: String },

    /// A particle's MSPH moment matrix is singular, has too few neighbours, or
    /// its (dimensionless, 1-norm) condition number exceeds the threshold.
    #[error(
        "particle {particle}: the order-{order} moment matrix is ill-conditioned \
         ({neighbours} neighbours including itself, condition number {condition_number:.3e}, \
         threshold {threshold:.3e}); {hint}"
    )]
    IllConditioned {
        particle: usize,
        neighbours: usize,
        condition_number: f64,
        threshold: f64,
        order: usize,
        hint: String,
    },

    /// An operator has a growing mode: forward Euler and Crank-Nicolson would
    /// blow up at any step.
    #[error(
        "the conduction operator has a growing mode (h/dx = {h_over_dx:.3}): rightmost eigenvalue \
         {growth_rate:.3e} 1/s > 0, largest on particles {particles:?}; use laplacian=\"default\""
    )]
    UnstableOperator {
        h_over_dx: f64,
        growth_rate: f64,
        particles: Vec<usize>,
    },

    /// A non-finite value (or a non-physical one: a temperature <= 0 K)
    /// appeared during a run.
    #[error(
        "{kind} {field} at step {step} (t = {time:e} s), particle {particle}: {value}",
        kind = if .value.is_finite() { "non-physical" } else { "non-finite" }
    )]
    Numerical {
        step: u64,
        time: f64,
        particle: usize,
        field: String,
        value: f64,
    },
}

impl CoreError {
    /// Shorthand for an [`CoreError::Input`] error.
    pub fn input(field: impl Into<String>, message: impl Into<String>) -> Self {
        CoreError::Input {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// The core's result type.
pub type Result<T> = std::result::Result<T, CoreError>;
