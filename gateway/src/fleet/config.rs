//! The `[fleet]` settings of `ddr fleet`: where the site's history is kept.

use serde::{Deserialize, Serialize};

/// The `[fleet]` table. Without it a fleet keeps no history of its own.
#[derive(Deserialize, Serialize, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FleetConfig {
    /// The site's history in PostgreSQL, as a connection URL
    /// (`postgres://ddr@localhost/ddr`, `postgres://ddr@%2Frun%2Fpostgresql/ddr` for the Unix
    /// socket). Its password, if any, is better given by `DDR_FLEET__DATABASE` than in a file.
    pub database: String,
}

impl std::fmt::Debug for FleetConfig {
    /// Without the URL, which may hold a password.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FleetConfig").finish_non_exhaustive()
    }
}

impl FleetConfig {
    /// Checks that the URL is one PostgreSQL's client reads.
    pub(crate) fn validate(&self) -> Result<(), String> {
        self.database
            .parse::<tokio_postgres::Config>()
            .map(|_| ())
            .map_err(|e| format!("database: not a PostgreSQL connection URL ({e})"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_database_url_must_parse_and_is_never_printed() {
        let good = FleetConfig {
            database: "postgres://ddr:secret@localhost:5432/ddr".into(),
        };
        assert!(good.validate().is_ok());
        assert!(!format!("{good:?}").contains("secret"));
        let bad = FleetConfig {
            database: "postgres://ddr@localhost:notaport/ddr".into(),
        };
        assert!(bad.validate().is_err());
    }
}
