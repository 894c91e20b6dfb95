//! The `[homeassistant]` settings and the topics they name.

use serde::{Deserialize, Serialize};

/// The `[homeassistant]` table of the configuration.
#[derive(Deserialize, Serialize, Clone, Debug, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct HomeAssistantConfig {
    /// Publish the discovery messages and the entities' state.
    pub enabled: bool,
    /// The topic Home Assistant reads discovery messages under.
    pub discovery_prefix: String,
    /// This gateway's name in topics and entity ids: letters, digits, `_` and `-`.
    pub node_id: String,
    /// Accept START and STOP from Home Assistant (only on a broker that requires a login).
    pub commands: bool,
}

impl Default for HomeAssistantConfig {
    fn default() -> Self {
        HomeAssistantConfig {
            enabled: false,
            discovery_prefix: "homeassistant".into(),
            node_id: "ddr".into(),
            commands: false,
        }
    }
}

impl HomeAssistantConfig {
    /// Why the table cannot be used, if it cannot.
    pub(crate) fn validate(&self) -> Result<(), String> {
        let id = &self.node_id;
        if id.is_empty()
            || id.len() > 64
            || !id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        {
            return Err(format!(
                "node_id {id:?} must be 1 to 64 letters, digits, _ or -"
            ));
        }
        let prefix = &self.discovery_prefix;
        if prefix.is_empty()
            || prefix.contains(['+', '#', '\0'])
            || prefix.starts_with('/')
            || prefix.ends_with('/')
        {
            return Err(format!(
                "discovery_prefix {prefix:?} must be a topic without wildcards or outer slashes"
            ));
        }
        Ok(())
    }

    /// Where the entities' state, availability and commands travel.
    pub(crate) fn topics(&self) -> Topics {
        let base = format!("{}/homeassistant", self.node_id);
        Topics {
            state: format!("{base}/state"),
            availability: format!("{base}/availability"),
            command: format!("{base}/command"),
            event: format!("{base}/event"),
        }
    }
}

/// The topics of the entities.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Topics {
    /// One JSON document for every entity (see [`status`]), retained.
    pub(crate) state: String,
    /// `online` or `offline`, retained; `offline` is also the connection's last will.
    pub(crate) availability: String,
    /// `start` or `stop`, when commands are on.
    pub(crate) command: String,
    /// A command refused, and why (`{"event_type": "start_refused", "reason": ...}`), not
    /// retained.
    pub(crate) event: String,
}
