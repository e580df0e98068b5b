//! Chunked policy execution (paper Step 2), in one of three modes
//! ([`ChunkExecution`]):
//!
//! - `sync`, the paper's: query with `q0` = the measured state, hold while waiting, check the
//!   reply, execute the first C of its H frames, query again.
//! - `async`: the next query goes out while the current chunk still runs, when the frames left of
//!   its C cover a high percentile of the recent turnarounds plus one frame. A chunk continues
//!   from the state measured at its query, so if `k` frames of the running chunk were executed
//!   since then (the query's tick included), it starts at its frame `k`: the frames it would have
//!   run meanwhile are dropped. The current chunk keeps running (into its last H - C frames) until
//!   the next one arrives, and the robot holds only if it runs out. At the splice the new chunk is
//!   offset to continue the running command, and the offset fades out over
//!   `policy.splice_fade_frames`: the first spliced step is the new chunk's own step, never a jump
//!   for the safety stage to hide.
//! - `rtc`: as `async`, and the query also carries the frames of the running chunk that will run
//!   before the answer can arrive ([`RtcPrefix`]), for a server that continues them.

use super::alarms::Alarms;
use super::events::{AlarmSource, ControlEvent, EventKind};
use super::policy_source::{ChunkReply, ChunkRequest, PolicyChunk, PolicyFault, RtcPrefix};
use crate::clock::{ns_to_secs, secs_to_ns};
use crate::config::{ChunkConfig, ChunkExecution, PolicyTimingConfig};
use crate::layout::JointVector;
use std::collections::VecDeque;

/// After a fault, wait this long before asking again, so a broken server is not hammered.
const RETRY_AFTER_S: f64 = 0.5;

/// A query on its way.
#[derive(Clone, Debug)]
struct Outstanding {
    request_id: u64,
    issued_ns: u64,
    /// Chunk frames executed since it went out.
    frames_run: u32,
}

/// The chunk being executed.
#[derive(Clone, Debug)]
struct Running {
    chunk: PolicyChunk,
    next_frame: usize,
    /// The splice offset (running command minus the new chunk) and how many frames it has faded.
    fade: Option<(JointVector, usize)>,
}

/// What happened to the policy's timing at this tick, for the latency record.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PolicyLatency {
    /// A reply arrived: its request-to-reply turnaround (ms).
    pub turnaround_ms: Option<f64>,
    /// A reply arrived: chunk frames executed while it was awaited.
    pub frames_while_waiting: Option<u32>,
    /// A chunk was spliced in: how many of its first frames were already past.
    pub dropped_frames: Option<u32>,
    /// A reply arrived: the server's reported `infer_ms` and `prev_total_ms`.
    pub server_infer_ms: Option<f64>,
    pub server_prev_total_ms: Option<f64>,
    /// In policy mode, no chunk frame was executed this tick.
    pub hold: bool,
    /// The executor's current delay estimate, in frames (async and rtc).
    pub estimated_delay_frames: Option<u32>,
}

/// What the executor wants this tick.
#[derive(Clone, Debug, Default)]
pub(crate) struct ChunkStep {
    /// The frame to execute, if one is due; otherwise hold.
    pub command: Option<JointVector>,
    pub request: Option<ChunkRequest>,
    /// Request id and index of the executed frame.
    pub frame: Option<(u64, usize)>,
    pub timing: PolicyLatency,
}

/// The chunk executor's state.
#[derive(Clone, Debug)]
pub(crate) struct ChunkExecutor {
    chunk: ChunkConfig,
    timing: PolicyTimingConfig,
    period_ns: u64,
    running: Option<Running>,
    waiting: Option<Outstanding>,
    /// No query before this time (after a fault, or at a restart).
    not_before_ns: u64,
    /// Recent turnarounds (ns), newest last.
    turnarounds: VecDeque<u64>,
    /// The first turnaround (a server warming up) has been dropped from the window.
    warm: bool,
    next_request_id: u64,
}

/// The share of a splice offset still applied `faded` frames after the splice, fading to nothing
/// over `frames`.
fn fade_weight(faded: usize, frames: usize) -> f64 {
    (1.0 - faded as f64 / frames.max(1) as f64).max(0.0)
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
    pub fn new(chunk: ChunkConfig, timing: PolicyTimingConfig, period_ns: u64) -> Self {
        ChunkExecutor {
            chunk,
            timing,
            period_ns: period_ns.max(1),
            running: None,
            waiting: None,
            not_before_ns: 0,
            turnarounds: VecDeque::new(),
            warm: false,
            next_request_id: 1,
        }
    }

    fn mode(&self) -> ChunkExecution {
        self.timing.execution
    }

    /// Start afresh: nothing runs, the next tick queries.
    pub fn restart(&mut self, now_ns: u64) {
        self.running = None;
        self.waiting = None;
        self.not_before_ns = now_ns;
    }

    /// The delay to plan for, in ticks from query to the tick the reply is used: the configured
    /// percentile of the recent turnarounds, rounded up. One tick before anything is measured.
    pub(crate) fn estimated_delay_ticks(&self) -> u32 {
        let mut sorted: Vec<u64> = self.turnarounds.iter().copied().collect();
        sorted.sort_unstable();
        let Some(last) = sorted.len().checked_sub(1) else { return 1 };
        let rank = ((last as f64) * self.timing.turnaround_percentile).ceil() as usize;
        let ns = sorted[rank.min(last)];
        (ns.div_ceil(self.period_ns)).max(1) as u32
    }

    fn note_turnaround(&mut self, ns: u64) {
        // The first answer of a session is often a server warming up; once a second one exists,
        // the first no longer speaks for the delay.
        if !self.warm && self.turnarounds.len() == 1 {
            self.turnarounds.pop_front();
            self.warm = true;
        }
        self.turnarounds.push_back(ns);
        while self.turnarounds.len() > self.timing.turnaround_window {
            self.turnarounds.pop_front();
        }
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
        self.waiting = None;
        self.not_before_ns = retry_at_ns;
        if self.mode() == ChunkExecution::Sync {
            self.running = None;
        }
    }

    /// Take a reply; returns the timing it brought.
    fn take_reply(
        &mut self,
        reply: &ChunkReply,
        held: &JointVector,
        now_ns: u64,
        alarms: &mut Alarms,
        events: &mut Vec<ControlEvent>,
    ) -> PolicyLatency {
        let mut timing = PolicyLatency::default();
        let retry_ns = now_ns + secs_to_ns(RETRY_AFTER_S);
        let Some(w) = self.waiting.clone().filter(|w| w.request_id == reply.request_id()) else {
            let kind = EventKind::PolicyFault {
                request_id: reply.request_id(),
                message: "late or unexpected reply; discarded".into(),
            };
            events.push(ControlEvent { time_ns: now_ns, kind });
            return timing;
        };
        let turnaround_ns = now_ns.saturating_sub(w.issued_ns);
        timing.turnaround_ms = Some(ns_to_secs(turnaround_ns) * 1e3);
        timing.frames_while_waiting = Some(w.frames_run);
        let chunk = match reply {
            ChunkReply::Fault { fault, .. } => {
                self.fault(w.request_id, fault, retry_ns, (alarms, events, now_ns));
                return timing;
            }
            ChunkReply::Chunk(chunk) => chunk,
        };
        timing.server_infer_ms = chunk.server_infer_ms;
        timing.server_prev_total_ms = chunk.server_prev_total_ms;
        if let Err(fault) = validate(chunk, self.chunk.horizon) {
            self.fault(w.request_id, &fault, retry_ns, (alarms, events, now_ns));
            return timing;
        }
        self.waiting = None;
        self.note_turnaround(turnaround_ns);
        // The chunk continues from `q0`, measured at the query: the frames the robot ran since then
        // are past. (Sync runs none while it waits, so it starts at frame 0.)
        let start = w.frames_run as usize;
        if start >= self.chunk.horizon {
            let fault = PolicyFault::Stale { late_frames: start, horizon: self.chunk.horizon };
            self.fault(w.request_id, &fault, now_ns, (alarms, events, now_ns));
            return timing;
        }
        alarms.clear(AlarmSource::Policy, now_ns, events);
        let latency_ms = ns_to_secs(turnaround_ns) * 1e3;
        let kind = EventKind::PolicyChunkStarted { request_id: chunk.request_id, latency_ms };
        events.push(ControlEvent { time_ns: now_ns, kind });
        // Where the new chunk has the command one tick ago, against where it is. A chunk that
        // nothing ran before (start 0) starts as it is, as in sync.
        let fade = match self.mode() {
            ChunkExecution::Sync => None,
            _ if self.timing.splice_fade_frames == 0 || start == 0 => None,
            _ => Some((held.minus(&chunk.frames[start - 1]), 0)),
        };
        if self.mode() != ChunkExecution::Sync {
            timing.dropped_frames = Some(start as u32);
        }
        self.running = Some(Running { chunk: chunk.clone(), next_frame: start, fade });
        timing
    }

    /// The frames of the running chunk that will execute from this tick (the query's) until its
    /// answer can be used, padded with the last frame if the chunk runs out first (the robot holds
    /// it).
    fn rtc_prefix(&self, delay_ticks: u32) -> Option<RtcPrefix> {
        let running = self.running.as_ref()?;
        let frames = &running.chunk.frames;
        let last = *frames.last()?;
        let from = running.next_frame;
        let n = delay_ticks as usize;
        let mut prefix: Vec<JointVector> = (from..from + n).map(|i| frames.get(i).copied().unwrap_or(last)).collect();
        if let Some((offset, faded)) = running.fade {
            for (k, q) in prefix.iter_mut().enumerate() {
                *q = q.plus_scaled(&offset, fade_weight(faded + k, self.timing.splice_fade_frames));
            }
        }
        Some(RtcPrefix { delay_frames: n, commands: prefix })
    }

    fn wants_query(&self, now_ns: u64) -> bool {
        if self.waiting.is_some() || now_ns < self.not_before_ns {
            return false;
        }
        match (self.mode(), &self.running) {
            (_, None) => true,
            (ChunkExecution::Sync, Some(_)) => false,
            (_, Some(r)) => {
                let left = self.chunk.executed.saturating_sub(r.next_frame);
                left <= self.estimated_delay_ticks() as usize + 1
            }
        }
    }

    /// One tick in policy mode. `q0` is the fresh measured state, if any; `held` the command
    /// executed last.
    pub fn step(
        &mut self,
        reply: Option<&ChunkReply>,
        q0: Option<&JointVector>,
        held: &JointVector,
        now_ns: u64,
        alarms: &mut Alarms,
        events: &mut Vec<ControlEvent>,
    ) -> ChunkStep {
        let mut step = ChunkStep::default();
        if let Some(reply) = reply {
            step.timing = self.take_reply(reply, held, now_ns, alarms, events);
        }
        if let Some(w) = &self.waiting {
            let timeout_ns = secs_to_ns(self.timing.chunk_timeout_s);
            if now_ns.saturating_sub(w.issued_ns) > timeout_ns {
                let fault = PolicyFault::Timeout { timeout_ms: timeout_ns / 1_000_000 };
                self.fault(w.request_id, &fault, now_ns, (alarms, events, now_ns));
            }
        }
        if self.mode() != ChunkExecution::Sync {
            step.timing.estimated_delay_frames = Some(self.estimated_delay_ticks());
        }
        if let Some(q0) = q0
            && self.wants_query(now_ns)
        {
            let id = self.next_request_id;
            self.next_request_id += 1;
            events.push(ControlEvent { time_ns: now_ns, kind: EventKind::PolicyRequested { request_id: id } });
            let rtc = match self.mode() {
                ChunkExecution::Rtc => self.rtc_prefix(self.estimated_delay_ticks()),
                _ => None,
            };
            self.waiting = Some(Outstanding { request_id: id, issued_ns: now_ns, frames_run: 0 });
            step.request =
                Some(ChunkRequest { id, q0: *q0, issued_ns: now_ns, images: Vec::new(), prompt: String::new(), rtc });
            if self.mode() == ChunkExecution::Sync {
                // The paper's query tick holds.
                step.timing.hold = true;
                return step;
            }
        }
        let fade = self.timing.splice_fade_frames;
        match &mut self.running {
            Some(run) if run.next_frame < run.chunk.frames.len() => {
                let i = run.next_frame;
                let mut command = run.chunk.frames[i];
                if let Some((offset, faded)) = &mut run.fade {
                    command = command.plus_scaled(offset, fade_weight(*faded, fade));
                    *faded += 1;
                }
                step.command = Some(command);
                step.frame = Some((run.chunk.request_id, i));
                run.next_frame += 1;
                if let Some(w) = &mut self.waiting {
                    w.frames_run += 1;
                }
                let end = match self.timing.execution {
                    ChunkExecution::Sync => self.chunk.executed,
                    _ => run.chunk.frames.len(),
                };
                if run.next_frame >= end {
                    self.running = None;
                    if self.timing.execution == ChunkExecution::Sync {
                        self.not_before_ns = now_ns;
                    }
                }
            }
            _ => step.timing.hold = true,
        }
        step
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    const PERIOD_NS: u64 = 33_333_333;

    fn executor(execution: ChunkExecution) -> ChunkExecutor {
        let timing = PolicyTimingConfig { execution, ..Default::default() };
        ChunkExecutor::new(ChunkConfig::default(), timing, PERIOD_NS)
    }

    /// A chunk whose frame i is `base + (i + 1) * step` on every joint: a steady motion.
    fn ramp(request_id: u64, base: f64, step: f64) -> ChunkReply {
        let frames = (0..32).map(|i| JointVector([base + (i + 1) as f64 * step; 54])).collect();
        ChunkReply::Chunk(PolicyChunk { request_id, frames, ..Default::default() })
    }

    struct Rig {
        ex: ChunkExecutor,
        alarms: Alarms,
        tick: u64,
        held: JointVector,
        steps: Vec<ChunkStep>,
    }

    impl Rig {
        fn new(execution: ChunkExecution) -> Rig {
            Rig {
                ex: executor(execution),
                alarms: Alarms::default(),
                tick: 0,
                held: JointVector::zeros(),
                steps: Vec::new(),
            }
        }

        fn now(&self) -> u64 {
            self.tick * PERIOD_NS
        }

        fn step(&mut self, reply: Option<ChunkReply>) -> ChunkStep {
            let mut events = Vec::new();
            let q0 = self.held;
            let now = self.now();
            let step = self.ex.step(reply.as_ref(), Some(&q0), &self.held, now, &mut self.alarms, &mut events);
            if let Some(c) = step.command {
                self.held = c;
            }
            self.tick += 1;
            self.steps.push(step.clone());
            step
        }

        /// Ticks until the executor asks; returns the request.
        fn until_request(&mut self) -> ChunkRequest {
            for _ in 0..200 {
                if let Some(r) = self.step(None).request {
                    return r;
                }
            }
            panic!("no request");
        }
    }

    #[test]
    fn sync_holds_while_waiting_and_runs_c_frames_from_the_first() {
        let mut rig = Rig::new(ChunkExecution::Sync);
        let r = rig.until_request();
        assert!(rig.steps.last().unwrap().timing.hold);
        for _ in 0..5 {
            assert!(rig.step(None).command.is_none());
        }
        let s = rig.step(Some(ramp(r.id, 0.0, 0.01)));
        assert_eq!(s.frame, Some((r.id, 0)), "sync starts at frame 0 whatever the delay");
        for _ in 1..25 {
            assert!(rig.step(None).command.is_some());
        }
        let next = rig.step(None);
        assert!(next.request.is_some() && next.command.is_none(), "after C frames sync holds and asks");
    }

    #[test]
    fn a_reply_k_frames_late_drops_exactly_k_frames() {
        // The second query goes out 2 frames before C; the H - C = 7 tail covers up to 9 frames.
        for k in [1u64, 3, 9] {
            let mut rig = Rig::new(ChunkExecution::Async);
            let first = rig.until_request();
            rig.step(Some(ramp(first.id, 0.0, 0.01)));
            let r = rig.until_request();
            // The query's tick ran a frame of the first chunk; k - 1 more run before the reply.
            for _ in 1..k {
                assert!(rig.step(None).command.is_some());
            }
            let s = rig.step(Some(ramp(r.id, r.q0[0], 0.01)));
            assert_eq!(s.frame, Some((r.id, k as usize)), "k = {k}");
            assert_eq!(s.timing.dropped_frames, Some(k as u32));
            assert_eq!(s.timing.frames_while_waiting, Some(k as u32));
        }
    }

    #[test]
    fn a_first_chunk_after_a_hold_starts_at_its_first_frame() {
        let mut rig = Rig::new(ChunkExecution::Async);
        let r = rig.until_request();
        for _ in 0..9 {
            assert!(rig.step(None).timing.hold);
        }
        let s = rig.step(Some(ramp(r.id, 0.0, 0.01)));
        assert_eq!(s.frame, Some((r.id, 0)), "nothing ran while waiting, so nothing is past");
    }

    #[test]
    fn async_asks_ahead_and_never_holds_once_running() {
        let mut rig = Rig::new(ChunkExecution::Async);
        let mut pending: VecDeque<(u64, ChunkRequest)> = VecDeque::new();
        let delay_ticks = 10;
        let mut holds_after_first = 0;
        let mut started = false;
        let mut steps = Vec::new();
        for _ in 0..400 {
            let reply = match pending.front() {
                Some((due, _)) if *due <= rig.tick => {
                    let (_, r) = pending.pop_front().unwrap();
                    // A steady motion of 0.01 rad per frame from the request's state.
                    Some(ramp(r.id, r.q0[0], 0.01))
                }
                _ => None,
            };
            let s = rig.step(reply);
            if let Some(r) = s.request {
                pending.push_back((rig.tick - 1 + delay_ticks, r));
            }
            started |= s.command.is_some();
            if started && s.timing.hold {
                holds_after_first += 1;
            }
            if let (Some(c), Some(prev)) = (s.command, steps.last().copied()) {
                let d: f64 = c[0] - prev;
                assert!((d - 0.01).abs() < 1e-9, "every executed step is the chunk's own step, got {d}");
            }
            if let Some(c) = s.command {
                steps.push(c[0]);
            }
        }
        assert_eq!(holds_after_first, 0);
        assert_eq!(rig.ex.estimated_delay_ticks(), 10);
    }

    #[test]
    fn a_reply_after_the_chunk_ran_out_holds_then_resumes_without_a_jump() {
        let mut rig = Rig::new(ChunkExecution::Async);
        let first = rig.until_request();
        rig.step(Some(ramp(first.id, 0.0, 0.01)));
        let second = rig.until_request();
        // The server goes quiet until the first chunk has run out.
        let mut held_ticks = 0;
        for _ in 0..40 {
            if rig.step(None).command.is_none() {
                held_ticks += 1;
            }
        }
        assert!(held_ticks > 0, "the robot holds once the chunk has run out");
        let before = rig.held;
        let s = rig.step(Some(ramp(second.id, second.q0[0], 0.01)));
        let jump = (s.command.unwrap()[0] - before[0]).abs();
        assert!(jump <= 0.01 + 1e-9, "resumed with a step of {jump}");
        for _ in 0..20 {
            let prev = rig.held;
            let c = rig.step(None).command.unwrap();
            assert!((c[0] - prev[0]).abs() <= 0.01 + 1e-9);
        }
    }

    #[test]
    fn a_wrong_delay_estimate_is_corrected_and_splices_stay_aligned() {
        let mut rig = Rig::new(ChunkExecution::Async);
        // Warm-up: one slow answer (20 ticks), then a server that answers in 4 ticks.
        let mut pending: VecDeque<(u64, u64, ChunkRequest)> = VecDeque::new();
        let mut sent = 0;
        for _ in 0..500 {
            let due = pending.front().is_some_and(|(due, _, _)| *due <= rig.tick);
            let (reply, delay) = match due {
                true => pending.pop_front().map(|(_, d, r)| (Some(ramp(r.id, r.q0[0], 0.01)), d)).unwrap(),
                false => (None, 0),
            };
            let s = rig.step(reply);
            if delay > 0 && sent > 1 {
                assert_eq!(s.timing.dropped_frames, Some(delay as u32), "the splice follows the real delay");
            }
            if let Some(r) = s.request {
                let delay = if sent == 0 { 20 } else { 4 };
                pending.push_back((rig.tick - 1 + delay, delay, r));
                sent += 1;
            }
        }
        assert!(sent > 20);
        // The warm-up answer no longer counts: the estimate is the server's real 4 ticks.
        assert_eq!(rig.ex.estimated_delay_ticks(), 4);
    }

    #[test]
    fn an_estimate_too_short_runs_into_the_chunk_tail_instead_of_holding() {
        let mut rig = Rig::new(ChunkExecution::Async);
        let first = rig.until_request();
        rig.step(Some(ramp(first.id, 0.0, 0.01)));
        // The estimate says one tick (asked 2 frames before C); the answer takes 8.
        let second = rig.until_request();
        let mut holds = 0;
        for _ in 0..7 {
            holds += usize::from(rig.step(None).command.is_none());
        }
        let s = rig.step(Some(ramp(second.id, second.q0[0], 0.01)));
        assert_eq!(holds, 0, "the H - C tail covers a late answer");
        assert_eq!(s.timing.dropped_frames, Some(8));
    }

    #[test]
    fn rtc_sends_the_frames_that_will_run_before_the_answer() {
        let mut rig = Rig::new(ChunkExecution::Rtc);
        let first = rig.until_request();
        assert!(first.rtc.is_none(), "nothing runs yet");
        rig.step(Some(ramp(first.id, 0.0, 0.01)));
        let second = rig.until_request();
        let prefix = second.rtc.expect("a prefix");
        let executed_now = rig.held;
        assert_eq!(prefix.delay_frames, prefix.commands.len());
        let q = prefix.commands.first().expect("one frame at least");
        assert!((q[0] - executed_now[0]).abs() < 1e-9, "the prefix starts with the query tick's own frame");
    }
}
