//! The server's embedded store (redb): every job's record, the inputs it was built from and the
//! captures uploaded for it, so that a killed server restarts where it stopped. A message is
//! acknowledged (acted on, counted, listed in `JobStatus`) only after its transaction commits.
//!
//! Tables: `records` job → [`StoredRecord`]; `inputs` `{job}/{name}` → encoded message
//! (`carving`, `reachability`, `plan`); `captures` `{job}/{sequence:08}` → [`StoredCapture`];
//! `meta` `next_job` → counter, `server_nonce` → this store's random server id. Values are postcard; ids are valid key chunks, so `/` never
//! occurs inside one and prefix scans are exact.

use std::path::Path;

use protocol::messages::{PosedCapture, WirePose};
use redb::{ReadableDatabase, ReadableTable, ReadableTableMetadata, TableDefinition};
use serde::{Deserialize, Serialize};

use protocol::monitoring::JobRecord;

const RECORDS: TableDefinition<&str, &[u8]> = TableDefinition::new("records");
const INPUTS: TableDefinition<&str, &[u8]> = TableDefinition::new("inputs");
const CAPTURES: TableDefinition<&str, &[u8]> = TableDefinition::new("captures");
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");

/// The store's page cache.
const CACHE_BYTES: usize = 32 << 20;

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database failed.
    #[error("store: {0}")]
    Db(#[from] redb::Error),
    /// A stored value does not decode (written by another version, or damaged).
    #[error("store: value of {key} does not decode: {reason}")]
    Corrupt {
        /// Key.
        key: String,
        /// Decoder message.
        reason: String,
    },
}

fn db<E: Into<redb::Error>>(e: E) -> StoreError {
    StoreError::Db(e.into())
}

/// A job's small, often rewritten part.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StoredRecord {
    /// What monitoring shows.
    pub record: JobRecord,
    /// The robot's base pose (the carving region follows from it).
    pub world_from_base: WirePose,
    /// Milliseconds since the Unix epoch when the job was created.
    pub created_unix_ms: u64,
}

/// One uploaded capture.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StoredCapture {
    /// Candidate index.
    pub view: u32,
    /// The capture.
    pub capture: PosedCapture,
}

/// A job's inputs: (name, encoded message) pairs.
pub type Inputs = Vec<(String, Vec<u8>)>;

/// A job as loaded at start-up.
#[derive(Debug)]
pub struct LoadedJob {
    /// Record.
    pub record: StoredRecord,
    /// Inputs by name.
    pub inputs: Inputs,
    /// Captures by sequence, ascending (only for unfinished jobs: a finished job's captures
    /// stay on disk and in its dataset archive).
    pub captures: Vec<(u32, StoredCapture)>,
    /// Sequences of all stored captures, ascending.
    pub sequences: Vec<u32>,
}

pub use protocol::monitoring::StoreStats;

/// The open store.
pub struct Store {
    db: redb::Database,
    path: std::path::PathBuf,
}

fn encode<T: Serialize>(value: &T) -> Vec<u8> {
    // Serialising plain structs of owned data into a Vec cannot fail.
    postcard::to_stdvec(value).unwrap_or_default()
}

fn decode<T: for<'de> Deserialize<'de>>(key: &str, bytes: &[u8]) -> Result<T, StoreError> {
    postcard::from_bytes(bytes).map_err(|e| StoreError::Corrupt {
        key: key.to_string(),
        reason: e.to_string(),
    })
}

/// A random number for ids: std's per-process random hasher keys mixed with the clock, enough
/// entropy for a site's server ids and store epochs.
fn random_u64() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    h.finish()
}

impl Store {
    /// Opens (or creates) `dir/osvp.redb`.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir).map_err(|e| db(redb::StorageError::Io(e)))?;
        // redb caches up to 1 GiB of pages by default; captures are written once and read
        // back only on recovery, so a small cache keeps the server's memory flat.
        let database = redb::Builder::new()
            .set_cache_size(CACHE_BYTES)
            .create(dir.join("osvp.redb"))
            .map_err(db)?;
        let tx = database.begin_write().map_err(db)?;
        tx.open_table(RECORDS).map_err(db)?;
        tx.open_table(INPUTS).map_err(db)?;
        tx.open_table(CAPTURES).map_err(db)?;
        tx.open_table(META).map_err(db)?;
        tx.commit().map_err(db)?;
        Ok(Self {
            db: database,
            path: dir.join("osvp.redb"),
        })
    }

    /// Creates a job: takes the next job number and stores the record, in one transaction.
    pub fn create_job(
        &self,
        make: impl FnOnce(&str, u64) -> StoredRecord,
    ) -> Result<StoredRecord, StoreError> {
        let tx = self.db.begin_write().map_err(db)?;
        let record = {
            let mut meta = tx.open_table(META).map_err(db)?;
            let stored = meta.get("epoch").map_err(db)?.map(|v| v.value());
            let epoch = match stored {
                Some(e) => e,
                None => {
                    let e = random_u64();
                    meta.insert("epoch", e).map_err(db)?;
                    e
                }
            };
            let next = meta.get("next_job").map_err(db)?.map_or(1, |v| v.value());
            meta.insert("next_job", next + 1).map_err(db)?;
            let record = make(&format!("{:06x}", epoch & 0xff_ffff), next);
            let mut records = tx.open_table(RECORDS).map_err(db)?;
            records
                .insert(record.record.job.as_str(), encode(&record).as_slice())
                .map_err(db)?;
            record
        };
        tx.commit().map_err(db)?;
        Ok(record)
    }

    /// This store's server id (`s` + 8 hex digits), drawn once when the store is created and
    /// kept, so a restarted server keeps its id (and its robots' placement).
    pub fn server_id(&self) -> Result<String, StoreError> {
        let tx = self.db.begin_write().map_err(db)?;
        let nonce = {
            let mut meta = tx.open_table(META).map_err(db)?;
            let stored = meta.get("server_nonce").map_err(db)?.map(|v| v.value());
            match stored {
                Some(n) => n,
                None => {
                    let n = random_u64();
                    meta.insert("server_nonce", n).map_err(db)?;
                    n
                }
            }
        };
        tx.commit().map_err(db)?;
        Ok(format!("s{:08x}", nonce & 0xffff_ffff))
    }

    /// Stores a job handed over by its robot: record and inputs, replacing whatever this store
    /// held under that id (a job handed back keeps none of its old inputs or captures).
    pub fn adopt_job(
        &self,
        record: &StoredRecord,
        inputs: &[(String, Vec<u8>)],
    ) -> Result<(), StoreError> {
        let job = record.record.job.as_str();
        let prefix = format!("{job}/");
        let end = format!("{job}0"); // '0' follows '/' in ASCII: the end of the prefix range
        let tx = self.db.begin_write().map_err(db)?;
        {
            let mut table = tx.open_table(INPUTS).map_err(db)?;
            table
                .retain_in(prefix.as_str()..end.as_str(), |_, _| false)
                .map_err(db)?;
            for (name, bytes) in inputs {
                table
                    .insert(format!("{job}/{name}").as_str(), bytes.as_slice())
                    .map_err(db)?;
            }
            tx.open_table(CAPTURES)
                .map_err(db)?
                .retain_in(prefix.as_str()..end.as_str(), |_, _| false)
                .map_err(db)?;
            tx.open_table(RECORDS)
                .map_err(db)?
                .insert(job, encode(record).as_slice())
                .map_err(db)?;
        }
        tx.commit().map_err(db)
    }

    /// Rewrites a job's record.
    pub fn put_record(&self, record: &StoredRecord) -> Result<(), StoreError> {
        let tx = self.db.begin_write().map_err(db)?;
        tx.open_table(RECORDS)
            .map_err(db)?
            .insert(record.record.job.as_str(), encode(record).as_slice())
            .map_err(db)?;
        tx.commit().map_err(db)
    }

    /// Stores an input of a job (and, in the same transaction, its record).
    pub fn put_input(
        &self,
        record: &StoredRecord,
        name: &str,
        bytes: &[u8],
    ) -> Result<(), StoreError> {
        let tx = self.db.begin_write().map_err(db)?;
        tx.open_table(INPUTS)
            .map_err(db)?
            .insert(format!("{}/{name}", record.record.job).as_str(), bytes)
            .map_err(db)?;
        tx.open_table(RECORDS)
            .map_err(db)?
            .insert(record.record.job.as_str(), encode(record).as_slice())
            .map_err(db)?;
        tx.commit().map_err(db)
    }

    /// Stores a capture; returns `false` (and writes nothing) when that sequence is already
    /// stored, so a re-sent capture is never counted twice.
    pub fn put_capture(
        &self,
        job: &str,
        sequence: u32,
        capture: &StoredCapture,
    ) -> Result<bool, StoreError> {
        let key = format!("{job}/{sequence:08}");
        let tx = self.db.begin_write().map_err(db)?;
        let fresh = {
            let mut table = tx.open_table(CAPTURES).map_err(db)?;
            if table.get(key.as_str()).map_err(db)?.is_some() {
                false
            } else {
                table
                    .insert(key.as_str(), encode(capture).as_slice())
                    .map_err(db)?;
                true
            }
        };
        if fresh {
            tx.commit().map_err(db)?;
        } else {
            tx.abort().map_err(db)?;
        }
        Ok(fresh)
    }

    /// Deletes a job's inputs and captures (its record stays).
    pub fn delete_payloads(&self, job: &str) -> Result<(), StoreError> {
        let prefix = format!("{job}/");
        let end = format!("{job}0");
        let tx = self.db.begin_write().map_err(db)?;
        tx.open_table(INPUTS)
            .map_err(db)?
            .retain_in(prefix.as_str()..end.as_str(), |_, _| false)
            .map_err(db)?;
        tx.open_table(CAPTURES)
            .map_err(db)?
            .retain_in(prefix.as_str()..end.as_str(), |_, _| false)
            .map_err(db)?;
        tx.commit().map_err(db)
    }

    /// Deletes a job entirely (record, inputs, captures).
    pub fn delete_job(&self, job: &str) -> Result<(), StoreError> {
        self.delete_payloads(job)?;
        let tx = self.db.begin_write().map_err(db)?;
        tx.open_table(RECORDS)
            .map_err(db)?
            .remove(job)
            .map_err(db)?;
        tx.commit().map_err(db)
    }

    /// One job's record.
    pub fn get_record(&self, job: &str) -> Result<Option<StoredRecord>, StoreError> {
        let tx = self.db.begin_read().map_err(db)?;
        let records = tx.open_table(RECORDS).map_err(db)?;
        let value = records.get(job).map_err(db)?;
        value.map(|v| decode(job, v.value())).transpose()
    }

    /// Finished jobs' records created before `before_unix_ms`.
    pub fn finished_before(&self, before_unix_ms: u64) -> Result<Vec<String>, StoreError> {
        let tx = self.db.begin_read().map_err(db)?;
        let records = tx.open_table(RECORDS).map_err(db)?;
        let mut old = Vec::new();
        for entry in records.iter().map_err(db)? {
            let (key, value) = entry.map_err(db)?;
            let record: StoredRecord = decode(key.value(), value.value())?;
            let finished = matches!(
                record.record.stage,
                protocol::messages::JobStage::Done
                    | protocol::messages::JobStage::Failed
                    | protocol::messages::JobStage::Cancelled
                    | protocol::messages::JobStage::HandedOver
            );
            if finished && record.created_unix_ms < before_unix_ms {
                old.push(key.value().to_string());
            }
        }
        Ok(old)
    }

    /// Entries per table and file size (for monitoring and the soak).
    pub fn counts(&self) -> Result<StoreStats, StoreError> {
        let tx = self.db.begin_read().map_err(db)?;
        let len = |t: TableDefinition<&str, &[u8]>| -> Result<u64, StoreError> {
            tx.open_table(t).map_err(db)?.len().map_err(db)
        };
        Ok(StoreStats {
            records: len(RECORDS)?,
            inputs: len(INPUTS)?,
            captures: len(CAPTURES)?,
            file_bytes: std::fs::metadata(&self.path).map_or(0, |m| m.len()),
        })
    }

    /// Gives freed pages back to the file system.
    pub fn compact(&mut self) -> Result<bool, StoreError> {
        self.db.compact().map_err(db)
    }

    /// Every stored job with its inputs and captures.
    pub fn load(&self) -> Result<Vec<LoadedJob>, StoreError> {
        let tx = self.db.begin_read().map_err(db)?;
        let records = tx.open_table(RECORDS).map_err(db)?;
        let inputs = tx.open_table(INPUTS).map_err(db)?;
        let captures = tx.open_table(CAPTURES).map_err(db)?;
        let mut jobs = Vec::new();
        for entry in records.iter().map_err(db)? {
            let (key, value) = entry.map_err(db)?;
            let record: StoredRecord = decode(key.value(), value.value())?;
            let (from, to) = (format!("{}/", key.value()), format!("{}0", key.value()));
            let mut job_inputs = Vec::new();
            for entry in inputs.range(from.as_str()..to.as_str()).map_err(db)? {
                let (k, v) = entry.map_err(db)?;
                let name = k.value()[from.len()..].to_string();
                job_inputs.push((name, v.value().to_vec()));
            }
            let finished = matches!(
                record.record.stage,
                protocol::messages::JobStage::Done
                    | protocol::messages::JobStage::Failed
                    | protocol::messages::JobStage::Cancelled
                    | protocol::messages::JobStage::HandedOver
            );
            let mut job_captures = Vec::new();
            let mut sequences = Vec::new();
            for entry in captures.range(from.as_str()..to.as_str()).map_err(db)? {
                let (k, v) = entry.map_err(db)?;
                let sequence =
                    k.value()[from.len()..]
                        .parse::<u32>()
                        .map_err(|e| StoreError::Corrupt {
                            key: k.value().to_string(),
                            reason: e.to_string(),
                        })?;
                sequences.push(sequence);
                if !finished {
                    job_captures.push((sequence, decode(k.value(), v.value())?));
                }
            }
            if finished {
                job_inputs.clear();
            }
            jobs.push(LoadedJob {
                record,
                inputs: job_inputs,
                captures: job_captures,
                sequences,
            });
        }
        Ok(jobs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::messages::WireImage;

    fn record(job: &str) -> StoredRecord {
        StoredRecord {
            record: JobRecord::new(job, "r1"),
            world_from_base: WirePose::from(&nalgebra::Isometry3::identity()),
            created_unix_ms: 0,
        }
    }

    fn capture() -> StoredCapture {
        StoredCapture {
            view: 3,
            capture: PosedCapture {
                intrinsics: protocol::Intrinsics::default().scaled_to(2, 2),
                world_from_camera: WirePose::from(&nalgebra::Isometry3::identity()),
                image: WireImage::rgb(&protocol::RgbImage::new(2, 2)),
                mask: None,
            },
        }
    }

    #[test]
    fn jobs_inputs_and_captures_survive_reopening_and_ids_never_repeat() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let store = Store::open(dir.path()).expect("opens");
            let a = store
                .create_job(|_, n| record(&format!("job-{n:06}")))
                .expect("creates");
            assert_eq!(a.record.job, "job-000001");
            store.put_input(&a, "carving", b"abc").expect("input");
            assert!(store.put_capture("job-000001", 1, &capture()).expect("put"));
            assert!(store.put_capture("job-000001", 0, &capture()).expect("put"));
            assert!(!store.put_capture("job-000001", 1, &capture()).expect("dup"));
        }
        let store = Store::open(dir.path()).expect("reopens");
        let b = store
            .create_job(|_, n| record(&format!("job-{n:06}")))
            .expect("creates");
        assert_eq!(b.record.job, "job-000002");
        let jobs = store.load().expect("loads");
        assert_eq!(jobs.len(), 2);
        let a = jobs
            .iter()
            .find(|j| j.record.record.job == "job-000001")
            .expect("job 1");
        assert_eq!(a.inputs, vec![("carving".to_string(), b"abc".to_vec())]);
        let seqs: Vec<u32> = a.captures.iter().map(|(s, _)| *s).collect();
        assert_eq!(seqs, vec![0, 1]);
        let b = jobs
            .iter()
            .find(|j| j.record.record.job == "job-000002")
            .expect("job 2");
        assert!(b.inputs.is_empty() && b.captures.is_empty());
    }

    #[test]
    fn the_server_id_is_kept_and_an_adopted_job_replaces_what_was_stored() {
        let dir = tempfile::tempdir().expect("tempdir");
        let id = {
            let store = Store::open(dir.path()).expect("opens");
            let id = store.server_id().expect("id");
            assert!(protocol::keys::valid_id(&id) && id.len() == 9, "{id}");
            let a = record("job-000007.s0");
            store.put_input(&a, "carving", b"old").expect("input");
            store.put_input(&a, "plan", b"old plan").expect("input");
            assert!(store
                .put_capture("job-000007.s0", 0, &capture())
                .expect("put"));
            // A neighbour whose id extends this one keeps its data.
            store
                .put_input(&record("job-000007.s01"), "carving", b"n")
                .expect("input");
            let inputs = vec![("carving".to_string(), b"new".to_vec())];
            store.adopt_job(&a, &inputs).expect("adopts");
            id
        };
        let store = Store::open(dir.path()).expect("reopens");
        assert_eq!(store.server_id().expect("id"), id);
        let jobs = store.load().expect("loads");
        let a = jobs
            .iter()
            .find(|j| j.record.record.job == "job-000007.s0")
            .expect("adopted");
        assert_eq!(a.inputs, vec![("carving".to_string(), b"new".to_vec())]);
        assert!(a.sequences.is_empty());
        let n = jobs
            .iter()
            .find(|j| j.record.record.job == "job-000007.s01")
            .expect("neighbour");
        assert_eq!(n.inputs.len(), 1);
    }
}
