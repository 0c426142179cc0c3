//! Configuration files: TOML read with serde into typed structs, errors naming the file, the
//! key, the line and the reason.
//!
//! Raw structs use `#[serde(deny_unknown_fields)]` so a typo is an error, not a default. A
//! second step validates the raw struct into a typed plan (see the supervisor's launch file);
//! [`ConfigError::invalid`] names the offending key there too.

use std::fmt;
use std::path::Path;

use serde::Deserialize;
use serde::de::DeserializeOwned;

use crate::logging::LogFormat;

/// A configuration file is unreadable, malformed or invalid.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    /// File (or other origin) of the configuration.
    pub file: String,
    /// 1-based line of the problem, when known.
    pub line: Option<usize>,
    /// Dotted key path of the problem (`stages.navigation.restart.max`), empty for the file.
    pub key: String,
    /// What is wrong.
    pub reason: String,
}

impl ConfigError {
    /// A validation error at `key`.
    pub fn invalid(file: &str, key: &str, reason: impl Into<String>) -> Self {
        ConfigError {
            file: file.to_string(),
            line: None,
            key: key.to_string(),
            reason: reason.into(),
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if !self.key.is_empty() {
            write!(f, ": key `{}`", self.key)?;
        }
        write!(f, ": {}", self.reason)
    }
}

impl std::error::Error for ConfigError {}

/// Parses TOML text into `T`; `origin` names the text in errors (usually the file path).
pub fn parse_toml<T: DeserializeOwned>(text: &str, origin: &str) -> Result<T, ConfigError> {
    let line_of = |span: Option<std::ops::Range<usize>>| {
        span.map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1)
    };
    let deserializer = toml::de::Deserializer::parse(text).map_err(|e| ConfigError {
        file: origin.to_string(),
        line: line_of(e.span()),
        key: String::new(),
        reason: e.message().trim().to_string(),
    })?;
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        ConfigError {
            file: origin.to_string(),
            line: line_of(inner.span()),
            key: if key == "." { String::new() } else { key },
            reason: inner.message().trim().to_string(),
        }
    })
}

/// Reads and parses a TOML file.
pub fn load_toml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
        file: origin.clone(),
        line: None,
        key: String::new(),
        reason: format!("cannot read: {e}"),
    })?;
    parse_toml(&text, &origin)
}

/// Time [ms] the runtime allows for restarting a stage once it is found stale.
pub const RESTART_MARGIN_MS: u64 = 2000;

/// The `[runtime]` table shared by the supervisor's launch file and the stages.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// Domain name (validated by [`crate::Domain::new`]).
    pub domain: String,
    /// Heartbeat period [ms].
    pub heartbeat_ms: u64,
    /// Lossless publishers' give-up bound for a full subscriber [ms].
    pub lossless_give_up_ms: u64,
    /// A stage whose heartbeat is older than this is stale [ms].
    pub stale_after_ms: u64,
    /// Log format of the stages.
    pub log_format: LogFormat,
    /// Lock each stage's memory (and the supervisor's) with mlockall: `mlock = true`.
    pub mlock: bool,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        RuntimeConfig {
            domain: "default".to_string(),
            heartbeat_ms: crate::stage::DEFAULT_HEARTBEAT_MS,
            lossless_give_up_ms: crate::stage::DEFAULT_GIVE_UP_MS,
            stale_after_ms: 1500,
            log_format: LogFormat::Human,
            mlock: false,
        }
    }
}

impl RuntimeConfig {
    /// Checks the values; `origin` and the `runtime.` prefix name them in errors.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        crate::Domain::new(&self.domain)
            .map_err(|e| ConfigError::invalid(origin, "runtime.domain", e.to_string()))?;
        if self.heartbeat_ms == 0 || self.heartbeat_ms > 10_000 {
            return Err(ConfigError::invalid(
                origin,
                "runtime.heartbeat_ms",
                format!("{} is outside 1..=10000", self.heartbeat_ms),
            ));
        }
        if self.stale_after_ms < 3 * self.heartbeat_ms {
            return Err(ConfigError::invalid(
                origin,
                "runtime.stale_after_ms",
                format!(
                    "{} must be at least three heartbeat periods ({} ms)",
                    self.stale_after_ms,
                    3 * self.heartbeat_ms
                ),
            ));
        }
        // A stopped consumer must be found (stale) and restarted before its lossless producer
        // gives up on it, or the restart costs samples.
        let needed = self.stale_after_ms + RESTART_MARGIN_MS;
        if self.lossless_give_up_ms < needed {
            return Err(ConfigError::invalid(
                origin,
                "runtime.lossless_give_up_ms",
                format!(
                    "{} is too short: a stopped consumer is found after stale_after_ms ({} ms) \
                     and restarted within about {RESTART_MARGIN_MS} ms more, so give at least \
                     {needed} ms",
                    self.lossless_give_up_ms, self.stale_after_ms
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct File {
        #[serde(default)]
        runtime: RuntimeConfig,
    }

    #[test]
    fn unknown_key_is_named_with_its_line() {
        let text = "[runtime]\ndomain = \"x\"\nheartbeat_msec = 5\n";
        let e = parse_toml::<File>(text, "launch.toml").unwrap_err();
        assert_eq!(e.file, "launch.toml");
        assert_eq!(e.line, Some(3));
        assert!(e.reason.contains("heartbeat_msec"), "{e}");
        assert!(e.to_string().starts_with("launch.toml:3"), "{e}");
    }

    #[test]
    fn wrong_type_names_the_key() {
        let text = "[runtime]\nheartbeat_ms = \"fast\"\n";
        let e = parse_toml::<File>(text, "f.toml").unwrap_err();
        assert_eq!(e.key, "runtime.heartbeat_ms");
        assert_eq!(e.line, Some(2));
    }

    #[test]
    fn malformed_toml_gives_the_line() {
        let e = parse_toml::<File>("[runtime\n", "bad.toml").unwrap_err();
        assert_eq!(e.line, Some(1));
    }

    #[test]
    fn validation_names_the_key() {
        let cfg = RuntimeConfig {
            heartbeat_ms: 0,
            ..RuntimeConfig::default()
        };
        let e = cfg.validate("l.toml").unwrap_err();
        assert_eq!(e.key, "runtime.heartbeat_ms");
        let cfg = RuntimeConfig {
            domain: "a b".into(),
            ..RuntimeConfig::default()
        };
        assert_eq!(cfg.validate("l.toml").unwrap_err().key, "runtime.domain");
        assert!(RuntimeConfig::default().validate("l.toml").is_ok());
        let cfg = RuntimeConfig {
            lossless_give_up_ms: 2000,
            stale_after_ms: 1500,
            ..RuntimeConfig::default()
        };
        let e = cfg.validate("l.toml").unwrap_err();
        assert_eq!(e.key, "runtime.lossless_give_up_ms");
        assert!(e.to_string().contains("3500"), "{e}");
    }

    #[test]
    fn missing_file_is_named() {
        let e = load_toml::<File>(Path::new("/nonexistent/x.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.toml"));
    }
}
