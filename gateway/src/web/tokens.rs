//! Login tokens: HS256 JWTs with `sub`, `role`, `iat`, `exp` and `jti`, a revocation set for
//! logout, and the signing secret's source (configuration, environment, or a private file).

use crate::files::{write_atomic, Access};
use jsonwebtoken::{Algorithm, DecodingKey, EncodingKey, Header, Validation};
use rand::RngCore;
use serde::{Deserialize, Serialize};
use shared::api::Role;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// The shortest secret accepted, in bytes: HS256 wants at least its output size.
pub const MIN_SECRET: usize = 32;

/// What a token says.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Claims {
    /// The user name.
    pub sub: String,
    pub role: Role,
    /// Issued at and expires at, seconds since the Unix epoch.
    pub iat: u64,
    pub exp: u64,
    /// The token's own id, which logout revokes.
    pub jti: String,
}

#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    #[error("the JWT secret must have at least {MIN_SECRET} bytes")]
    TooShort,
    #[error("the JWT secret file {path}: {source}")]
    File {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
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
}

/// Issues and checks tokens.
pub struct Tokens {
    encoding: EncodingKey,
    decoding: DecodingKey,
    validation: Validation,
    ttl: Duration,
    /// Revoked token ids with their expiry; an id is dropped once its token would have expired.
    revoked: Mutex<HashMap<String, u64>>,
}

fn now_secs() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// The secret: the configured one, else the file's, else a new random one written to the file
/// readable only by its owner.
pub fn load_or_create_secret(
    configured: Option<&str>,
    file: &Path,
) -> Result<Vec<u8>, SecretError> {
    let err = |source| SecretError::File {
        path: file.to_owned(),
        source,
    };
    let secret = match configured {
        Some(s) => s.as_bytes().to_vec(),
        None => match std::fs::read(file) {
            Ok(bytes) => trim(bytes),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let mut raw = [0u8; 32];
                rand::rngs::OsRng.fill_bytes(&mut raw);
                let hex: String = raw.iter().map(|b| format!("{b:02x}")).collect();
                write_atomic(file, hex.as_bytes(), Access::Private).map_err(err)?;
                tracing::info!(file = %file.display(), "generated a new JWT secret");
                hex.into_bytes()
            }
            Err(e) => return Err(err(e)),
        },
    };
    if secret.len() < MIN_SECRET {
        return Err(SecretError::TooShort);
    }
    Ok(secret)
}

fn trim(mut bytes: Vec<u8>) -> Vec<u8> {
    while bytes.last().is_some_and(|b| b.is_ascii_whitespace()) {
        bytes.pop();
    }
    bytes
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
        }
    }

    /// A new token for `user`, and its claims.
    pub fn issue(&self, user: &str, role: Role) -> Result<(String, Claims), TokenError> {
        let iat = now_secs();
        let mut id = [0u8; 16];
        rand::rngs::OsRng.fill_bytes(&mut id);
        let claims = Claims {
            sub: user.to_owned(),
            role,
            iat,
            exp: iat + self.ttl.as_secs().max(1),
            jti: id.iter().map(|b| format!("{b:02x}")).collect(),
        };
        let token = jsonwebtoken::encode(&Header::new(Algorithm::HS256), &claims, &self.encoding)
            .map_err(|_| TokenError::Invalid)?;
        Ok((token, claims))
    }

    /// The claims of a token that is well signed with HS256, unexpired and not revoked.
    pub fn verify(&self, token: &str) -> Result<Claims, TokenError> {
        let data = jsonwebtoken::decode::<Claims>(token, &self.decoding, &self.validation)
            .map_err(|e| match e.kind() {
                jsonwebtoken::errors::ErrorKind::ExpiredSignature => TokenError::Expired,
                _ => TokenError::Invalid,
            })?;
        // jsonwebtoken accepts exp == now; a token is good strictly before its expiry.
        if data.claims.exp <= now_secs() {
            return Err(TokenError::Expired);
        }
        if self.is_revoked(&data.claims.jti) {
            return Err(TokenError::Revoked);
        }
        Ok(data.claims)
    }

    pub fn is_revoked(&self, jti: &str) -> bool {
        self.revoked
            .lock()
            .map(|r| r.contains_key(jti))
            .unwrap_or(true)
    }

    /// Logout: the token is refused from now until it would have expired anyway.
    pub fn revoke(&self, claims: &Claims) {
        if let Ok(mut revoked) = self.revoked.lock() {
            let now = now_secs();
            revoked.retain(|_, exp| *exp > now);
            revoked.insert(claims.jti.clone(), claims.exp);
        }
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

    #[test]
    fn r_auth_tokens_verify_expire_and_revoke() {
        let tokens = Tokens::new(&secret(), Duration::from_secs(3600));
        let (token, claims) = tokens.issue("ann", Role::Operator).unwrap();
        assert_eq!(tokens.verify(&token).unwrap(), claims);
        assert_eq!(claims.exp - claims.iat, 3600);
        let other = Tokens::new(&secret(), Duration::from_secs(3600));
        assert_eq!(other.verify(&token), Err(TokenError::Invalid));
        let expired = tokens
            .sign_raw(&serde_json::json!({"sub":"ann","role":"operator","iat":1,"exp":2,"jti":"x"}))
            .unwrap();
        assert_eq!(tokens.verify(&expired), Err(TokenError::Expired));
        tokens.revoke(&claims);
        assert_eq!(tokens.verify(&token), Err(TokenError::Revoked));
    }

    #[test]
    fn r_auth_the_secret_is_generated_once_and_private() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("jwt-secret");
        let first = load_or_create_secret(None, &file).unwrap();
        assert_eq!(load_or_create_secret(None, &file).unwrap(), first);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&file).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        assert!(matches!(
            load_or_create_secret(Some("short"), &file),
            Err(SecretError::TooShort)
        ));
    }
}
