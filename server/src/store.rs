//! Durable state of the server: jobs (posted sequences), their trajectories and the camera
//! array, in one SQLite file in the data directory.
//!
//! Every change is one transaction, so a reader never sees half a result: a job is `done`
//! exactly when its trajectory row exists. The database runs in WAL mode with full sync:
//! after a crash or `kill -9` it holds every committed job; [`Store::requeue_interrupted`]
//! puts the jobs that were running back in the queue.

use rusqlite::{Connection, OptionalExtension, params};
use std::path::Path;
use thiserror::Error;

/// A storage failure.
#[derive(Debug, Error)]
pub enum StoreError {
    /// SQLite failed.
    #[error("database: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// No job with that id.
    #[error("no sequence job {0:?}")]
    NoSuchJob(String),
    /// The data folder was written by a newer ispace.
    #[error(
        "the database has schema version {found}, this ispace reads up to {supported}: \
         it was written by a newer release; run that release or a newer one"
    )]
    NewerSchema {
        /// The database's version.
        found: i64,
        /// The newest this binary knows.
        supported: i64,
    },
}

/// A job's life cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    /// Waiting for a worker.
    Queued,
    /// Being processed.
    Running,
    /// Finished; the trajectory is stored.
    Done,
    /// Finished with an error.
    Failed,
}

impl JobState {
    pub(crate) fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Done => "done",
            Self::Failed => "failed",
        }
    }

    fn parse(text: &str) -> Self {
        match text {
            "running" => Self::Running,
            "done" => Self::Done,
            "failed" => Self::Failed,
            _ => Self::Queued,
        }
    }
}

/// One job as stored (and served by `GET /sequences/{id}`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct JobRecord {
    /// Id.
    pub id: String,
    /// State.
    pub state: JobState,
    /// Frame-sets processed.
    pub frames_done: u64,
    /// Frame-sets in the sequence (0 until known).
    pub frames_total: u64,
    /// Why it failed.
    pub error: Option<String>,
    /// When it was posted (ns since the Unix epoch).
    pub created_ns: u64,
    /// Result summary (errors against ground truth, timings) once done.
    pub summary: Option<serde_json::Value>,
}

/// How a posted recording is run (`POST /sequences`'s query).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JobOptions {
    /// What the frames are: `frames` or `masks`.
    pub input: String,
    /// The recording shows the empty room up to this time (ns).
    pub empty_until_ns: Option<u64>,
    /// The archive's top-level folder holding an empty-room clip to learn the background from.
    pub background: Option<String>,
}

impl Default for JobOptions {
    fn default() -> Self {
        Self { input: "frames".to_owned(), empty_until_ns: None, background: None }
    }
}

/// The database.
pub struct Store {
    conn: Connection,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    state TEXT NOT NULL,
    frames_done INTEGER NOT NULL DEFAULT 0,
    frames_total INTEGER NOT NULL DEFAULT 0,
    error TEXT,
    created_ns INTEGER NOT NULL,
    summary TEXT
);
CREATE TABLE IF NOT EXISTS trajectories (
    job_id TEXT PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE,
    json TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS cameras (
    singleton INTEGER PRIMARY KEY CHECK (singleton = 1),
    json TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS manipulators (
    id TEXT PRIMARY KEY,
    json TEXT NOT NULL
);
";

/// Forward migrations, in order: entry `k` takes a database at schema version `k` to `k + 1`
/// (`PRAGMA user_version`). Version 0 is the unversioned schema above as first released.
const MIGRATIONS: &[&str] = &[
    // 1: how often a job was started, so that one that kills the process is not re-run forever.
    "ALTER TABLE jobs ADD COLUMN attempts INTEGER NOT NULL DEFAULT 0;",
    // 2: what the posted frames are (`frames`, or `masks` from another segmenter).
    "ALTER TABLE jobs ADD COLUMN input TEXT NOT NULL DEFAULT 'frames';",
    // 3: how the background is learnt: the empty room up to a time, or an empty-room clip
    // posted in the same archive.
    "ALTER TABLE jobs ADD COLUMN empty_until_ns INTEGER; ALTER TABLE jobs ADD COLUMN background TEXT;",
    // 4: robots that carry their own camera: each one's camera and landmark map.
    "CREATE TABLE IF NOT EXISTS onboard (id TEXT PRIMARY KEY, json TEXT NOT NULL);",
];

/// The schema version this binary writes.
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

/// Starts a job gets before a restart no longer re-runs it: one interruption (a reboot, a
/// `kill -9`) is forgiven, a second one in the same job is taken as the job's own doing.
pub const MAX_JOB_ATTEMPTS: i64 = 2;

impl Store {
    /// Opens (creating when needed) the database at `path`, migrating an older schema forward.
    /// A database written by a newer binary is refused.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let mut conn = Connection::open(path)?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        let version: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
        if version > SCHEMA_VERSION {
            return Err(StoreError::NewerSchema { found: version, supported: SCHEMA_VERSION });
        }
        let tx = conn.transaction()?;
        tx.execute_batch(SCHEMA)?;
        for migration in &MIGRATIONS[version.max(0) as usize..] {
            tx.execute_batch(migration)?;
        }
        tx.pragma_update(None, "user_version", SCHEMA_VERSION)?;
        tx.commit()?;
        Ok(Self { conn })
    }

    /// Records a new queued job of camera frames.
    pub fn insert_job(&self, id: &str, created_ns: u64) -> Result<(), StoreError> {
        self.insert_job_with(id, created_ns, &JobOptions::default())
    }

    /// Records a new queued job run with `options`.
    pub fn insert_job_with(&self, id: &str, created_ns: u64, options: &JobOptions) -> Result<(), StoreError> {
        // SQLite integers are signed: a time past 2262 is as good as "for ever".
        let empty_until = options.empty_until_ns.map(|t| i64::try_from(t).unwrap_or(i64::MAX));
        self.conn.execute(
            "INSERT INTO jobs (id, state, created_ns, input, empty_until_ns, background) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![id, JobState::Queued.as_str(), created_ns as i64, options.input, empty_until, options.background],
        )?;
        Ok(())
    }

    /// How a job is to be run.
    pub fn job_options(&self, id: &str) -> Result<JobOptions, StoreError> {
        self.conn
            .query_row("SELECT input, empty_until_ns, background FROM jobs WHERE id = ?1", params![id], |r| {
                let empty_until: Option<i64> = r.get(1)?;
                Ok(JobOptions {
                    input: r.get(0)?,
                    empty_until_ns: empty_until.and_then(|t| u64::try_from(t).ok()),
                    background: r.get(2)?,
                })
            })
            .optional()?
            .ok_or_else(|| StoreError::NoSuchJob(id.to_owned()))
    }

    /// Marks a job running with its frame count.
    pub fn set_running(&self, id: &str, frames_total: u64) -> Result<(), StoreError> {
        self.update(
            id,
            "UPDATE jobs SET state = ?2, frames_done = 0, frames_total = ?3, error = NULL, attempts = attempts + 1 \
             WHERE id = ?1",
            params![id, JobState::Running.as_str(), frames_total as i64],
        )
    }

    /// Records progress.
    pub fn set_progress(&self, id: &str, frames_done: u64) -> Result<(), StoreError> {
        self.update(id, "UPDATE jobs SET frames_done = ?2 WHERE id = ?1", params![id, frames_done as i64])
    }

    /// Stores the trajectory and marks the job done, in one transaction.
    pub fn finish(&mut self, id: &str, trajectory_json: &str, summary: &serde_json::Value) -> Result<(), StoreError> {
        let tx = self.conn.transaction()?;
        tx.execute("INSERT OR REPLACE INTO trajectories (job_id, json) VALUES (?1, ?2)", params![id, trajectory_json])?;
        let changed = tx.execute(
            "UPDATE jobs SET state = ?2, frames_done = frames_total, summary = ?3 WHERE id = ?1",
            params![id, JobState::Done.as_str(), summary.to_string()],
        )?;
        if changed == 0 {
            return Err(StoreError::NoSuchJob(id.to_owned()));
        }
        tx.commit()?;
        Ok(())
    }

    /// Marks a job failed.
    pub fn fail(&self, id: &str, error: &str) -> Result<(), StoreError> {
        self.update(
            id,
            "UPDATE jobs SET state = ?2, error = ?3 WHERE id = ?1",
            params![id, JobState::Failed.as_str(), error],
        )
    }

    fn update(&self, id: &str, sql: &str, params: impl rusqlite::Params) -> Result<(), StoreError> {
        if self.conn.execute(sql, params)? == 0 { Err(StoreError::NoSuchJob(id.to_owned())) } else { Ok(()) }
    }

    /// One job.
    pub fn job(&self, id: &str) -> Result<Option<JobRecord>, StoreError> {
        Ok(self
            .conn
            .query_row(
                "SELECT id, state, frames_done, frames_total, error, created_ns, summary FROM jobs WHERE id = ?1",
                params![id],
                row_to_job,
            )
            .optional()?)
    }

    /// Every job, oldest first.
    pub fn jobs(&self) -> Result<Vec<JobRecord>, StoreError> {
        let mut statement = self.conn.prepare(
            "SELECT id, state, frames_done, frames_total, error, created_ns, summary FROM jobs ORDER BY created_ns, id",
        )?;
        let rows = statement.query_map([], row_to_job)?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Deletes a job and its trajectory; false when there was none.
    pub fn delete_job(&self, id: &str) -> Result<bool, StoreError> {
        Ok(self.conn.execute("DELETE FROM jobs WHERE id = ?1", params![id])? > 0)
    }

    /// A finished job's trajectory JSON.
    pub fn trajectory(&self, id: &str) -> Result<Option<String>, StoreError> {
        Ok(self
            .conn
            .query_row("SELECT json FROM trajectories WHERE job_id = ?1", params![id], |r| r.get(0))
            .optional()?)
    }

    /// After a restart: jobs left running go back to the queue, unless they were already
    /// started [`MAX_JOB_ATTEMPTS`] times (such a job takes the process down with it: it
    /// fails with that reason instead). Returns every queued job, oldest first.
    pub fn requeue_interrupted(&self) -> Result<Vec<String>, StoreError> {
        self.conn.execute(
            "UPDATE jobs SET state = ?1, error = ?2 WHERE state = ?3 AND attempts >= ?4",
            params![
                JobState::Failed.as_str(),
                format!(
                    "the server stopped {MAX_JOB_ATTEMPTS} times while processing this sequence; \
                     it is not run again (post it anew to retry)"
                ),
                JobState::Running.as_str(),
                MAX_JOB_ATTEMPTS
            ],
        )?;
        self.conn.execute(
            "UPDATE jobs SET state = ?1, frames_done = 0 WHERE state = ?2",
            params![JobState::Queued.as_str(), JobState::Running.as_str()],
        )?;
        let mut statement = self.conn.prepare("SELECT id FROM jobs WHERE state = ?1 ORDER BY created_ns, id")?;
        let rows = statement.query_map(params![JobState::Queued.as_str()], |r| r.get(0))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Stores the camera array (JSON).
    pub fn put_cameras(&self, json: &str) -> Result<(), StoreError> {
        self.conn.execute("INSERT OR REPLACE INTO cameras (singleton, json) VALUES (1, ?1)", params![json])?;
        Ok(())
    }

    /// The stored camera array (JSON).
    pub fn cameras(&self) -> Result<Option<String>, StoreError> {
        Ok(self.conn.query_row("SELECT json FROM cameras WHERE singleton = 1", [], |r| r.get(0)).optional()?)
    }

    /// Stores a manipulator's setup (JSON), replacing an earlier one of the same id.
    pub fn put_manipulator(&self, id: &str, json: &str) -> Result<(), StoreError> {
        self.conn.execute("INSERT OR REPLACE INTO manipulators (id, json) VALUES (?1, ?2)", params![id, json])?;
        Ok(())
    }

    /// Forgets a manipulator; whether it was there.
    pub fn delete_manipulator(&self, id: &str) -> Result<bool, StoreError> {
        Ok(self.conn.execute("DELETE FROM manipulators WHERE id = ?1", params![id])? > 0)
    }

    /// Forgets an onboard robot; whether it was there.
    pub fn delete_onboard(&self, id: &str) -> Result<bool, StoreError> {
        Ok(self.conn.execute("DELETE FROM onboard WHERE id = ?1", params![id])? > 0)
    }

    /// Stores (or replaces) an onboard robot's camera and landmark map.
    pub fn put_onboard(&self, id: &str, json: &str) -> Result<(), StoreError> {
        self.conn.execute("INSERT OR REPLACE INTO onboard (id, json) VALUES (?1, ?2)", params![id, json])?;
        Ok(())
    }

    /// Every stored onboard robot's setup, by id.
    pub fn onboard(&self) -> Result<Vec<(String, String)>, StoreError> {
        let mut statement = self.conn.prepare("SELECT id, json FROM onboard ORDER BY id")?;
        let rows = statement.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    /// Every stored manipulator setup, by id.
    pub fn manipulators(&self) -> Result<Vec<(String, String)>, StoreError> {
        let mut statement = self.conn.prepare("SELECT id, json FROM manipulators ORDER BY id")?;
        let rows = statement.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }
}

fn row_to_job(row: &rusqlite::Row<'_>) -> rusqlite::Result<JobRecord> {
    let state: String = row.get(1)?;
    let summary: Option<String> = row.get(6)?;
    Ok(JobRecord {
        id: row.get(0)?,
        state: JobState::parse(&state),
        frames_done: row.get::<_, i64>(2)?.max(0) as u64,
        frames_total: row.get::<_, i64>(3)?.max(0) as u64,
        error: row.get(4)?,
        created_ns: row.get::<_, i64>(5)?.max(0) as u64,
        summary: summary.and_then(|s| serde_json::from_str(&s).ok()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_job_goes_from_queued_to_done_and_survives_reopening() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ispace.db");
        {
            let mut store = Store::open(&path).unwrap();
            store.insert_job("a", 1).unwrap();
            store.insert_job("b", 2).unwrap();
            store.set_running("a", 10).unwrap();
            store.set_progress("a", 4).unwrap();
            assert_eq!(store.job("a").unwrap().unwrap().frames_done, 4);
            store.finish("a", "{\"frames\": []}", &serde_json::json!({"frames": 10})).unwrap();
            store.set_running("b", 5).unwrap();
            assert!(matches!(store.set_progress("zzz", 1), Err(StoreError::NoSuchJob(_))));
        }
        // "Crash" with b running: reopening requeues it and keeps a's result.
        let store = Store::open(&path).unwrap();
        assert_eq!(store.requeue_interrupted().unwrap(), vec!["b".to_owned()]);
        let a = store.job("a").unwrap().unwrap();
        assert_eq!(a.state, JobState::Done);
        assert_eq!(a.frames_done, 10);
        assert_eq!(store.trajectory("a").unwrap().unwrap(), "{\"frames\": []}");
        assert!(store.trajectory("b").unwrap().is_none());
        assert!(store.delete_job("a").unwrap());
        assert!(store.trajectory("a").unwrap().is_none());
        assert!(!store.delete_job("a").unwrap());
    }

    #[test]
    fn a_job_that_keeps_stopping_the_server_is_not_rerun() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ispace.db");
        {
            let store = Store::open(&path).unwrap();
            store.insert_job("crash", 1).unwrap();
            store.set_running("crash", 10).unwrap();
        }
        // First restart: forgiven, queued again.
        {
            let store = Store::open(&path).unwrap();
            assert_eq!(store.requeue_interrupted().unwrap(), vec!["crash".to_owned()]);
            store.set_running("crash", 10).unwrap();
        }
        // Second restart with the same job running: failed, with the reason.
        let store = Store::open(&path).unwrap();
        assert!(store.requeue_interrupted().unwrap().is_empty());
        let job = store.job("crash").unwrap().unwrap();
        assert_eq!(job.state, JobState::Failed);
        assert!(job.error.unwrap().contains("not run again"));
    }

    /// The schema as the first release wrote it (no version, no attempts column).
    const VERSION_0: &str = "
        CREATE TABLE jobs (id TEXT PRIMARY KEY, state TEXT NOT NULL,
            frames_done INTEGER NOT NULL DEFAULT 0, frames_total INTEGER NOT NULL DEFAULT 0,
            error TEXT, created_ns INTEGER NOT NULL, summary TEXT);
        CREATE TABLE trajectories (job_id TEXT PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE,
            json TEXT NOT NULL);
        CREATE TABLE cameras (singleton INTEGER PRIMARY KEY CHECK (singleton = 1), json TEXT NOT NULL);
        CREATE TABLE manipulators (id TEXT PRIMARY KEY, json TEXT NOT NULL);
        INSERT INTO jobs (id, state, frames_done, frames_total, created_ns, summary)
            VALUES ('old', 'done', 5, 5, 7, '{\"frame_sets\": 5}');
        INSERT INTO trajectories VALUES ('old', '{\"frames\": []}');
        INSERT INTO jobs (id, state, created_ns) VALUES ('waiting', 'running', 8);
    ";

    /// The previous release's schema (version 3, before onboard robots) opens in this one,
    /// keeping its jobs, cameras and arms, and gains the onboard table.
    #[test]
    fn the_previous_releases_database_opens() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ispace.db");
        {
            let conn = Connection::open(&path).unwrap();
            conn.execute_batch(VERSION_0).unwrap();
            for migration in &MIGRATIONS[..3] {
                conn.execute_batch(migration).unwrap();
            }
            conn.execute_batch(
                "INSERT INTO cameras VALUES (1, '{\"cameras\": []}'); INSERT INTO manipulators VALUES ('arm', '{}');",
            )
            .unwrap();
            conn.pragma_update(None, "user_version", 3).unwrap();
        }
        let store = Store::open(&path).unwrap();
        assert_eq!(store.job("old").unwrap().unwrap().state, JobState::Done);
        assert_eq!(store.cameras().unwrap().as_deref(), Some("{\"cameras\": []}"));
        assert_eq!(store.manipulators().unwrap().len(), 1);
        assert!(store.onboard().unwrap().is_empty());
        store.put_onboard("scout", "{}").unwrap();
        assert_eq!(store.onboard().unwrap(), vec![("scout".to_owned(), "{}".to_owned())]);
    }

    #[test]
    fn an_older_database_is_migrated_and_a_newer_one_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ispace.db");
        Connection::open(&path).unwrap().execute_batch(VERSION_0).unwrap();
        let store = Store::open(&path).unwrap();
        assert_eq!(store.job("old").unwrap().unwrap().state, JobState::Done);
        assert_eq!(store.trajectory("old").unwrap().unwrap(), "{\"frames\": []}");
        // The interrupted job of the old release is re-run once (its attempts start at 0).
        assert_eq!(store.requeue_interrupted().unwrap(), vec!["waiting".to_owned()]);
        drop(store);
        let version: i64 =
            Connection::open(&path).unwrap().pragma_query_value(None, "user_version", |r| r.get(0)).unwrap();
        assert_eq!(version, SCHEMA_VERSION);
        Connection::open(&path).unwrap().pragma_update(None, "user_version", SCHEMA_VERSION + 1).unwrap();
        let error = Store::open(&path).err().unwrap();
        assert!(matches!(error, StoreError::NewerSchema { .. }), "{error}");
        assert!(error.to_string().contains("newer release"));
    }
}
