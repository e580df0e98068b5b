//! A policy server's delay, simulated in virtual time: every reply of the wrapped source is held
//! back for a seeded `latency +- jitter` after its request, as a remote pi0.5 would answer. It can
//! also behave as openpi's own server does with an extension key it does not know: it drops the
//! real-time chunking prefix before the source sees the request.

use super::noise;
use crate::clock::secs_to_ns;
use crate::control::{ChunkReply, ChunkRequest, PolicySource};
use std::collections::VecDeque;

/// A source behind a simulated server delay.
pub(crate) struct DelayedSource<P: PolicySource> {
    inner: P,
    latency_s: f64,
    jitter_s: f64,
    seed: u64,
    knows_rtc: bool,
    pending: VecDeque<(u64, ChunkReply)>,
}

impl<P: PolicySource> DelayedSource<P> {
    pub fn new(inner: P, latency_s: f64, jitter_s: f64, seed: u64) -> Self {
        DelayedSource { inner, latency_s, jitter_s, seed, knows_rtc: true, pending: VecDeque::new() }
    }

    /// Answer as a server that ignores the real-time chunking keys.
    pub fn ignoring_rtc(mut self) -> Self {
        self.knows_rtc = false;
        self
    }

    /// The delay of the reply to request `id` (s): uniform in `latency +- jitter`.
    pub(crate) fn delay_s(&self, id: u64) -> f64 {
        let u = noise::uniform(self.seed, 0xDE1A, id);
        (self.latency_s + self.jitter_s * (2.0 * u - 1.0)).max(0.0)
    }
}

impl<P: PolicySource> PolicySource for DelayedSource<P> {
    fn request(&mut self, mut request: ChunkRequest) {
        if !self.knows_rtc {
            request.rtc = None;
        }
        let (id, issued_ns) = (request.id, request.issued_ns);
        self.inner.request(request);
        let delay_s = self.delay_s(id);
        if let Some(mut reply) = self.inner.wait_reply(issued_ns, std::time::Duration::ZERO) {
            if let ChunkReply::Chunk(chunk) = &mut reply {
                // The simulated server spends the delay computing.
                chunk.server_infer_ms = Some(delay_s * 1e3);
            }
            self.pending.push_back((issued_ns + secs_to_ns(delay_s), reply));
        }
    }

    fn poll(&mut self, now_ns: u64) -> Option<ChunkReply> {
        match self.pending.front() {
            Some((ready_ns, _)) if *ready_ns <= now_ns => self.pending.pop_front().map(|(_, r)| r),
            _ => None,
        }
    }

    fn describe(&self) -> String {
        format!("{} (+{:.0}+-{:.0} ms)", self.inner.describe(), self.latency_s * 1e3, self.jitter_s * 1e3)
    }

    fn wait_reply(&mut self, now_ns: u64, _timeout: std::time::Duration) -> Option<ChunkReply> {
        // The delay is in virtual time; waiting in real time would not bring it closer.
        self.poll(now_ns)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::control::{PolicyChunk, RtcPrefix};
    use crate::layout::JointVector;

    /// Answers at once; remembers whether it saw a prefix.
    #[derive(Default)]
    struct Echo {
        saw_rtc: Vec<bool>,
        out: VecDeque<ChunkReply>,
    }

    impl PolicySource for Echo {
        fn request(&mut self, request: ChunkRequest) {
            self.saw_rtc.push(request.rtc.is_some());
            self.out.push_back(ChunkReply::Chunk(PolicyChunk { request_id: request.id, ..Default::default() }));
        }
        fn poll(&mut self, _now_ns: u64) -> Option<ChunkReply> {
            self.out.pop_front()
        }
        fn describe(&self) -> String {
            "echo".into()
        }
    }

    fn request(id: u64, rtc: bool) -> ChunkRequest {
        let rtc = rtc.then(|| RtcPrefix { delay_frames: 1, commands: vec![JointVector::zeros()] });
        ChunkRequest {
            id,
            q0: JointVector::zeros(),
            issued_ns: 1_000_000_000,
            images: Vec::new(),
            prompt: String::new(),
            rtc,
        }
    }

    #[test]
    fn replies_wait_for_their_seeded_delay_in_virtual_time() {
        let mut source = DelayedSource::new(Echo::default(), 0.3, 0.05, 9);
        for id in 1..=20 {
            let d = source.delay_s(id);
            assert!((0.25..=0.35).contains(&d), "delay {d}");
            source.request(request(id, false));
            let ready = 1_000_000_000 + secs_to_ns(d);
            assert!(source.poll(ready - 1).is_none());
            assert_eq!(source.poll(ready).map(|r| r.request_id()), Some(id));
        }
    }

    #[test]
    fn a_server_that_ignores_the_extension_never_sees_the_prefix() {
        let mut knows = DelayedSource::new(Echo::default(), 0.0, 0.0, 1);
        knows.request(request(1, true));
        assert_eq!(knows.inner.saw_rtc, vec![true]);
        let mut ignores = DelayedSource::new(Echo::default(), 0.0, 0.0, 1).ignoring_rtc();
        ignores.request(request(1, true));
        assert_eq!(ignores.inner.saw_rtc, vec![false]);
    }
}
