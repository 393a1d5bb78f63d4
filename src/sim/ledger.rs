//! The liquid's volume book: every change of a step by its cause, so that what leaves a shot
//! stays gone and the volume controller corrects only what no cause explains (the methods' own
//! numerical drift). `end − start` is the sum of the entries by construction; `drift` is the
//! remainder, and how small it stays on each path liquid can take out of a shot is what
//! `tests/ledger.rs` measures.

use serde::Serialize;

/// One step's volume changes (m³).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Ledger {
    /// The liquid volume when the step began.
    pub start: f64,
    /// What sources added.
    pub sources: f64,
    /// What drains took (negative).
    pub drains: f64,
    /// What left through the box's open faces (negative).
    pub boundaries: f64,
    /// What moving obstacles destroyed (negative).
    pub obstacles: f64,
    /// The volume controller's correction.
    pub controller: f64,
    /// What no cause accounts for: the methods' own gain or loss.
    pub drift: f64,
    /// The liquid volume when the step ended.
    pub end: f64,
    /// Everything sources, drains and open faces moved since the run began: the volume
    /// controller aims at the initial volume plus this.
    pub net: f64,
}

impl Ledger {
    /// What physical causes moved in the step (the controller's target moves by this).
    pub fn physical(&self) -> f64 {
        self.sources + self.drains + self.boundaries + self.obstacles
    }

    /// Closes the book at `end`: the drift is what the causes leave unexplained.
    pub fn close(&mut self, end: f64) {
        self.end = end;
        self.drift = end - self.start - self.physical() - self.controller;
    }
}
