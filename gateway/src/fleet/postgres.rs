//! The site's history in PostgreSQL: every robot's runs and events, as their gateways sent
//! them, each kept once.
//!
//! The schema is versioned: the steps are the SQL files in `migrations/`, built into the
//! binary, and the version applied is the one row of `ddr_schema`. Before anything is written
//! the version is read: a database newer than this fleet is refused and left as it is. The
//! steps missing run in one transaction, under an advisory lock, so two fleets starting together
//! migrate once. A record is keyed by (robot, origin, the gateway's id): a batch sent again is
//! kept once (`ON CONFLICT DO NOTHING`), and it is acknowledged only once its transaction has
//! committed.
//!
//! The connection is plain TCP or a Unix socket (no TLS): keep the database on the fleet's
//! machine or its private network.

use crate::history::outbox::{SentEvent, SentRun};
use tokio_postgres::{Client, NoTls};

/// The schema, one step per version: version `n` is the first `n` steps applied.
const MIGRATIONS: &[&str] = &[include_str!("migrations/001_history.sql")];

/// The schema version this fleet writes.
pub(crate) const SCHEMA_VERSION: i32 = MIGRATIONS.len() as i32;

/// Any number, the same in every fleet: the lock taken while migrating.
const MIGRATION_LOCK: i64 = 0x0064_6472_6869_7374;

#[derive(Debug, thiserror::Error)]
pub(crate) enum DatabaseError {
    #[error("the site's history database has schema version {found}, newer than this fleet knows ({known}); it was left untouched: run a newer ddr, or name another database")]
    TooNew { found: i32, known: i32 },
    #[error("the site's history database: {0}")]
    Postgres(#[from] tokio_postgres::Error),
    #[error("the site's history database holds a row that cannot be read: {0}")]
    BadRow(String),
}

impl DatabaseError {
    /// Whether the connection is gone, and a new one is needed.
    pub(crate) fn is_closed(&self) -> bool {
        match self {
            DatabaseError::Postgres(e) => e.is_closed(),
            _ => false,
        }
    }
}

/// A connection to the site's history, migrated.
pub(crate) struct SiteDatabase {
    pub(crate) client: Client,
    connection: tokio::task::JoinHandle<()>,
}

impl Drop for SiteDatabase {
    fn drop(&mut self) {
        self.connection.abort();
    }
}

impl SiteDatabase {
    /// Connects to `url` and migrates the schema; a newer schema is refused untouched.
    pub(crate) async fn connect(url: &str) -> Result<SiteDatabase, DatabaseError> {
        let (mut client, connection) = tokio_postgres::connect(url, NoTls).await?;
        let connection = tokio::spawn(async move {
            if let Err(e) = connection.await {
                tracing::debug!("the site's history database: the connection ended: {e}");
            }
        });
        migrate(&mut client).await?;
        Ok(SiteDatabase { client, connection })
    }

    /// Whether the connection is gone.
    pub(crate) fn is_closed(&self) -> bool {
        self.client.is_closed()
    }

    /// Keeps `runs` and `events` of `robot`'s file `origin`, all in one transaction; those
    /// kept already stay as they are.
    pub(crate) async fn insert(
        &mut self,
        robot: &str,
        origin: &str,
        runs: &[SentRun],
        events: &[SentEvent],
    ) -> Result<(), DatabaseError> {
        let tx = self.client.transaction().await?;
        if !runs.is_empty() {
            let column = |f: fn(&SentRun) -> i64| runs.iter().map(f).collect::<Vec<i64>>();
            let ids = column(|r| r.id);
            let started_ms = column(|r| r.started_ms);
            let actions = column(|r| r.actions);
            let bumps = column(|r| r.bumps);
            let started_by: Vec<&str> = runs.iter().map(|r| r.started_by.as_str()).collect();
            let started_offset: Vec<i32> = runs.iter().map(|r| r.started_offset).collect();
            let ended_ms: Vec<Option<i64>> = runs.iter().map(|r| r.ended_ms).collect();
            let ended_offset: Vec<Option<i32>> = runs.iter().map(|r| r.ended_offset).collect();
            let outcome: Vec<Option<&str>> = runs.iter().map(|r| r.outcome.as_deref()).collect();
            let reason: Vec<Option<&str>> = runs.iter().map(|r| r.reason.as_deref()).collect();
            let cleaned: Vec<i32> = runs.iter().map(|r| count(r.tiles_cleaned)).collect();
            let reachable: Vec<i32> = runs.iter().map(|r| count(r.tiles_reachable)).collect();
            let duration: Vec<Option<i64>> = runs.iter().map(|r| r.duration_ms).collect();
            let map: Vec<Option<&str>> = runs.iter().map(|r| r.map.as_deref()).collect();
            let path: Vec<&str> = runs.iter().map(|r| r.path.as_str()).collect();
            tx.execute(
                "INSERT INTO runs (robot, origin, gateway_id, started_by, started_ms,
                    started_offset, ended_ms, ended_offset, outcome, reason, actions, bumps,
                    tiles_cleaned, tiles_reachable, duration_ms, map, path)
                 SELECT $1, $2, * FROM UNNEST($3::bigint[], $4::text[], $5::bigint[],
                    $6::integer[], $7::bigint[], $8::integer[], $9::text[], $10::text[],
                    $11::bigint[], $12::bigint[], $13::integer[], $14::integer[],
                    $15::bigint[], $16::text[], $17::text[])
                 ON CONFLICT (robot, origin, gateway_id) DO NOTHING",
                &[
                    &robot,
                    &origin,
                    &ids,
                    &started_by,
                    &started_ms,
                    &started_offset,
                    &ended_ms,
                    &ended_offset,
                    &outcome,
                    &reason,
                    &actions,
                    &bumps,
                    &cleaned,
                    &reachable,
                    &duration,
                    &map,
                    &path,
                ],
            )
            .await?;
        }
        if !events.is_empty() {
            let column = |f: fn(&SentEvent) -> i64| events.iter().map(f).collect::<Vec<i64>>();
            let ids = column(|e| e.id);
            let wall_ms = column(|e| e.wall_ms);
            let gateway_ms = column(|e| e.gateway_ms);
            let wall_offset: Vec<i32> = events.iter().map(|e| e.wall_offset).collect();
            let warning: Vec<bool> = events.iter().map(|e| e.warning).collect();
            let text: Vec<&str> = events.iter().map(|e| e.text.as_str()).collect();
            let run: Vec<Option<i64>> = events.iter().map(|e| e.run).collect();
            tx.execute(
                "INSERT INTO events (robot, origin, gateway_id, wall_ms, wall_offset,
                    gateway_ms, warning, text, gateway_run)
                 SELECT $1, $2, * FROM UNNEST($3::bigint[], $4::bigint[], $5::integer[],
                    $6::bigint[], $7::boolean[], $8::text[], $9::bigint[])
                 ON CONFLICT (robot, origin, gateway_id) DO NOTHING",
                &[
                    &robot,
                    &origin,
                    &ids,
                    &wall_ms,
                    &wall_offset,
                    &gateway_ms,
                    &warning,
                    &text,
                    &run,
                ],
            )
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// Deletes the runs that started and the events that happened before `before_ms`; how
    /// many of each.
    pub(crate) async fn prune(&mut self, before_ms: i64) -> Result<(u64, u64), DatabaseError> {
        let tx = self.client.transaction().await?;
        let events = tx
            .execute("DELETE FROM events WHERE wall_ms < $1", &[&before_ms])
            .await?;
        let runs = tx
            .execute("DELETE FROM runs WHERE started_ms < $1", &[&before_ms])
            .await?;
        tx.commit().await?;
        Ok((runs, events))
    }
}

/// A count for an INTEGER column.
fn count(n: u32) -> i32 {
    i32::try_from(n).unwrap_or(i32::MAX)
}

/// The schema version of the database `client` is on, without changing anything: 0 when it
/// has none yet.
pub(crate) async fn schema_version(client: &Client) -> Result<i32, DatabaseError> {
    let row = client
        .query_one("SELECT to_regclass('ddr_schema') IS NOT NULL", &[])
        .await?;
    if !row.try_get::<_, bool>(0)? {
        return Ok(0);
    }
    let row = client
        .query_one("SELECT COALESCE(MAX(version), 0) FROM ddr_schema", &[])
        .await?;
    Ok(row.try_get(0)?)
}

/// Brings the schema to [`SCHEMA_VERSION`], refusing a newer one before writing anything.
async fn migrate(client: &mut Client) -> Result<(), DatabaseError> {
    let found = schema_version(client).await?;
    if found > SCHEMA_VERSION {
        return Err(DatabaseError::TooNew {
            found,
            known: SCHEMA_VERSION,
        });
    }
    if found == SCHEMA_VERSION {
        return Ok(());
    }
    let tx = client.transaction().await?;
    tx.execute("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK])
        .await?;
    // Read again under the lock: another fleet may have migrated meanwhile.
    tx.batch_execute("CREATE TABLE IF NOT EXISTS ddr_schema (version INTEGER NOT NULL)")
        .await?;
    let row = tx
        .query_one("SELECT COALESCE(MAX(version), 0) FROM ddr_schema", &[])
        .await?;
    let found: i32 = row.try_get(0)?;
    if found > SCHEMA_VERSION {
        return Err(DatabaseError::TooNew {
            found,
            known: SCHEMA_VERSION,
        });
    }
    for step in MIGRATIONS.iter().skip(usize::try_from(found).unwrap_or(0)) {
        tx.batch_execute(step).await?;
    }
    tx.execute("DELETE FROM ddr_schema", &[]).await?;
    tx.execute(
        "INSERT INTO ddr_schema (version) VALUES ($1)",
        &[&SCHEMA_VERSION],
    )
    .await?;
    tx.commit().await?;
    tracing::info!("the site's history database: at schema version {SCHEMA_VERSION} (was {found})");
    Ok(())
}
