//! Deployment domains: the isolation unit of the shared memory.
//!
//! A domain maps onto iceoryx2's `global.prefix` (names of all shared-memory segments and
//! files) and onto its own root directory, so two deployments or two tests on one machine
//! never see each other's services, nodes or segments (pitfall 7 of `IOX2-NOTES.md`). The
//! configuration is built in code, never read from a file found relative to the working
//! directory.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, Path as IoxPath, SemanticString};

/// Environment variable naming the default domain.
pub const DOMAIN_ENV: &str = "INS_DOMAIN";
/// Environment variable overriding the root directory of iceoryx2's files.
pub const ROOT_ENV: &str = "INS_IOX2_ROOT";
/// Root directory of iceoryx2's files when [`ROOT_ENV`] is not set.
pub const DEFAULT_ROOT: &str = "/tmp/iceoryx2";
/// Longest domain name accepted. The name appears twice in the paths of iceoryx2's event
/// sockets (root directory and prefix), and a Unix socket path has at most 107 bytes: with the
/// default root, names of 24 characters already fail to create listeners.
pub const MAX_DOMAIN_LEN: usize = 20;

/// A validated domain name: 1 to 20 characters of `[A-Za-z0-9_-]`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Domain(String);

/// Why a domain name was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DomainError {
    /// The name is empty.
    #[error("domain name is empty")]
    Empty,
    /// The name is longer than [`MAX_DOMAIN_LEN`].
    #[error("domain name {0:?} is longer than {MAX_DOMAIN_LEN} characters")]
    TooLong(String),
    /// The name has a character outside `[A-Za-z0-9_-]`.
    #[error("domain name {0:?} may contain only letters, digits, '_' and '-'")]
    BadCharacter(String),
}

impl Domain {
    /// Validates a domain name.
    pub fn new(name: &str) -> Result<Domain, DomainError> {
        if name.is_empty() {
            return Err(DomainError::Empty);
        }
        if name.len() > MAX_DOMAIN_LEN {
            return Err(DomainError::TooLong(name.to_string()));
        }
        if !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(DomainError::BadCharacter(name.to_string()));
        }
        Ok(Domain(name.to_string()))
    }

    /// The domain from `INS_DOMAIN`, or `default`.
    pub fn from_env() -> Result<Domain, DomainError> {
        match std::env::var(DOMAIN_ENV) {
            Ok(v) => Domain::new(&v),
            Err(_) => Ok(Domain("default".to_string())),
        }
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Prefix of every shared-memory segment and file of this domain.
    pub fn prefix(&self) -> String {
        format!("ins_{}_", self.0)
    }

    /// Directory holding this domain's iceoryx2 node and service files.
    pub fn root_dir(&self) -> PathBuf {
        Self::root_base().join(format!("ins_{}", self.0))
    }

    /// The folder holding every domain's root folder ([`ROOT_ENV`] or [`DEFAULT_ROOT`]).
    pub fn root_base() -> PathBuf {
        PathBuf::from(std::env::var(ROOT_ENV).unwrap_or_else(|_| DEFAULT_ROOT.to_string()))
    }

    /// The iceoryx2 configuration of this domain.
    ///
    /// `cleans_up` is true only for the one process that owns dead-node clean-up (the
    /// supervisor or a test harness): iceoryx2 fails when many processes clean up while
    /// nodes are being created (pitfall 8), so stages never clean up themselves.
    pub fn iceoryx_config(&self, cleans_up: bool) -> Config {
        let mut config = Config::default();
        // Both values are validated above: ASCII, short, no path separators.
        config.global.prefix =
            FileName::new(self.prefix().as_bytes()).expect("validated domain is a file name");
        let mut root = self.root_dir().to_string_lossy().into_owned();
        if !root.ends_with('/') {
            root.push('/');
        }
        config.global.set_root_path(
            &IoxPath::new(root.as_bytes()).expect("validated domain gives a valid path"),
        );
        config.global.node.cleanup_dead_nodes_on_creation = cleans_up;
        config.global.node.cleanup_dead_nodes_on_destruction = cleans_up;
        config.global.service.cleanup_dead_nodes_on_open = cleans_up;
        config
    }
}

impl fmt::Display for Domain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for Domain {
    type Err = DomainError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Domain::new(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validates_names() {
        assert!(Domain::new("test_42-a").is_ok());
        assert_eq!(Domain::new(""), Err(DomainError::Empty));
        assert!(matches!(
            Domain::new("a/b"),
            Err(DomainError::BadCharacter(_))
        ));
        assert!(matches!(
            Domain::new(&"x".repeat(41)),
            Err(DomainError::TooLong(_))
        ));
    }

    #[test]
    fn domains_get_distinct_prefix_and_root() {
        let a = Domain::new("a").unwrap();
        let b = Domain::new("b").unwrap();
        assert_ne!(a.prefix(), b.prefix());
        assert_ne!(a.root_dir(), b.root_dir());
        let ca = a.iceoryx_config(false);
        assert!(!ca.global.node.cleanup_dead_nodes_on_creation);
        assert!(!ca.global.service.cleanup_dead_nodes_on_open);
    }
}
