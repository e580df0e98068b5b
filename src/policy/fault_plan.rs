//! Faults the simulated policy server can inject, for testing the client's fault handling.

use std::collections::VecDeque;
use std::sync::Mutex;
use std::time::Duration;

/// One misbehaviour, applied to one request.
#[derive(Clone, Debug, PartialEq)]
pub enum InjectedFault {
    /// Sleep this long before answering (normally) — longer than the client's timeout, a hang.
    Hang(Duration),
    /// Answer with bytes that are not msgpack.
    Garbage,
    /// Answer with NaN in the actions (row 1).
    NanActions,
    /// Answer with actions of this many columns.
    WrongActionDim(usize),
    /// Drop the connection without answering (a crash mid-episode).
    CloseConnection,
    /// Send this message as an error traceback text frame, then close with 1011.
    TextError(String),
}

/// Which requests get which fault. Requests are counted from 1 over the server's lifetime, across
/// connections.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaultPlan {
    scheduled: Vec<(u64, InjectedFault)>,
}

impl FaultPlan {
    /// No faults.
    pub fn none() -> FaultPlan {
        FaultPlan::default()
    }

    /// Also inject `fault` into request number `request` (1-based).
    pub fn at(mut self, request: u64, fault: InjectedFault) -> FaultPlan {
        self.scheduled.push((request, fault));
        self
    }
}

/// The plan plus faults queued at run time, shared by the server's connections.
#[derive(Debug, Default)]
pub(crate) struct FaultState {
    plan: FaultPlan,
    queued: Mutex<VecDeque<InjectedFault>>,
    requests: Mutex<u64>,
}

impl FaultState {
    pub(crate) fn new(plan: FaultPlan) -> FaultState {
        FaultState { plan, ..FaultState::default() }
    }

    /// Queue a fault for the next request that has none scheduled.
    pub(crate) fn inject_next(&self, fault: InjectedFault) {
        self.queued.lock().unwrap_or_else(|p| p.into_inner()).push_back(fault);
    }

    /// Count a request and return the fault it should suffer, if any.
    pub(crate) fn next_request(&self) -> Option<InjectedFault> {
        let n = {
            let mut count = self.requests.lock().unwrap_or_else(|p| p.into_inner());
            *count += 1;
            *count
        };
        if let Some((_, fault)) = self.plan.scheduled.iter().find(|(at, _)| *at == n) {
            return Some(fault.clone());
        }
        self.queued.lock().unwrap_or_else(|p| p.into_inner()).pop_front()
    }

    /// Requests received so far.
    pub(crate) fn requests(&self) -> u64 {
        *self.requests.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn scheduled_faults_hit_their_request_and_queued_ones_the_next_free() {
        let state = FaultState::new(FaultPlan::none().at(2, InjectedFault::Garbage));
        state.inject_next(InjectedFault::NanActions);
        assert_eq!(state.next_request(), Some(InjectedFault::NanActions));
        assert_eq!(state.next_request(), Some(InjectedFault::Garbage));
        assert_eq!(state.next_request(), None);
        assert_eq!(state.requests(), 3);
    }
}
