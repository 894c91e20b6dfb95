//! Device cookies (OWASP's "Slow Down Online Guessing Attacks with Device Cookies"), so a flood
//! of wrong passwords cannot lock out the people who belong.
//!
//! A successful login sets a cookie that names the user and a random device id, signed with a
//! key derived from the JWT secret. A later login for that user that presents the cookie is
//! from a trusted device: its attempts are counted against the device alone (not against the
//! address or the user's name there, which a flood fills), and its password is checked by a
//! checker kept for trusted devices, which a flood cannot keep busy. A device that fails too
//! often is throttled like anyone else, on its own. Without a valid cookie, or with one for
//! another user, a login is untrusted and goes through the usual limits.
//!
//! The value is `v1.<user, hex>.<device id>.<expiry, s since the epoch>.<HMAC-SHA256, hex>`:
//! nothing secret, and nothing a client can change without the key.

use axum::http::{header, HeaderMap, HeaderValue};
use std::time::Duration;

/// The cookie's name.
pub(crate) const COOKIE: &str = "ddr_device";

/// How long a device stays trusted after its last successful login.
pub(crate) const TTL: Duration = Duration::from_secs(90 * 24 * 3600);

/// Issues and checks device cookies.
pub(crate) struct DeviceCookies {
    key: ring::hmac::Key,
}

/// A trusted device: the id its attempts are counted under.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Device {
    pub(crate) id: String,
}

impl DeviceCookies {
    /// Keys derived from `secret` (the JWT secret) for this use alone, so a device cookie can
    /// never pass for a token, nor a token for a cookie.
    pub(crate) fn new(secret: &[u8]) -> DeviceCookies {
        let master = ring::hmac::Key::new(ring::hmac::HMAC_SHA256, secret);
        let derived = ring::hmac::sign(&master, b"ddr device cookie v1");
        DeviceCookies {
            key: ring::hmac::Key::new(ring::hmac::HMAC_SHA256, derived.as_ref()),
        }
    }

    fn sign(&self, body: &str) -> String {
        crate::hex::encode(ring::hmac::sign(&self.key, body.as_bytes()).as_ref())
    }

    /// A cookie value for `user` on a new device, good until `now_secs` + [`TTL`].
    pub(crate) fn issue(&self, user: &str, now_secs: u64) -> String {
        let id: [u8; 16] = rand::random();
        let body = format!(
            "v1.{}.{}.{}",
            crate::hex::encode(user.as_bytes()),
            crate::hex::encode(&id),
            now_secs.saturating_add(TTL.as_secs())
        );
        let signature = self.sign(&body);
        format!("{body}.{signature}")
    }

    /// The device `value` names, if it is signed by us, unexpired at `now_secs` and `user`'s.
    pub(crate) fn verify(&self, value: &str, user: &str, now_secs: u64) -> Option<Device> {
        let (body, signature) = value.rsplit_once('.')?;
        let signature = crate::hex::decode(signature)?;
        ring::hmac::verify(&self.key, body.as_bytes(), &signature).ok()?;
        let mut parts = body.split('.');
        let (version, owner, id, expiry) =
            (parts.next()?, parts.next()?, parts.next()?, parts.next()?);
        if version != "v1" || parts.next().is_some() {
            return None;
        }
        if crate::hex::decode(owner)? != user.as_bytes() {
            return None;
        }
        if expiry.parse::<u64>().ok()? <= now_secs {
            return None;
        }
        Some(Device { id: id.to_owned() })
    }
}

/// The device cookie a request carries, if any.
pub(crate) fn from_headers(headers: &HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|value| value.to_str().ok())
        .flat_map(|value| value.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(name, _)| *name == COOKIE)
        .map(|(_, value)| value)
}

/// The `Set-Cookie` header for `value`: only for the login route, never readable by scripts,
/// never sent from another site, and over TLS only when the gateway speaks it.
pub(crate) fn set_cookie(value: &str, secure: bool) -> Option<HeaderValue> {
    let secure = if secure { "; Secure" } else { "" };
    HeaderValue::from_str(&format!(
        "{COOKIE}={value}; Path=/api/login; Max-Age={}; HttpOnly; SameSite=Strict{secure}",
        TTL.as_secs()
    ))
    .ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    const SECRET: &[u8] = b"k3Jq9ZpX2mW7vR4tY8nB1cL6hD5sF0gAeUoIi";

    #[test]
    fn a_device_cookie_is_its_user_s_until_it_expires() {
        let cookies = DeviceCookies::new(SECRET);
        let value = cookies.issue("olga", 1000);
        let device = cookies.verify(&value, "olga", 1000).unwrap();
        assert_eq!(device.id.len(), 32);
        assert_eq!(cookies.verify(&value, "ada", 1000), None, "another user's");
        assert_eq!(cookies.verify(&value, "olga", 1000 + TTL.as_secs()), None);
        let other = DeviceCookies::new(b"another secret of enough bytes, 0123456789");
        assert_eq!(other.verify(&value, "olga", 1000), None, "not signed by us");
        assert_ne!(cookies.issue("olga", 1000), value, "each device its own id");
    }

    #[test]
    fn a_changed_cookie_is_no_device() {
        let cookies = DeviceCookies::new(SECRET);
        let value = cookies.issue("olga", 1000);
        let (body, _) = value.rsplit_once('.').unwrap();
        let longer = value.replacen(".", ".00", 2);
        for forged in [
            format!("{body}.00"),
            value.replace("v1.", "v2."),
            longer,
            String::new(),
            "v1".into(),
            format!("{value}.x"),
        ] {
            assert_eq!(cookies.verify(&forged, "olga", 1000), None, "{forged}");
        }
    }

    #[test]
    fn the_cookie_is_found_among_others_and_kept_from_scripts() {
        let mut headers = HeaderMap::new();
        headers.insert(
            header::COOKIE,
            HeaderValue::from_static("a=1; ddr_device=v1.x.y; b=2"),
        );
        assert_eq!(from_headers(&headers), Some("v1.x.y"));
        let set = set_cookie("v", true).unwrap();
        let set = set.to_str().unwrap();
        for part in ["HttpOnly", "SameSite=Strict", "Secure", "Path=/api/login"] {
            assert!(set.contains(part), "{set}");
        }
    }
}
