//! API tokens and roles. A token is `wl_<id>_<secret>`: the id finds its row, the secret is
//! checked against the argon2id hash stored there (the secret itself is never stored). An
//! uploader sees and acts on its own recordings and jobs only; an admin on everything.
//!
//! Argon2 is slow on purpose (tens of milliseconds), so a process keeps the SHA-256 of each
//! token it has verified with the hash it matched: a client polling a job's status pays for
//! argon2 once. The token's row is still read on every request, so a token revoked (its row
//! deleted, by any process) fails at once.

use std::collections::HashMap;
use std::sync::Mutex;

use argon2::Argon2;
use argon2::password_hash::phc::PasswordHash;
use argon2::password_hash::{PasswordHasher, PasswordVerifier};
use serde::{Deserialize, Serialize};

use crate::db::{Db, TokenRow};
use crate::ids::random_hex;

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Uploads recordings and runs jobs on them; sees only its own.
    Uploader,
    /// Everything: every user's objects, tokens.
    Admin,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Self::Uploader => "uploader",
            Self::Admin => "admin",
        }
    }
}

impl std::str::FromStr for Role {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "uploader" => Ok(Self::Uploader),
            "admin" => Ok(Self::Admin),
            other => Err(format!("role {other:?}: expected uploader or admin")),
        }
    }
}

/// Who made a request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// The token's name: the owner of what it uploads.
    pub name: String,
    pub role: Role,
}

impl Principal {
    /// The owner filter for listings: its own objects, or all for an admin.
    pub fn owner_filter(&self) -> Option<&str> {
        match self.role {
            Role::Admin => None,
            Role::Uploader => Some(&self.name),
        }
    }

    /// Whether it may see an object owned by `owner`.
    pub fn may_see(&self, owner: &str) -> bool {
        self.role == Role::Admin || self.name == owner
    }
}

/// Makes a token for `name` with `role`, stores its hash and returns the token (shown once).
pub async fn create_token(db: &Db, role: Role, name: &str) -> anyhow::Result<String> {
    // The name becomes a folder's and a store key's part (the labelling page's): it starts
    // with a letter or digit, so it is never "." or "..".
    anyhow::ensure!(
        !name.is_empty()
            && name.len() <= 64
            && name.as_bytes()[0].is_ascii_alphanumeric()
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.'),
        "token name {name:?}: 1–64 letters, digits, '-', '_' or '.', starting with a letter or digit"
    );
    let id = random_hex(6);
    let secret = random_hex(24);
    let hash = Argon2::default()
        .hash_password(secret.as_bytes())
        .map_err(|e| anyhow::anyhow!("argon2: {e}"))?
        .to_string();
    db.insert_token(&TokenRow {
        id: id.clone(),
        hash,
        role: role.name().to_string(),
        name: name.to_string(),
    })
    .await?;
    Ok(format!("wl_{id}_{secret}"))
}

/// Verifies tokens against the database, remembering the ones it has checked.
#[derive(Debug, Default)]
pub struct Verifier {
    /// SHA-256 of a verified token → the stored hash it matched.
    known: Mutex<HashMap<String, String>>,
}

impl Verifier {
    /// The principal of `token`, or `None` for anything that is not a valid token.
    pub async fn verify(&self, db: &Db, token: &str) -> anyhow::Result<Option<Principal>> {
        let Some((id, secret)) = token
            .strip_prefix("wl_")
            .and_then(|rest| rest.split_once('_'))
        else {
            return Ok(None);
        };
        if id.len() != 12 || !id.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Ok(None);
        }
        let Some(row) = db.token(id).await? else {
            return Ok(None);
        };
        let fingerprint = watchlearn_pipeline::stages::sha256_hex(token.as_bytes());
        let known = self.known.lock().expect("not poisoned").get(&fingerprint) == Some(&row.hash);
        if !known {
            let secret = secret.to_string();
            let hash = row.hash.clone();
            let valid = tokio::task::spawn_blocking(move || {
                PasswordHash::new(&hash)
                    .map(|parsed| {
                        Argon2::default()
                            .verify_password(secret.as_bytes(), &parsed)
                            .is_ok()
                    })
                    .unwrap_or(false)
            })
            .await?;
            if !valid {
                return Ok(None);
            }
            self.known
                .lock()
                .expect("not poisoned")
                .insert(fingerprint, row.hash.clone());
        }
        let role = row
            .role
            .parse::<Role>()
            .map_err(|e| anyhow::anyhow!("tokens table: {e}"))?;
        Ok(Some(Principal {
            name: row.name,
            role,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_token_verifies_and_a_changed_one_does_not() {
        let dir = tempfile::tempdir().unwrap();
        let db = Db::open(&format!("sqlite://{}", dir.path().join("m.db").display()))
            .await
            .unwrap();
        let token = create_token(&db, Role::Uploader, "alice").await.unwrap();
        let verifier = Verifier::default();
        let p = verifier.verify(&db, &token).await.unwrap().unwrap();
        assert_eq!(p.name, "alice");
        assert_eq!(p.role, Role::Uploader);
        // Again, from the cache.
        assert_eq!(verifier.verify(&db, &token).await.unwrap(), Some(p));
        let mut changed = token.clone();
        let last = changed.pop().unwrap();
        changed.push(if last == '0' { '1' } else { '0' });
        assert_eq!(verifier.verify(&db, &changed).await.unwrap(), None);
        for bad in ["", "wl_", "wl_zz_zz", "Bearer x", "wl_000000000000_abc"] {
            assert_eq!(verifier.verify(&db, bad).await.unwrap(), None, "{bad}");
        }
        // The database holds a hash, not the secret.
        let row = db.token(&token[3..15]).await.unwrap().unwrap();
        assert!(row.hash.starts_with("$argon2id$"));
        assert!(!row.hash.contains(&token[16..]));
        assert!(create_token(&db, Role::Admin, "../x").await.is_err());
        // Revoked: refused at once, though this verifier had it cached.
        let listed = db.tokens().await.unwrap();
        assert_eq!(listed.len(), 1);
        assert_eq!(
            (listed[0].name.as_str(), listed[0].role.as_str()),
            ("alice", "uploader")
        );
        assert!(db.delete_token(&listed[0].id).await.unwrap());
        assert!(!db.delete_token(&listed[0].id).await.unwrap());
        assert_eq!(verifier.verify(&db, &token).await.unwrap(), None);
    }
}
