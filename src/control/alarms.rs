//! Active alarms: raised once per episode of trouble (the first message is kept) and cleared
//! explicitly, each change becoming an event.

use super::events::{AlarmSource, ControlEvent, EventKind};
use std::collections::BTreeMap;

/// The set of active alarms, by source.
#[derive(Clone, Debug, Default)]
pub(crate) struct Alarms {
    active: BTreeMap<AlarmSource, String>,
}

impl Alarms {
    pub fn raise(&mut self, source: AlarmSource, message: &str, now_ns: u64, events: &mut Vec<ControlEvent>) {
        if !self.active.contains_key(&source) {
            self.active.insert(source, message.to_string());
            events.push(ControlEvent { time_ns: now_ns, kind: EventKind::Alarm { source, message: message.into() } });
        }
    }

    pub fn clear(&mut self, source: AlarmSource, now_ns: u64, events: &mut Vec<ControlEvent>) {
        if self.active.remove(&source).is_some() {
            events.push(ControlEvent { time_ns: now_ns, kind: EventKind::AlarmCleared { source } });
        }
    }

    pub fn active(&self) -> &BTreeMap<AlarmSource, String> {
        &self.active
    }
}
