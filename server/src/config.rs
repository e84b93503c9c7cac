//! `ispace serve`'s settings from four places, highest first: a flag, its `ISPACE_*`
//! variable, the `--config` TOML file, the default. Each key of the file is the flag's name
//! with `_` for `-` (`max_body_mib` is `--max-body-mib` and `ISPACE_MAX_BODY_MIB`);
//! `cameras` is a table of id = source, replaced as a whole by `--camera` flags.

use crate::logging::LogFormat;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// Why the settings cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not TOML of these keys (an unknown key is refused: a typo would
    /// otherwise silently leave its default in force).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message, with the line.
        message: String,
    },
    /// A value is out of range.
    #[error("{0}")]
    Invalid(String),
}

/// Settings from one place: a key left out is `None` and falls through to the next place.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeSettings {
    /// Address to listen on.
    pub bind: Option<SocketAddr>,
    /// Data directory.
    pub data: Option<PathBuf>,
    /// The full token.
    pub token: Option<String>,
    /// The read-only token.
    pub read_token: Option<String>,
    /// Largest sequence upload (MiB).
    pub max_sequence_mib: Option<u64>,
    /// Largest other body (MiB).
    pub max_body_mib: Option<u64>,
    /// How long a frame-set waits for a missing camera (ms).
    pub sync_deadline_ms: Option<u64>,
    /// Foxglove WebSocket address.
    pub foxglove: Option<SocketAddr>,
    /// MCAP recording folder.
    pub record: Option<PathBuf>,
    /// Camera sources by id.
    pub cameras: Option<BTreeMap<String, String>>,
    /// Log line format.
    pub log_format: Option<LogFormat>,
    /// Log filter (`RUST_LOG` syntax; `RUST_LOG` itself wins).
    pub log: Option<String>,
}

/// The settings in force.
#[derive(Debug, Clone, PartialEq)]
pub struct Effective {
    /// Address to listen on.
    pub bind: SocketAddr,
    /// Data directory.
    pub data: PathBuf,
    /// The full token.
    pub token: Option<String>,
    /// The read-only token.
    pub read_token: Option<String>,
    /// Largest sequence upload (MiB).
    pub max_sequence_mib: u64,
    /// Largest other body (MiB).
    pub max_body_mib: u64,
    /// How long a frame-set waits for a missing camera (ms); `None`: 1.5 frame periods.
    pub sync_deadline_ms: Option<u64>,
    /// Foxglove WebSocket address.
    pub foxglove: Option<SocketAddr>,
    /// MCAP recording folder.
    pub record: Option<PathBuf>,
    /// Camera sources by id.
    pub cameras: BTreeMap<String, String>,
    /// Log line format.
    pub log_format: LogFormat,
    /// Log filter.
    pub log: String,
}

/// Default address.
pub const DEFAULT_BIND: &str = "127.0.0.1:8080";

impl ServeSettings {
    /// Reads a TOML settings file.
    pub fn read(path: &Path) -> Result<Self, ConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
        toml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.to_owned(), message: e.to_string() })
    }

    /// These settings, with `lower`'s where these leave a key out.
    pub fn over(self, lower: Self) -> Self {
        Self {
            bind: self.bind.or(lower.bind),
            data: self.data.or(lower.data),
            token: self.token.or(lower.token),
            read_token: self.read_token.or(lower.read_token),
            max_sequence_mib: self.max_sequence_mib.or(lower.max_sequence_mib),
            max_body_mib: self.max_body_mib.or(lower.max_body_mib),
            sync_deadline_ms: self.sync_deadline_ms.or(lower.sync_deadline_ms),
            foxglove: self.foxglove.or(lower.foxglove),
            record: self.record.or(lower.record),
            cameras: self.cameras.or(lower.cameras),
            log_format: self.log_format.or(lower.log_format),
            log: self.log.or(lower.log),
        }
    }

    /// The defaults filled in and the values checked.
    pub fn effective(self) -> Result<Effective, ConfigError> {
        let nonempty = |t: Option<String>| t.filter(|t| !t.is_empty());
        let effective = Effective {
            bind: self.bind.unwrap_or_else(|| DEFAULT_BIND.parse().unwrap_or(SocketAddr::from(([127, 0, 0, 1], 8080)))),
            data: self.data.unwrap_or_else(|| PathBuf::from("ispace-data")),
            token: nonempty(self.token),
            read_token: nonempty(self.read_token),
            max_sequence_mib: self.max_sequence_mib.unwrap_or(4096),
            max_body_mib: self.max_body_mib.unwrap_or(64),
            sync_deadline_ms: self.sync_deadline_ms,
            foxglove: self.foxglove,
            record: self.record,
            cameras: self.cameras.unwrap_or_default(),
            log_format: self.log_format.unwrap_or_default(),
            log: self.log.unwrap_or_else(|| "info".to_owned()),
        };
        if effective.read_token.is_some() && effective.read_token == effective.token {
            return Err(ConfigError::Invalid("read_token must differ from token".into()));
        }
        if effective.max_body_mib == 0 || effective.max_body_mib > 4096 {
            return Err(ConfigError::Invalid(format!("max_body_mib {}: must be 1 to 4096", effective.max_body_mib)));
        }
        if effective.max_sequence_mib == 0 || effective.max_sequence_mib > (1 << 24) {
            return Err(ConfigError::Invalid(format!(
                "max_sequence_mib {}: must be 1 to 16777216",
                effective.max_sequence_mib
            )));
        }
        if effective.sync_deadline_ms == Some(0) {
            return Err(ConfigError::Invalid("sync_deadline_ms 0: must be at least 1".into()));
        }
        Ok(effective)
    }
}

impl Effective {
    /// The server's configuration.
    pub fn server_config(&self) -> crate::api::ServerConfig {
        let mut config = crate::api::ServerConfig::new(self.data.clone());
        config.token = self.token.clone();
        config.read_token = self.read_token.clone();
        config.sequence_limit_bytes = self.max_sequence_mib << 20;
        config.body_limit_bytes = usize::try_from(self.max_body_mib << 20).unwrap_or(usize::MAX);
        config.sync_deadline = self.sync_deadline_ms.map(std::time::Duration::from_millis);
        config.foxglove = self.foxglove;
        config.record = self.record.clone();
        config
    }

    /// The camera sources as `--camera` takes them, ID=SOURCE.
    pub fn camera_sources(&self) -> Vec<String> {
        self.cameras.iter().map(|(id, source)| format!("{id}={source}")).collect()
    }

    /// A TOML file of these settings (`serve --print-config`), which `--config` reads back
    /// to the same settings. Tokens are not printed, only whether they are set.
    pub fn to_toml(&self) -> String {
        let mut table = toml::Table::new();
        table.insert("bind".into(), self.bind.to_string().into());
        table.insert("data".into(), self.data.display().to_string().into());
        table.insert("max_sequence_mib".into(), toml_int(self.max_sequence_mib));
        table.insert("max_body_mib".into(), toml_int(self.max_body_mib));
        if let Some(ms) = self.sync_deadline_ms {
            table.insert("sync_deadline_ms".into(), toml_int(ms));
        }
        if let Some(address) = self.foxglove {
            table.insert("foxglove".into(), address.to_string().into());
        }
        if let Some(dir) = &self.record {
            table.insert("record".into(), dir.display().to_string().into());
        }
        let log_format = match self.log_format {
            LogFormat::Human => "human",
            LogFormat::Json => "json",
        };
        table.insert("log_format".into(), log_format.into());
        table.insert("log".into(), self.log.clone().into());
        let cameras: toml::Table =
            self.cameras.iter().map(|(id, source)| (id.clone(), source.clone().into())).collect();
        table.insert("cameras".into(), cameras.into());
        let hidden = |set: bool| if set { "set (not shown)" } else { "not set" };
        format!(
            "# token: {}\n# read_token: {}\n{}",
            hidden(self.token.is_some()),
            hidden(self.read_token.is_some()),
            toml::to_string(&table).unwrap_or_default()
        )
    }
}

fn toml_int(value: u64) -> toml::Value {
    toml::Value::Integer(i64::try_from(value).unwrap_or(i64::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flag_beats_the_file_which_beats_the_default() {
        let file: ServeSettings =
            toml::from_str("bind = \"0.0.0.0:9000\"\nmax_body_mib = 8\n[cameras]\ncam0 = \"rtsp://a/1\"\n").unwrap();
        let flags = ServeSettings { max_body_mib: Some(16), ..ServeSettings::default() };
        let effective = flags.over(file).effective().unwrap();
        assert_eq!(effective.bind, "0.0.0.0:9000".parse().unwrap());
        assert_eq!(effective.max_body_mib, 16);
        assert_eq!(effective.max_sequence_mib, 4096);
        assert_eq!(effective.camera_sources(), ["cam0=rtsp://a/1"]);
    }

    #[test]
    fn the_printed_config_reads_back_to_the_same_settings() {
        let settings = ServeSettings {
            bind: Some("127.0.0.1:9100".parse().unwrap()),
            data: Some("/var/lib/ispace".into()),
            sync_deadline_ms: Some(250),
            foxglove: Some("127.0.0.1:8765".parse().unwrap()),
            record: Some("rec dir".into()),
            cameras: Some([("cam0".to_owned(), "rtsp://u:p@h/s?a=1".to_owned())].into()),
            log_format: Some(LogFormat::Json),
            log: Some("info,ispace=debug".into()),
            ..ServeSettings::default()
        };
        let effective = settings.effective().unwrap();
        let printed = effective.to_toml();
        let read: ServeSettings = toml::from_str(&printed).unwrap();
        assert_eq!(read.effective().unwrap(), effective);
    }

    #[test]
    fn tokens_are_not_printed_and_bad_values_are_named() {
        let settings = ServeSettings { token: Some("s3cret".into()), ..ServeSettings::default() };
        let printed = settings.effective().unwrap().to_toml();
        assert!(!printed.contains("s3cret"), "{printed}");
        assert!(printed.contains("# token: set"), "{printed}");
        let typo = toml::from_str::<ServeSettings>("max_body_mb = 8\n").unwrap_err().to_string();
        assert!(typo.contains("max_body_mb"), "{typo}");
        let zero = ServeSettings { max_body_mib: Some(0), ..ServeSettings::default() }.effective().unwrap_err();
        assert!(zero.to_string().contains("max_body_mib 0"), "{zero}");
        let same = ServeSettings { token: Some("a".into()), read_token: Some("a".into()), ..ServeSettings::default() };
        assert!(same.effective().is_err());
    }
}
