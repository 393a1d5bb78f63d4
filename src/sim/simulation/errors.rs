//! Why a scene cannot be built, or a run cannot go on.

/// Why a scene cannot be simulated as written, found while building its initial state.
#[derive(Debug, Clone, PartialEq)]
pub struct BuildError(pub String);

impl std::fmt::Display for BuildError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Why a run stopped part-way: the state it reached cannot be advanced honestly. The state
/// before the failing step is what was last written.
#[derive(Debug, Clone, PartialEq)]
pub enum StepError {
    /// The time step the rules give is zero or not finite.
    TimeStep {
        /// The step that would have been taken (from 1).
        step: u64,
        /// Simulated time (s).
        time: f64,
        /// The time step (s).
        dt: f64,
        /// What made it so.
        cause: String,
    },
    /// The frame would take more steps than `time.max_steps_per_frame`.
    TooManySteps {
        /// The frame (from 1).
        frame: u32,
        /// The time step the rules give (s).
        dt: f64,
        /// Steps the frame would need.
        needed: f64,
        /// The limit.
        limit: u32,
        /// Which rule set the step (`time.max_dt` or the CFL number at the speed reached).
        cause: String,
    },
    /// A step produced non-finite values.
    NonFinite {
        /// The step (from 1).
        step: u64,
        /// Simulated time at its start (s).
        time: f64,
        /// What went non-finite.
        what: String,
        /// The first stage that left them, where a stage's check found them.
        stage: Option<&'static str>,
    },
}

impl std::error::Error for BuildError {}

impl std::error::Error for StepError {}

impl std::fmt::Display for StepError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StepError::TimeStep { step, time, dt, cause } => write!(
                f,
                "step {step} at t = {time} s: the time step is {dt} s ({cause}); the run stops here"
            ),
            StepError::TooManySteps { frame, dt, needed, limit, cause } => write!(
                f,
                "frame {frame}: the time step {dt:.3e} s ({cause}) would need {} steps for one frame, more than `time.max_steps_per_frame` = {limit}; lower `domain.resolution`, raise `time.max_dt` or `solver.cfl`, or raise the limit",
                needed.ceil()
            ),
            StepError::NonFinite {
                step,
                time,
                what,
                stage,
            } => write!(
                f,
                "step {step} (from t = {time} s) made {what} non-finite{}; the run stops here, and the last frame and checkpoint written are from before it",
                stage.map_or(String::new(), |s| format!(" (first in the {s} stage)"))
            ),
        }
    }
}
