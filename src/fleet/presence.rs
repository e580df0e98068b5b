//! Presence and health: every member holds a Zenoh liveliness token `dexloop/<fleet>/alive/<role>/<id>`
//! while it runs (Zenoh drops it when the process or its link dies) and answers
//! `dexloop/<fleet>/status/<role>/<id>` with its status as JSON. `dexloop fleet status` lists the
//! tokens and asks each member for its status.

use super::keys::{Keys, Role};
use serde::Serialize;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

/// A member's answer on its status key.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct MemberStatus {
    pub role: Role,
    pub id: String,
    /// dexloop's version.
    pub version: String,
    /// Unix seconds when the member started.
    pub since_unix_s: u64,
    /// The role's own numbers (episodes, rates, snapshot versions, ...).
    pub detail: serde_json::Value,
}

/// One member's presence: its liveliness token and its status queryable, both held while it
/// lives; [`StatusBoard::set`] replaces what it answers.
pub struct StatusBoard {
    current: Arc<Mutex<MemberStatus>>,
    _queryable: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl StatusBoard {
    pub fn declare(session: &zenoh::Session, keys: &Keys, role: Role, id: &str) -> anyhow::Result<StatusBoard> {
        let since_unix_s =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let current = Arc::new(Mutex::new(MemberStatus {
            role,
            id: id.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            since_unix_s,
            detail: serde_json::Value::Null,
        }));
        let answer = Arc::clone(&current);
        // Each answers on its own key: answers on the asker's wildcard would be consolidated into one.
        let own_key = keys.status(role, id);
        let queryable = session
            .declare_queryable(own_key.clone())
            .callback(move |q| {
                let text = serde_json::to_vec(&*answer.lock().unwrap_or_else(|p| p.into_inner())).unwrap_or_default();
                let _ = q.reply(own_key.clone(), text).wait();
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the status key: {e}"))?;
        let token = session
            .liveliness()
            .declare_token(keys.alive(role, id))
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the liveliness token: {e}"))?;
        Ok(StatusBoard { current, _queryable: queryable, _token: token })
    }

    pub fn set(&self, detail: &impl Serialize) {
        let detail = serde_json::to_value(detail).unwrap_or(serde_json::Value::Null);
        self.current.lock().unwrap_or_else(|p| p.into_inner()).detail = detail;
    }
}

/// A member seen by `fleet status`: alive (its token is there) and what it answered, if it did.
#[derive(Clone, Debug, Serialize)]
pub struct Seen {
    pub role: Role,
    pub id: String,
    pub alive: bool,
    pub status: Option<MemberStatus>,
}

/// Everyone in the fleet: the liveliness tokens, and each member's status (waiting up to `timeout`).
pub fn survey(session: &zenoh::Session, keys: &Keys, timeout: Duration) -> anyhow::Result<Vec<Seen>> {
    let z = |e: zenoh::Error| anyhow::anyhow!("asking the fleet: {e}");
    let mut seen: Vec<Seen> = Vec::new();
    let tokens = session.liveliness().get(keys.all_alive()).timeout(timeout).wait().map_err(z)?;
    while let Ok(reply) = tokens.recv() {
        if let Ok(sample) = reply.result()
            && let Some((role, id)) = Keys::member_of(sample.key_expr().as_str())
        {
            seen.push(Seen { role, id, alive: true, status: None });
        }
    }
    let statuses = session
        .get(keys.all_status())
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .wait()
        .map_err(z)?;
    while let Ok(reply) = statuses.recv() {
        let Ok(sample) = reply.result() else { continue };
        let Ok(status) = serde_json::from_slice::<MemberStatus>(&sample.payload().to_bytes()) else { continue };
        match seen.iter_mut().find(|s| s.role == status.role && s.id == status.id) {
            Some(s) => s.status = Some(status),
            None => seen.push(Seen { role: status.role, id: status.id.clone(), alive: false, status: Some(status) }),
        }
    }
    seen.sort_by(|a, b| (a.role.name(), &a.id).cmp(&(b.role.name(), &b.id)));
    Ok(seen)
}

/// One line per member for the terminal.
pub fn table(seen: &[Seen]) -> String {
    let mut out = format!("{:<8} {:<16} {:<6} {:<8} {}\n", "role", "id", "alive", "version", "detail");
    for s in seen {
        let version = s.status.as_ref().map_or("-", |st| st.version.as_str());
        let detail = s.status.as_ref().map_or_else(|| "(no status answer)".to_string(), |st| summary(&st.detail));
        out.push_str(&format!(
            "{:<8} {:<16} {:<6} {:<8} {detail}\n",
            s.role.name(),
            s.id,
            if s.alive { "yes" } else { "no" },
            version
        ));
    }
    out
}

/// The headline numbers of a member's detail, `key=value` for its scalar fields.
fn summary(detail: &serde_json::Value) -> String {
    let Some(map) = detail.as_object() else { return String::new() };
    map.iter()
        .filter(|(_, v)| !v.is_object() && !v.is_array() && !v.is_null())
        .map(|(k, v)| match v.as_f64() {
            Some(x) if v.is_f64() => format!("{k}={x:.2}"),
            _ => format!("{k}={}", v.to_string().trim_matches('"')),
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::FleetConfig;
    use crate::fleet::session::{Mode, loopback_router, open};

    #[test]
    fn a_member_is_listed_with_its_numbers_while_it_lives() {
        let (_router, endpoint) = loopback_router().unwrap();
        let config = FleetConfig::local("station-1", &[endpoint.clone()]);
        let keys = Keys::of(&config);
        let member = open(&config, Mode::Member).unwrap();
        let board = StatusBoard::declare(&member, &keys, Role::Station, "station-1").unwrap();
        board.set(&serde_json::json!({ "learner": "learner-a", "episodes": 3 }));
        // A second member, so that one answer cannot stand in for the other.
        let other = StatusBoard::declare(&member, &keys, Role::Learner, "learner-a").unwrap();
        other.set(&serde_json::json!({ "episodes": 7 }));
        let observer = open(&FleetConfig::local("status", &[endpoint]), Mode::Member).unwrap();
        let listed = |seen: &[Seen]| {
            seen.iter()
                .find(|s| s.role == Role::Station && s.id == "station-1")
                .map(|s| (s.alive, s.status.as_ref().and_then(|st| st.detail["learner"].as_str().map(String::from))))
        };
        let seen = survey(&observer, &keys, Duration::from_secs(2)).unwrap();
        assert_eq!(listed(&seen), Some((true, Some("learner-a".to_string()))), "{seen:?}");
        let learner = seen.iter().find(|s| s.role == Role::Learner).and_then(|s| s.status.as_ref());
        assert_eq!(learner.map(|st| st.detail["episodes"].as_u64()), Some(Some(7)), "{seen:?}");
        assert!(table(&seen).contains("station  station-1        yes"), "{}", table(&seen));
        drop(board);
        std::thread::sleep(Duration::from_millis(200));
        let seen = survey(&observer, &keys, Duration::from_secs(1)).unwrap();
        assert_eq!(listed(&seen), None, "gone with its board: {seen:?}");
    }
}
