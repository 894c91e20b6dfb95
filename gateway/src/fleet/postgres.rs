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
use crate::history::sqlite::rfc3339;
use crate::history::store::{count, page};
use shared::api::{EventsPage, HistoryEvent, RunDetail, RunSummary, RunsPage};
use shared::state::{Level, LogEntry};
use std::time::Duration;
use tokio_postgres::{Client, NoTls};

/// The schema, one step per version: version `n` is the first `n` steps applied.
const MIGRATIONS: &[&str] = &[include_str!("migrations/001_history.sql")];

/// The schema version this fleet writes.
pub(crate) const SCHEMA_VERSION: i32 = MIGRATIONS.len() as i32;

/// Any number, the same in every fleet: the lock taken while migrating.
const MIGRATION_LOCK: i64 = 0x0064_6472_6869_7374;

#[derive(Debug, thiserror::Error)]
pub enum DatabaseError {
    #[error("the site's history database has schema version {found}, newer than this fleet knows ({known}); it was left untouched: run a newer ddr, or name another database")]
    TooNew { found: i32, known: i32 },
    #[error("the site's history database: {0}")]
    Postgres(#[from] tokio_postgres::Error),
    #[error("the site's history database holds a row that cannot be read: {0}")]
    BadRow(String),
    #[error("the site's history database did not answer within {0:?}")]
    Slow(std::time::Duration),
}

impl DatabaseError {
    /// Whether the connection is gone (or stuck), and a new one is needed.
    pub(crate) fn is_closed(&self) -> bool {
        match self {
            DatabaseError::Postgres(e) => e.is_closed(),
            DatabaseError::Slow(_) => true,
            _ => false,
        }
    }
}

/// How long connecting (with the migrations) and each write may take: a database that stops
/// answering is taken for gone, so nothing waits on it for ever (a shutdown least of all).
const WRITE_WAIT: Duration = Duration::from_secs(10);

/// How long a read for the web may take.
const READ_WAIT: Duration = Duration::from_secs(5);

/// `work`, or [`DatabaseError::Slow`] after `wait`.
async fn within<T>(
    wait: Duration,
    work: impl std::future::Future<Output = Result<T, DatabaseError>>,
) -> Result<T, DatabaseError> {
    tokio::time::timeout(wait, work)
        .await
        .unwrap_or(Err(DatabaseError::Slow(wait)))
}

/// A connection to the site's history, migrated.
pub struct SiteDatabase {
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
    pub async fn connect(url: &str) -> Result<SiteDatabase, DatabaseError> {
        within(WRITE_WAIT, Self::connect_now(url)).await
    }

    async fn connect_now(url: &str) -> Result<SiteDatabase, DatabaseError> {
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
    pub async fn insert(
        &mut self,
        robot: &str,
        origin: &str,
        runs: &[SentRun],
        events: &[SentEvent],
    ) -> Result<(), DatabaseError> {
        within(WRITE_WAIT, self.insert_now(robot, origin, runs, events)).await
    }

    async fn insert_now(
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
            let cleaned: Vec<i32> = runs.iter().map(|r| integer(r.tiles_cleaned)).collect();
            let reachable: Vec<i32> = runs.iter().map(|r| integer(r.tiles_reachable)).collect();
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
    pub async fn prune(&mut self, before_ms: i64) -> Result<(u64, u64), DatabaseError> {
        // Deleting a year's worth may take longer than a batch.
        within(WRITE_WAIT * 6, self.prune_now(before_ms)).await
    }

    async fn prune_now(&mut self, before_ms: i64) -> Result<(u64, u64), DatabaseError> {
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
fn integer(n: u32) -> i32 {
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

/// What the site's history is asked for: a page newest first, of one robot, of one outcome.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Filter {
    /// Only what is older than this id (the `next_before` of the page before).
    pub before: Option<i64>,
    pub limit: u32,
    pub robot: Option<String>,
    /// Runs only.
    pub outcome: Option<String>,
}

const RUN_COLUMNS: &str = "id, robot, started_by, started_ms, started_offset, ended_ms,
    ended_offset, outcome, reason, actions, bumps, tiles_cleaned, tiles_reachable, duration_ms";

/// The SQL of a page of `table` (`runs` by `started_ms`, `events` by `wall_ms`) with the
/// filter's conditions, and its parameters' order: each condition only when asked for, so
/// each query is planned on the index it needs. Pure.
fn page_sql(select: &str, table: &str, time: &str, filter: &Filter) -> String {
    let mut conditions = Vec::new();
    let mut n = 0;
    let mut next = || {
        n += 1;
        n
    };
    if filter.before.is_some() {
        let p = next();
        conditions.push(format!(
            "({time}, id) < (SELECT {time}, id FROM {table} WHERE id = ${p})"
        ));
    }
    if filter.robot.is_some() {
        let p = next();
        conditions.push(format!("robot = ${p}"));
    }
    if filter.outcome.is_some() {
        let p = next();
        conditions.push(format!("outcome = ${p}"));
    }
    let limit = next();
    let conditions = if conditions.is_empty() {
        String::new()
    } else {
        format!("WHERE {}", conditions.join(" AND "))
    };
    format!("{select} {conditions} ORDER BY {time} DESC, id DESC LIMIT ${limit}")
}

/// The read side, for the web layer: a connection of its own, made when first needed and
/// again after it went away, so readers never wait on the writer's transactions.
pub struct SiteReader {
    url: String,
    client: tokio::sync::Mutex<Option<std::sync::Arc<SiteDatabase>>>,
}

impl SiteReader {
    pub fn new(url: &str) -> SiteReader {
        SiteReader {
            url: url.to_owned(),
            client: tokio::sync::Mutex::new(None),
        }
    }

    /// The connection, made if need be.
    async fn connection(&self) -> Result<std::sync::Arc<SiteDatabase>, DatabaseError> {
        let mut client = self.client.lock().await;
        if let Some(db) = client.as_ref().filter(|db| !db.is_closed()) {
            return Ok(db.clone());
        }
        let connect = async {
            let (c, connection) = tokio_postgres::connect(&self.url, NoTls).await?;
            let connection = tokio::spawn(async move {
                connection.await.ok();
            });
            Ok::<_, DatabaseError>(SiteDatabase {
                client: c,
                connection,
            })
        };
        let db = std::sync::Arc::new(within(READ_WAIT, connect).await?);
        *client = Some(db.clone());
        Ok(db)
    }

    /// `read`, within [`READ_WAIT`]; a connection that did not answer is made anew next time.
    async fn timed<T>(
        &self,
        read: impl std::future::Future<Output = Result<T, DatabaseError>>,
    ) -> Result<T, DatabaseError> {
        let result = within(READ_WAIT, read).await;
        if result.as_ref().is_err_and(DatabaseError::is_closed) {
            *self.client.lock().await = None;
        }
        result
    }

    /// A page of runs, newest first.
    pub async fn runs(&self, filter: &Filter) -> Result<RunsPage, DatabaseError> {
        self.timed(self.runs_now(filter)).await
    }

    /// One run with its map and path.
    pub async fn run(&self, id: i64) -> Result<Option<RunDetail>, DatabaseError> {
        self.timed(self.run_now(id)).await
    }

    /// The events of run `id`, oldest first.
    pub async fn run_events(&self, id: i64) -> Result<Vec<HistoryEvent>, DatabaseError> {
        self.timed(self.run_events_now(id)).await
    }

    /// A page of events, newest first.
    pub async fn events(&self, filter: &Filter) -> Result<EventsPage, DatabaseError> {
        self.timed(self.events_now(filter)).await
    }

    async fn runs_now(&self, filter: &Filter) -> Result<RunsPage, DatabaseError> {
        let db = self.connection().await?;
        let sql = page_sql(
            &format!("SELECT {RUN_COLUMNS} FROM runs"),
            "runs",
            "started_ms",
            filter,
        );
        let limit = i64::from(filter.limit) + 1;
        let rows = db.client.query(&sql, &page_params(filter, &limit)).await?;
        let runs = rows.iter().map(summary).collect::<Result<Vec<_>, _>>()?;
        let (runs, next_before) = page(runs, filter.limit, |r| r.id);
        Ok(RunsPage { runs, next_before })
    }

    async fn run_now(&self, id: i64) -> Result<Option<RunDetail>, DatabaseError> {
        let db = self.connection().await?;
        let row = db
            .client
            .query_opt(
                &format!("SELECT {RUN_COLUMNS}, map, path FROM runs WHERE id = $1"),
                &[&id],
            )
            .await?;
        let Some(row) = row else {
            return Ok(None);
        };
        let summary = summary(&row)?;
        let map = row
            .try_get::<_, Option<String>>(14)?
            .map(|text| shared::mapfile::parse(&text))
            .transpose()
            .map_err(|e| DatabaseError::BadRow(format!("run {id}'s map: {e}")))?;
        let path = crate::history::sqlite::decode_path(&row.try_get::<_, String>(15)?)
            .map_err(|e| DatabaseError::BadRow(format!("run {id}'s path: {e}")))?;
        Ok(Some(RunDetail { summary, map, path }))
    }

    async fn run_events_now(&self, id: i64) -> Result<Vec<HistoryEvent>, DatabaseError> {
        let db = self.connection().await?;
        let rows = db
            .client
            .query(
                "SELECT e.id, e.robot, e.wall_ms, e.wall_offset, e.gateway_ms, e.warning,
                    e.text, r.id
                 FROM runs r JOIN events e ON e.robot = r.robot AND e.origin = r.origin
                    AND e.gateway_run = r.gateway_id
                 WHERE r.id = $1 ORDER BY e.gateway_id",
                &[&id],
            )
            .await?;
        rows.iter().map(event).collect()
    }

    async fn events_now(&self, filter: &Filter) -> Result<EventsPage, DatabaseError> {
        let db = self.connection().await?;
        let select = "SELECT e.id, e.robot, e.wall_ms, e.wall_offset, e.gateway_ms, e.warning,
                e.text, (SELECT r.id FROM runs r WHERE r.robot = e.robot
                    AND r.origin = e.origin AND r.gateway_id = e.gateway_run) AS run_id
            FROM events e";
        let filter = Filter {
            outcome: None,
            ..filter.clone()
        };
        let sql = page_sql(select, "events", "wall_ms", &filter);
        let limit = i64::from(filter.limit) + 1;
        let rows = db.client.query(&sql, &page_params(&filter, &limit)).await?;
        let events = rows.iter().map(event).collect::<Result<Vec<_>, _>>()?;
        let (events, next_before) = page(events, filter.limit, |e| e.id);
        Ok(EventsPage {
            events,
            next_before,
        })
    }
}

fn summary(row: &tokio_postgres::Row) -> Result<RunSummary, DatabaseError> {
    let ended_ms: Option<i64> = row.try_get(5)?;
    let ended_offset: Option<i32> = row.try_get(6)?;
    Ok(RunSummary {
        id: row.try_get(0)?,
        robot: Some(row.try_get(1)?),
        started_by: row.try_get(2)?,
        started_at: rfc3339(row.try_get(3)?, row.try_get(4)?),
        ended_at: ended_ms.map(|ms| rfc3339(ms, ended_offset.unwrap_or(0))),
        outcome: row.try_get(7)?,
        reason: row.try_get(8)?,
        actions: count(row.try_get(9)?),
        bumps: count(row.try_get(10)?),
        tiles_cleaned: u32::try_from(row.try_get::<_, i32>(11)?).unwrap_or(0),
        tiles_reachable: u32::try_from(row.try_get::<_, i32>(12)?).unwrap_or(0),
        duration_ms: row.try_get::<_, Option<i64>>(13)?.map(count),
    })
}

fn event(row: &tokio_postgres::Row) -> Result<HistoryEvent, DatabaseError> {
    let wall_ms: i64 = row.try_get(2)?;
    let warning: bool = row.try_get(5)?;
    Ok(HistoryEvent {
        id: row.try_get(0)?,
        robot: Some(row.try_get(1)?),
        at: rfc3339(wall_ms, row.try_get(3)?),
        run: row.try_get(7)?,
        entry: LogEntry {
            at_ms: count(row.try_get(4)?),
            wall_ms: count(wall_ms),
            level: if warning { Level::Warning } else { Level::Info },
            text: row.try_get(6)?,
        },
    })
}

/// The parameters of [`page_sql`]'s query for `filter`, in its order, ending with `limit`.
fn page_params<'a>(
    filter: &'a Filter,
    limit: &'a i64,
) -> Vec<&'a (dyn tokio_postgres::types::ToSql + Sync)> {
    let mut params: Vec<&(dyn tokio_postgres::types::ToSql + Sync)> = Vec::new();
    if let Some(before) = &filter.before {
        params.push(before);
    }
    if let Some(robot) = &filter.robot {
        params.push(robot);
    }
    if let Some(outcome) = &filter.outcome {
        params.push(outcome);
    }
    params.push(limit);
    params
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_page_asks_only_for_the_conditions_given_in_parameter_order() {
        let all = Filter {
            limit: 50,
            ..Filter::default()
        };
        assert_eq!(
            page_sql("SELECT id FROM runs", "runs", "started_ms", &all),
            "SELECT id FROM runs  ORDER BY started_ms DESC, id DESC LIMIT $1"
        );
        let narrow = Filter {
            before: Some(7),
            limit: 50,
            robot: Some("kitchen".into()),
            outcome: Some("completed".into()),
        };
        assert_eq!(
            page_sql("SELECT id FROM runs", "runs", "started_ms", &narrow),
            "SELECT id FROM runs WHERE (started_ms, id) < (SELECT started_ms, id FROM runs \
             WHERE id = $1) AND robot = $2 AND outcome = $3 ORDER BY started_ms DESC, id DESC \
             LIMIT $4"
        );
    }
}
