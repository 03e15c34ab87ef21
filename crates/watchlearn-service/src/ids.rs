//! Identifiers and secrets: random hex from the thread-local CSPRNG (ChaCha, seeded by the
//! operating system), and checks that a client-given identifier is one of ours before it
//! goes anywhere near a query or a store key.

use rand::Rng;

/// `bytes` random bytes as lowercase hex.
pub fn random_hex(bytes: usize) -> String {
    let mut rng = rand::rng();
    (0..bytes)
        .map(|_| format!("{:02x}", rng.random::<u8>()))
        .collect()
}

/// A new identifier: `prefix` and 12 random hex digits (`rec-3f9a…`, `job-…`).
pub fn new_id(prefix: &str) -> String {
    format!("{prefix}-{}", random_hex(6))
}

/// Whether `id` has the shape of one of our identifiers (`prefix-` and 12 hex digits).
pub fn is_id(id: &str, prefix: &str) -> bool {
    id.strip_prefix(prefix)
        .and_then(|rest| rest.strip_prefix('-'))
        .is_some_and(|hex| hex.len() == 12 && hex.bytes().all(|b| b.is_ascii_hexdigit()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_have_their_shape_and_path_like_values_do_not() {
        let id = new_id("job");
        assert!(is_id(&id, "job"));
        assert!(!is_id(&id, "rec"));
        for bad in [
            "job-../../etc",
            "job-",
            "job-0123456789abX",
            "../job-0123456789ab",
        ] {
            assert!(!is_id(bad, "job"), "{bad}");
        }
        assert_ne!(new_id("job"), new_id("job"));
    }
}
