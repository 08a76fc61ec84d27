//! The action follower: one action per control tick from the chunks a policy sends.
//!
//! - `action(now)` = chunk[⌊(now − t0)/dt⌋]: steps whose time has passed are skipped (latency
//!   compensation), a tick before t0 gets action 0, a tick past the last step is refused.
//! - `push` refuses a chunk without actions (stale, rejected), one whose observation is older
//!   than the running chunk's, and one older than `max_age` at arrival.
//! - A new chunk is blended into the running one over `overlap` steps: the weight of the new
//!   chunk rises linearly from 0 at the time it was pushed to 1 after `overlap` × dt, so the
//!   command does not jump at the switch.

use std::fmt;

/// One chunk as the follower needs it.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Time of action 0 (ns, the clock `action` is given).
    pub t0_ns: u64,
    /// ns between actions.
    pub dt_ns: u64,
    /// Actions, row-major [horizon × dim].
    pub actions: Vec<f32>,
    /// Action width.
    pub dim: usize,
}

impl Plan {
    fn horizon(&self) -> usize {
        self.actions.len() / self.dim.max(1)
    }

    /// The step index for `now`, None when past the last step.
    fn index(&self, now_ns: u64) -> Option<usize> {
        let k = (now_ns.saturating_sub(self.t0_ns) / self.dt_ns.max(1)) as usize;
        (k < self.horizon()).then_some(k)
    }

    fn row(&self, k: usize) -> &[f32] {
        &self.actions[k * self.dim..(k + 1) * self.dim]
    }
}

/// Why the follower refused a chunk or has no action.
#[derive(Clone, Debug, PartialEq)]
pub enum FollowerError {
    /// No chunk was accepted yet.
    NoChunk,
    /// `now` is past the last step of the running chunk: hold or decelerate.
    Exhausted {
        /// Steps the chunk has.
        horizon: usize,
        /// The step `now` asked for.
        index: usize,
    },
    /// The chunk's observation is older than `max_age` at arrival.
    Stale {
        /// Its age (ms).
        age_ms: f64,
        /// The limit (ms).
        max_age_ms: f64,
    },
    /// The chunk answers an older observation than the running one.
    Older {
        /// t0 of the refused chunk.
        t0_ns: u64,
        /// t0 of the running chunk.
        running_t0_ns: u64,
    },
    /// The chunk has no actions, no dt, or a width unlike the running one.
    Unusable(String),
}

impl fmt::Display for FollowerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FollowerError::NoChunk => write!(f, "no chunk yet"),
            FollowerError::Exhausted { horizon, index } => write!(
                f,
                "the chunk is exhausted (step {index} of {horizon}): hold and wait for a new one"
            ),
            FollowerError::Stale { age_ms, max_age_ms } => write!(
                f,
                "stale chunk refused: its observation is {age_ms:.1} ms old, the limit is {max_age_ms:.1} ms"
            ),
            FollowerError::Older {
                t0_ns,
                running_t0_ns,
            } => write!(
                f,
                "chunk refused: its t0 {t0_ns} is older than the running chunk's {running_t0_ns}"
            ),
            FollowerError::Unusable(why) => write!(f, "chunk refused: {why}"),
        }
    }
}

impl std::error::Error for FollowerError {}

/// Follows chunks in time and cross-fades between them.
#[derive(Clone, Debug)]
pub struct Follower {
    overlap: usize,
    max_age_ns: Option<u64>,
    running: Option<Plan>,
    /// The chunk being faded out and when the fade began.
    fading: Option<(Plan, u64)>,
}

impl Follower {
    /// `overlap`: steps of the cross-fade (0 = switch at once); `max_age_ns`: refuse chunks
    /// whose t0 is older than this at arrival.
    pub fn new(overlap: usize, max_age_ns: Option<u64>) -> Self {
        Follower {
            overlap,
            max_age_ns,
            running: None,
            fading: None,
        }
    }

    /// Offers a new chunk at time `now_ns`.
    pub fn push(&mut self, plan: Plan, now_ns: u64) -> Result<(), FollowerError> {
        if plan.actions.is_empty() || plan.dim == 0 || !plan.actions.len().is_multiple_of(plan.dim)
        {
            return Err(FollowerError::Unusable(
                "it carries no actions (stale or rejected) or a ragged payload".into(),
            ));
        }
        if plan.dt_ns == 0 {
            return Err(FollowerError::Unusable(
                "dt is unknown (set the control rate: safety.control_hz or --hz)".into(),
            ));
        }
        if let Some(max) = self.max_age_ns {
            let age = now_ns.saturating_sub(plan.t0_ns);
            if age > max {
                return Err(FollowerError::Stale {
                    age_ms: age as f64 / 1e6,
                    max_age_ms: max as f64 / 1e6,
                });
            }
        }
        if let Some(run) = &self.running {
            if plan.t0_ns < run.t0_ns {
                return Err(FollowerError::Older {
                    t0_ns: plan.t0_ns,
                    running_t0_ns: run.t0_ns,
                });
            }
            if plan.dim != run.dim {
                return Err(FollowerError::Unusable(format!(
                    "width {} differs from the running chunk's {}",
                    plan.dim, run.dim
                )));
            }
        }
        let previous = self.running.replace(plan);
        self.fading = match (previous, self.overlap) {
            (Some(p), n) if n > 0 && p.index(now_ns).is_some() => Some((p, now_ns)),
            _ => None,
        };
        Ok(())
    }

    /// The action for time `now_ns`.
    pub fn action(&self, now_ns: u64) -> Result<Vec<f32>, FollowerError> {
        let run = self.running.as_ref().ok_or(FollowerError::NoChunk)?;
        let k = run.index(now_ns).ok_or(FollowerError::Exhausted {
            horizon: run.horizon(),
            index: (now_ns.saturating_sub(run.t0_ns) / run.dt_ns.max(1)) as usize,
        })?;
        let new = run.row(k);
        if let Some((old, since)) = &self.fading {
            let span = self.overlap as f64 * run.dt_ns as f64;
            let w = (now_ns.saturating_sub(*since) as f64 / span).min(1.0);
            if let (Some(j), true) = (old.index(now_ns), w < 1.0) {
                let w = w as f32;
                return Ok(old
                    .row(j)
                    .iter()
                    .zip(new)
                    .map(|(a, b)| (1.0 - w) * a + w * b)
                    .collect());
            }
        }
        Ok(new.to_vec())
    }

    /// The running chunk's t0, when there is one.
    pub fn running_t0_ns(&self) -> Option<u64> {
        self.running.as_ref().map(|p| p.t0_ns)
    }
}
