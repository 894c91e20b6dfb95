//! Login tokens: HS256 JWTs with `sub`, `role`, `iat`, `exp`, `jti` and `ver`, a revocation set
//! for logout, and the signing secret's source (configuration, environment, or a private file).
//!
//! A token is only a claim: every request checks it against the users as they are now
//! ([`Tokens::admit`]). Its user must still exist and its `ver` must be the user's current
//! [`User::stamp`], so removing a user, or changing a password or role, ends their tokens; the
//! role comes from the users file, not the token. Revoked ids (logout) are kept in a private
//! file until the tokens would have expired, so a restart does not bring them back.

use super::users::{User, Users};
use crate::files::{write_atomic, Access};
use jsonwebtoken::{Algorithm, DecodingKey, EncodingKey, Header, Validation};
use rand::RngCore;
use serde::{Deserialize, Serialize};
use shared::api::Role;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::sync::watch;

/// What a token says.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Claims {
    /// The user name.
    pub(crate) sub: String,
    pub(crate) role: Role,
    /// Issued at and expires at, seconds since the Unix epoch.
    pub(crate) iat: u64,
    pub(crate) exp: u64,
    /// The token's own id, which logout revokes.
    pub(crate) jti: String,
    /// The user's [`User::stamp`] when it was issued.
    pub(crate) ver: String,
}

/// Why a token was not accepted.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub enum TokenError {
    #[error("the token has expired")]
    Expired,
    #[error("the token has been revoked")]
    Revoked,
    #[error("the token is not valid")]
    Invalid,
    #[error("the token's user does not exist")]
    UnknownUser,
    #[error("the user's password or role has changed: log in again")]
    Changed,
}

#[derive(Debug, thiserror::Error)]
#[error("the revoked tokens file {path}: {problem}")]
pub struct RevocationsError {
    path: PathBuf,
    problem: String,
}

/// Issues and checks tokens.
pub struct Tokens {
    encoding: EncodingKey,
    decoding: DecodingKey,
    validation: Validation,
    ttl: Duration,
    /// Revoked token ids with their expiry; an id is dropped once its token would have expired.
    revoked: Mutex<HashMap<String, u64>>,
    /// Where the revoked ids are kept; `None` keeps them in memory only (tests).
    revoked_file: Option<PathBuf>,
    /// Bumped at every revocation, so open WebSockets check their token again.
    revocations: watch::Sender<u64>,
}

fn now_secs() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

impl Tokens {
    pub fn new(secret: &[u8], ttl: Duration) -> Tokens {
        let mut validation = Validation::new(Algorithm::HS256);
        validation.leeway = 0;
        validation.set_required_spec_claims(&["exp", "sub", "iat"]);
        Tokens {
            encoding: EncodingKey::from_secret(secret),
            decoding: DecodingKey::from_secret(secret),
            validation,
            ttl,
            revoked: Mutex::new(HashMap::new()),
            revoked_file: None,
            revocations: watch::Sender::new(0),
        }
    }

    /// Keeps the revoked ids in `file` (private), starting from those it holds.
    pub(crate) fn persisted(mut self, file: &Path) -> Result<Tokens, RevocationsError> {
        let err = |problem: String| RevocationsError {
            path: file.to_owned(),
            problem,
        };
        let kept: HashMap<String, u64> = match std::fs::read(file) {
            Ok(bytes) => serde_json::from_slice(&bytes).map_err(|e| err(e.to_string()))?,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => HashMap::new(),
            Err(e) => return Err(err(e.to_string())),
        };
        let now = now_secs();
        self.revoked = Mutex::new(kept.into_iter().filter(|(_, exp)| *exp > now).collect());
        self.revoked_file = Some(file.to_owned());
        Ok(self)
    }

    /// Told of every revocation.
    pub(crate) fn subscribe(&self) -> watch::Receiver<u64> {
        self.revocations.subscribe()
    }

    /// A new token for `user`, and its claims.
    pub fn issue(&self, user: &User) -> Result<(String, Claims), TokenError> {
        let iat = now_secs();
        let mut id = [0u8; 16];
        rand::rngs::OsRng.fill_bytes(&mut id);
        let claims = Claims {
            sub: user.name.clone(),
            role: user.role,
            iat,
            exp: iat + self.ttl.as_secs().max(1),
            jti: id.iter().map(|b| format!("{b:02x}")).collect(),
            ver: user.stamp(),
        };
        let token = jsonwebtoken::encode(&Header::new(Algorithm::HS256), &claims, &self.encoding)
            .map_err(|_| TokenError::Invalid)?;
        Ok((token, claims))
    }

    /// The claims of a token that is well signed with HS256 and admitted by [`Tokens::admit`].
    pub(crate) fn verify(&self, token: &str, users: &Users) -> Result<Claims, TokenError> {
        let data = jsonwebtoken::decode::<Claims>(token, &self.decoding, &self.validation)
            .map_err(|e| match e.kind() {
                jsonwebtoken::errors::ErrorKind::ExpiredSignature => TokenError::Expired,
                _ => TokenError::Invalid,
            })?;
        self.admit(&data.claims, users)
    }

    /// Whether well-signed claims are still good: unexpired (strictly before `exp`), not
    /// issued in the future, not longer-lived than this server issues, not revoked, and their
    /// user unchanged since. The claims come back with the user's role as it is now.
    pub(crate) fn admit(&self, claims: &Claims, users: &Users) -> Result<Claims, TokenError> {
        let now = now_secs();
        if claims.exp <= now {
            return Err(TokenError::Expired);
        }
        let lifetime = claims.exp.checked_sub(claims.iat);
        if claims.iat > now || lifetime.is_none_or(|l| l > self.ttl.as_secs().max(1)) {
            return Err(TokenError::Invalid);
        }
        if self.is_revoked(&claims.jti) {
            return Err(TokenError::Revoked);
        }
        let user = users.find(&claims.sub).ok_or(TokenError::UnknownUser)?;
        if user.stamp() != claims.ver {
            return Err(TokenError::Changed);
        }
        Ok(Claims {
            role: user.role,
            ..claims.clone()
        })
    }

    pub(crate) fn is_revoked(&self, jti: &str) -> bool {
        self.revoked
            .lock()
            .map(|r| r.contains_key(jti))
            .unwrap_or(true)
    }

    /// Logout: the token is refused from now until it would have expired anyway, also after
    /// a restart. Blocks on the file: call it off the async workers.
    pub(crate) fn revoke(&self, claims: &Claims) -> std::io::Result<()> {
        let written = match self.revoked.lock() {
            Ok(mut revoked) => {
                let now = now_secs();
                revoked.retain(|_, exp| *exp > now);
                revoked.insert(claims.jti.clone(), claims.exp);
                match &self.revoked_file {
                    Some(file) => serde_json::to_vec(&*revoked)
                        .map_err(std::io::Error::other)
                        .and_then(|bytes| write_atomic(file, &bytes, Access::Private)),
                    None => Ok(()),
                }
            }
            Err(_) => Err(std::io::Error::other("the revocation set is poisoned")),
        };
        self.revocations.send_modify(|n| *n += 1);
        written
    }

    /// Signs arbitrary claims; for tests that need tokens this server would never issue.
    pub fn sign_raw(&self, claims: &serde_json::Value) -> Option<String> {
        jsonwebtoken::encode(&Header::new(Algorithm::HS256), claims, &self.encoding).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn secret() -> Vec<u8> {
        let mut s = vec![0u8; 32];
        rand::rngs::OsRng.fill_bytes(&mut s);
        s
    }

    fn users(dir: &Path) -> Users {
        let mut users = Users::load(&dir.join("users.toml")).unwrap();
        users.add("ann", Role::Operator, "ann-password").unwrap();
        users
    }

    #[test]
    fn r_auth_tokens_verify_expire_and_revoke() {
        let dir = tempfile::tempdir().unwrap();
        let users = users(dir.path());
        let tokens = Tokens::new(&secret(), Duration::from_secs(3600));
        let ann = users.find("ann").unwrap();
        let (token, claims) = tokens.issue(ann).unwrap();
        assert_eq!(tokens.verify(&token, &users).unwrap(), claims);
        assert_eq!(claims.exp - claims.iat, 3600);
        let other = Tokens::new(&secret(), Duration::from_secs(3600));
        assert_eq!(other.verify(&token, &users), Err(TokenError::Invalid));
        let raw = |iat: u64, exp: u64, sub: &str, ver: &str| {
            tokens
                .sign_raw(&serde_json::json!({"sub":sub,"role":"operator","iat":iat,"exp":exp,"jti":"x","ver":ver}))
                .unwrap()
        };
        let now = now_secs();
        let ver = ann.stamp();
        assert_eq!(
            tokens.verify(&raw(1, 2, "ann", &ver), &users),
            Err(TokenError::Expired)
        );
        // Issued in the future, living longer than issued, for nobody: refused.
        let future = raw(now + 600, now + 1200, "ann", &ver);
        assert_eq!(tokens.verify(&future, &users), Err(TokenError::Invalid));
        let century = raw(now, now + 100 * 365 * 86400, "ann", &ver);
        assert_eq!(tokens.verify(&century, &users), Err(TokenError::Invalid));
        let nobody = raw(now, now + 60, "nobody", &ver);
        assert_eq!(tokens.verify(&nobody, &users), Err(TokenError::UnknownUser));
        tokens.revoke(&claims).unwrap();
        assert_eq!(tokens.verify(&token, &users), Err(TokenError::Revoked));
    }

    #[test]
    fn changed_users_lose_their_tokens_and_roles_come_from_the_users() {
        let dir = tempfile::tempdir().unwrap();
        let mut users = users(dir.path());
        let tokens = Tokens::new(&secret(), Duration::from_secs(3600));
        let (token, _) = tokens.issue(users.find("ann").unwrap()).unwrap();
        users.set_role("ann", Role::Viewer).unwrap();
        assert_eq!(tokens.verify(&token, &users), Err(TokenError::Changed));
        let (token, claims) = tokens.issue(users.find("ann").unwrap()).unwrap();
        assert_eq!(claims.role, Role::Viewer);
        users.set_password("ann", "a-new-password").unwrap();
        assert_eq!(tokens.verify(&token, &users), Err(TokenError::Changed));
        users.remove("ann").unwrap();
        assert_eq!(tokens.verify(&token, &users), Err(TokenError::UnknownUser));
    }

    #[test]
    fn revocations_survive_a_restart() {
        let dir = tempfile::tempdir().unwrap();
        let users = users(dir.path());
        let file = dir.path().join("revoked.json");
        let key = secret();
        let tokens = Tokens::new(&key, Duration::from_secs(3600))
            .persisted(&file)
            .unwrap();
        let (token, claims) = tokens.issue(users.find("ann").unwrap()).unwrap();
        tokens.revoke(&claims).unwrap();
        let again = Tokens::new(&key, Duration::from_secs(3600))
            .persisted(&file)
            .unwrap();
        assert_eq!(again.verify(&token, &users), Err(TokenError::Revoked));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&file).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
    }
}
