//! Synchronous chunked policy execution (paper Step 2): query with `q0` = the measured state, hold
//! while waiting, check the reply, execute the first C of its H frames, query again.

use super::alarms::Alarms;
use super::events::{AlarmSource, ControlEvent, EventKind};
use super::policy_source::{ChunkReply, ChunkRequest, PolicyChunk, PolicyFault};
use crate::clock::{ns_to_secs, secs_to_ns};
use crate::config::{ChunkConfig, PolicyTimingConfig};
use crate::layout::JointVector;

/// After a fault, wait this long before asking again, so a broken server is not hammered.
const RETRY_AFTER_S: f64 = 0.5;

#[derive(Clone, Debug)]
enum Phase {
    /// A query goes out at the first tick at or after `not_before_ns`.
    NeedQuery {
        not_before_ns: u64,
    },
    Waiting {
        request_id: u64,
        issued_ns: u64,
    },
    Executing {
        chunk: PolicyChunk,
        next_frame: usize,
    },
}

/// What the executor wants this tick.
#[derive(Clone, Debug, Default)]
pub(crate) struct ChunkStep {
    /// The frame to execute, if one is due; otherwise hold.
    pub command: Option<JointVector>,
    pub request: Option<ChunkRequest>,
    /// Request id and index of the executed frame.
    pub frame: Option<(u64, usize)>,
}

/// The chunk executor's state.
#[derive(Clone, Debug)]
pub(crate) struct ChunkExecutor {
    chunk: ChunkConfig,
    timing: PolicyTimingConfig,
    phase: Phase,
    next_request_id: u64,
}

fn validate(chunk: &PolicyChunk, horizon: usize) -> Result<(), PolicyFault> {
    if chunk.frames.len() != horizon {
        return Err(PolicyFault::WrongLength { got: chunk.frames.len(), expected: horizon });
    }
    match chunk.frames.iter().position(|f| !f.is_finite()) {
        Some(frame) => Err(PolicyFault::NonFinite { frame }),
        None => Ok(()),
    }
}

impl ChunkExecutor {
    pub fn new(chunk: ChunkConfig, timing: PolicyTimingConfig) -> Self {
        ChunkExecutor { chunk, timing, phase: Phase::NeedQuery { not_before_ns: 0 }, next_request_id: 1 }
    }

    /// Start afresh: the next tick queries.
    pub fn restart(&mut self, now_ns: u64) {
        self.phase = Phase::NeedQuery { not_before_ns: now_ns };
    }

    fn fault(
        &mut self,
        request_id: u64,
        fault: &PolicyFault,
        retry_at_ns: u64,
        ctx: (&mut Alarms, &mut Vec<ControlEvent>, u64),
    ) {
        let (alarms, events, now_ns) = ctx;
        let message = fault.to_string();
        events.push(ControlEvent {
            time_ns: now_ns,
            kind: EventKind::PolicyFault { request_id, message: message.clone() },
        });
        alarms.raise(AlarmSource::Policy, &message, now_ns, events);
        self.phase = Phase::NeedQuery { not_before_ns: retry_at_ns };
    }

    /// One tick in policy mode. `q0` is the fresh measured state, if any.
    pub fn step(
        &mut self,
        reply: Option<&ChunkReply>,
        q0: Option<&JointVector>,
        now_ns: u64,
        alarms: &mut Alarms,
        events: &mut Vec<ControlEvent>,
    ) -> ChunkStep {
        let retry_ns = now_ns + secs_to_ns(RETRY_AFTER_S);
        if let Some(reply) = reply {
            match (&self.phase, reply) {
                (Phase::Waiting { request_id, issued_ns }, ChunkReply::Chunk(chunk))
                    if chunk.request_id == *request_id =>
                {
                    let latency_ms = ns_to_secs(now_ns.saturating_sub(*issued_ns)) * 1e3;
                    match validate(chunk, self.chunk.horizon) {
                        Ok(()) => {
                            alarms.clear(AlarmSource::Policy, now_ns, events);
                            let kind = EventKind::PolicyChunkStarted { request_id: chunk.request_id, latency_ms };
                            events.push(ControlEvent { time_ns: now_ns, kind });
                            self.phase = Phase::Executing { chunk: chunk.clone(), next_frame: 0 };
                        }
                        Err(fault) => self.fault(chunk.request_id, &fault, retry_ns, (alarms, events, now_ns)),
                    }
                }
                (Phase::Waiting { request_id, .. }, ChunkReply::Fault { request_id: rid, fault })
                    if rid == request_id =>
                {
                    self.fault(*rid, fault, retry_ns, (alarms, events, now_ns));
                }
                (_, other) => {
                    let kind = EventKind::PolicyFault {
                        request_id: other.request_id(),
                        message: "late or unexpected reply; discarded".into(),
                    };
                    events.push(ControlEvent { time_ns: now_ns, kind });
                }
            }
        }
        if let Phase::Waiting { request_id, issued_ns } = self.phase {
            let timeout_ns = secs_to_ns(self.timing.chunk_timeout_s);
            if now_ns.saturating_sub(issued_ns) > timeout_ns {
                let fault = PolicyFault::Timeout { timeout_ms: timeout_ns / 1_000_000 };
                self.fault(request_id, &fault, now_ns, (alarms, events, now_ns));
            }
        }
        if let (Phase::NeedQuery { not_before_ns }, Some(q0)) = (&self.phase, q0)
            && now_ns >= *not_before_ns
        {
            let id = self.next_request_id;
            self.next_request_id += 1;
            self.phase = Phase::Waiting { request_id: id, issued_ns: now_ns };
            events.push(ControlEvent { time_ns: now_ns, kind: EventKind::PolicyRequested { request_id: id } });
            let request = ChunkRequest { id, q0: *q0, issued_ns: now_ns, images: Vec::new(), prompt: String::new() };
            return ChunkStep { request: Some(request), ..Default::default() };
        }
        if let Phase::Executing { chunk, next_frame } = &mut self.phase {
            let i = *next_frame;
            let step = ChunkStep { command: Some(chunk.frames[i]), request: None, frame: Some((chunk.request_id, i)) };
            *next_frame += 1;
            if *next_frame >= self.chunk.executed {
                self.phase = Phase::NeedQuery { not_before_ns: now_ns };
            }
            return step;
        }
        ChunkStep::default()
    }
}
