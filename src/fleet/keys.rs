//! The fleet's key expressions. Everything lives under `dexloop/<fleet>/`, by role and member id,
//! so Zenoh's access control can grant each member exactly its own keys (devices/fleet/README.md).

use crate::config::FleetConfig;

/// The three kinds of member that announce themselves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Station,
    Learner,
    Dataset,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Station => "station",
            Role::Learner => "learner",
            Role::Dataset => "dataset",
        }
    }

    pub fn parse(s: &str) -> Option<Role> {
        [Role::Station, Role::Learner, Role::Dataset].into_iter().find(|r| r.name() == s)
    }
}

/// The key expressions of one fleet.
#[derive(Clone, Debug)]
pub struct Keys {
    root: String,
}

impl Keys {
    pub fn of(config: &FleetConfig) -> Keys {
        Keys { root: format!("dexloop/{}", config.name) }
    }

    /// Where a learner takes labelled episodes (a queryable; the reply is the acknowledgement).
    pub fn learner_episodes(&self, learner: &str) -> String {
        format!("{}/learner/{learner}/episodes", self.root)
    }

    /// A learner's commands (the operator's J).
    pub fn learner_control(&self, learner: &str) -> String {
        format!("{}/learner/{learner}/control", self.root)
    }

    /// A learner's newest actor (`actor`) or critic Q1 (`critic`): published on change and
    /// answered on request.
    pub fn snapshot(&self, learner: &str, kind: &str) -> String {
        format!("{}/learner/{learner}/snapshot/{kind}", self.root)
    }

    /// Where a dataset host stores closed episodes.
    pub fn dataset_episodes(&self, host: &str) -> String {
        format!("{}/dataset/{host}/episodes", self.root)
    }

    /// What a dataset host holds of one station (the content hashes).
    pub fn dataset_holdings(&self, host: &str, station: &str) -> String {
        format!("{}/dataset/{host}/holdings/{station}", self.root)
    }

    /// A dataset host's merged LeRobot export, built on request.
    pub fn dataset_export(&self, host: &str) -> String {
        format!("{}/dataset/{host}/export", self.root)
    }

    /// A member's liveliness token.
    pub fn alive(&self, role: Role, id: &str) -> String {
        format!("{}/alive/{}/{id}", self.root, role.name())
    }

    pub fn all_alive(&self) -> String {
        format!("{}/alive/**", self.root)
    }

    /// A member's status (a queryable answering JSON).
    pub fn status(&self, role: Role, id: &str) -> String {
        format!("{}/status/{}/{id}", self.root, role.name())
    }

    pub fn all_status(&self) -> String {
        format!("{}/status/**", self.root)
    }

    /// The role and id at the end of a liveliness or status key.
    pub fn member_of(key: &str) -> Option<(Role, String)> {
        let mut parts = key.rsplit('/');
        let id = parts.next()?;
        let role = Role::parse(parts.next()?)?;
        Some((role, id.to_string()))
    }
}
