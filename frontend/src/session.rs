//! Who is logged in, kept in the tab's session storage: gone when the tab closes, never shared
//! with other tabs, and never in a URL.

use crate::browser::now_ms;
use serde::{Deserialize, Serialize};
use shared::api::{LoginResponse, Role};

/// Where the session is kept.
const SESSION_KEY: &str = "ddr.session";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Session {
    pub token: String,
    pub username: String,
    pub role: Role,
    /// Seconds since the Unix epoch.
    pub expires_at: u64,
}

impl Session {
    /// The session of a good login, saved for reloads of this tab.
    pub fn start(answer: LoginResponse) -> Session {
        let session = Session {
            token: answer.token,
            username: answer.username,
            role: answer.role,
            expires_at: answer.expires_at,
        };
        if let (Some(s), Ok(text)) = (storage(), serde_json::to_string(&session)) {
            s.set_item(SESSION_KEY, &text).ok();
        }
        session
    }

    /// The saved session, unless it has expired.
    pub fn load() -> Option<Session> {
        let text = storage()?.get_item(SESSION_KEY).ok()??;
        let session: Session = serde_json::from_str(&text).ok()?;
        (!session.expired()).then_some(session)
    }

    pub fn forget() {
        if let Some(s) = storage() {
            s.remove_item(SESSION_KEY).ok();
        }
    }

    pub fn expired(&self) -> bool {
        now_ms() / 1000.0 >= self.expires_at as f64
    }
}

fn storage() -> Option<web_sys::Storage> {
    web_sys::window()?.session_storage().ok()?
}
