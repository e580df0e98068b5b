//! Judges a physics scenario's marker task while it runs: every tick, the marker's pose and
//! contacts go from the physics world to a [`MarkerJudge`], whose verdict joins the run summary.

use super::observer::{TickObserver, TickReport};
use crate::physics::{MarkerJudge, MarkerOutcome, MarkerTask};
use crate::sim::robot::SharedRobot;
use std::sync::{Arc, Mutex};

pub(crate) struct MarkerWatch {
    robot: SharedRobot,
    judge: Arc<Mutex<MarkerJudge>>,
}

impl MarkerWatch {
    /// A watch on `robot`'s physics world and the judge's verdict, to read after the run.
    pub(crate) fn new(robot: SharedRobot, task: MarkerTask) -> (MarkerWatch, Arc<Mutex<MarkerJudge>>) {
        let judge = Arc::new(Mutex::new(MarkerJudge::new(task)));
        (MarkerWatch { robot, judge: judge.clone() }, judge)
    }
}

impl TickObserver for MarkerWatch {
    fn observe(&mut self, _report: &TickReport) {
        let Some(observation) = self.robot.with(|r| r.physics().map(|w| w.marker_observation())) else { return };
        self.judge.lock().unwrap_or_else(|p| p.into_inner()).observe(&observation);
    }
}

/// The verdict so far.
pub(crate) fn verdict(judge: &Arc<Mutex<MarkerJudge>>) -> MarkerOutcome {
    judge.lock().unwrap_or_else(|p| p.into_inner()).outcome().clone()
}
