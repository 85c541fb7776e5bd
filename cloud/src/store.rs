//! The motion library's durable store: demonstrations and every library version, in one redb
//! file.
//!
//! redb rather than SQLite: it is pure Rust (no C build, nothing to install), its transactions
//! are ACID with an fsync on commit by default, and the data is plain key → bytes, which a
//! relational schema would not improve. Values are the protocol's own encoding, so a stored
//! value is validated again when it is read back, under the store's own format number: the
//! wire's version changes with any message type, and a store written before must still open.

use std::path::Path;

use atmas_proto::msg::{Demonstration, GoalId, MotionLibrary};
use atmas_proto::wire;
use redb::{Database, ReadableDatabase, ReadableTable, ReadableTableMetadata, TableDefinition};

use crate::Error;

const DEMOS: TableDefinition<&str, &[u8]> = TableDefinition::new("demos");
const VERSIONS: TableDefinition<u64, &[u8]> = TableDefinition::new("versions");
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");
/// Demonstrations stored per goal, kept with them so an acknowledgement need not count.
const PER_GOAL: TableDefinition<u32, u64> = TableDefinition::new("per_goal");
/// The receipt each demonstration got when it was first stored (its goal's count then), so that
/// a retry after a lost reply is answered as the first attempt was, across restarts too.
const RECEIPTS: TableDefinition<&str, u64> = TableDefinition::new("receipts");
const CURRENT: &str = "current";
/// Rollbacks made so far: a learner's result is stored only if none came since it read the
/// demonstrations (see [`Store::add_learned`]).
const ROLLBACKS: &str = "rollbacks";
/// Format of the stored values: the postcard layout of demonstrations and libraries as of wire
/// version 2, which they have kept since. Bump it, with a migration, when either changes.
const STORE_FORMAT: u8 = 2;

fn store_error(e: impl Into<redb::Error>) -> Error {
    Error::Store(e.into().to_string())
}

/// One stored library version, as listed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VersionInfo {
    /// Version number.
    pub version: u64,
    /// When it was learned, Unix ns.
    pub created_ns: u64,
    /// Demonstrations it was learned from.
    pub demos: usize,
}

/// What storing one demonstration did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Added {
    /// Its receipt: demonstrations stored for its goal when it was first stored, itself
    /// included.
    pub stored_for_goal: u64,
    /// Whether it was stored now; `false` for a retry of one already stored with the same
    /// content, answered with the original receipt.
    pub new: bool,
    /// Rollbacks made up to its commit.
    pub rollbacks: u64,
}

/// What a learner reads, in one transaction.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Every stored demonstration, by id.
    pub demos: Vec<Demonstration>,
    /// The number a version learned from them gets.
    pub next_version: u64,
    /// Rollbacks made so far.
    pub rollbacks: u64,
}

/// The store.
#[derive(Debug)]
pub struct Store {
    db: Database,
}

impl Store {
    /// Opens (or creates) the store at `path`.
    pub fn open(path: &Path) -> Result<Self, Error> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| Error::Store(format!("{}: {e}", dir.display())))?;
        }
        let db =
            Database::create(path).map_err(|e| Error::Store(format!("{}: {e}", path.display())))?;
        let tx = db.begin_write().map_err(store_error)?;
        tx.open_table(DEMOS).map_err(store_error)?;
        tx.open_table(VERSIONS).map_err(store_error)?;
        tx.open_table(META).map_err(store_error)?;
        tx.open_table(PER_GOAL).map_err(store_error)?;
        tx.open_table(RECEIPTS).map_err(store_error)?;
        tx.commit().map_err(store_error)?;
        let store = Self { db };
        store.recount()?;
        Ok(store)
    }

    /// Rebuilds the per-goal counts if a store written before they existed lacks them.
    fn recount(&self) -> Result<(), Error> {
        let demos = self.demos()?;
        let tx = self.db.begin_write().map_err(store_error)?;
        {
            let mut per_goal = tx.open_table(PER_GOAL).map_err(store_error)?;
            if !per_goal.is_empty().map_err(store_error)? || demos.is_empty() {
                return Ok(());
            }
            let mut counts = std::collections::BTreeMap::<GoalId, u64>::new();
            for d in &demos {
                *counts.entry(d.goal).or_default() += 1;
            }
            for (goal, n) in counts {
                per_goal.insert(goal, n).map_err(store_error)?;
            }
        }
        tx.commit().map_err(store_error)
    }

    /// Stores `demo` durably and returns its receipt. An id already stored with the same
    /// content is a retry: nothing is written and the original receipt comes back. The same id
    /// with other content is refused.
    pub fn add_demo(&self, demo: &Demonstration) -> Result<Added, Error> {
        let bytes = wire::encode_as(STORE_FORMAT, demo)?;
        let tx = self.db.begin_write().map_err(store_error)?;
        let rollbacks = Self::rollbacks_in(&tx)?;
        {
            let demos = tx.open_table(DEMOS).map_err(store_error)?;
            if let Some(stored) = demos.get(demo.id.as_str()).map_err(store_error)? {
                if stored.value() != bytes.as_slice() {
                    return Err(Error::DuplicateDemo(demo.id.clone()));
                }
                let receipts = tx.open_table(RECEIPTS).map_err(store_error)?;
                let receipt = receipts.get(demo.id.as_str()).map_err(store_error)?;
                return match receipt {
                    Some(n) => Ok(Added {
                        stored_for_goal: n.value(),
                        new: false,
                        rollbacks,
                    }),
                    None => Err(Error::ReceiptUnknown(demo.id.clone())),
                };
            }
        }
        let count = Self::insert(&tx, std::slice::from_ref(demo))?;
        tx.commit().map_err(store_error)?;
        Ok(Added {
            stored_for_goal: count,
            new: true,
            rollbacks,
        })
    }

    /// Stores many demonstrations in one transaction (seeding); refuses any duplicate.
    pub fn add_demos(&self, batch: &[Demonstration]) -> Result<(), Error> {
        let tx = self.db.begin_write().map_err(store_error)?;
        Self::insert(&tx, batch)?;
        tx.commit().map_err(store_error)
    }

    /// Inserts `batch` in `tx`, keeping the per-goal counts and each one's receipt; returns the
    /// last one's goal count.
    fn insert(tx: &redb::WriteTransaction, batch: &[Demonstration]) -> Result<u64, Error> {
        let mut demos = tx.open_table(DEMOS).map_err(store_error)?;
        let mut per_goal = tx.open_table(PER_GOAL).map_err(store_error)?;
        let mut receipts = tx.open_table(RECEIPTS).map_err(store_error)?;
        let mut count = 0;
        for demo in batch {
            if demos.get(demo.id.as_str()).map_err(store_error)?.is_some() {
                return Err(Error::DuplicateDemo(demo.id.clone()));
            }
            demos
                .insert(
                    demo.id.as_str(),
                    wire::encode_as(STORE_FORMAT, demo)?.as_slice(),
                )
                .map_err(store_error)?;
            count = per_goal
                .get(demo.goal)
                .map_err(store_error)?
                .map_or(0, |v| v.value())
                .saturating_add(1);
            per_goal.insert(demo.goal, count).map_err(store_error)?;
            receipts
                .insert(demo.id.as_str(), count)
                .map_err(store_error)?;
        }
        Ok(count)
    }

    fn rollbacks_in(tx: &redb::WriteTransaction) -> Result<u64, Error> {
        let meta = tx.open_table(META).map_err(store_error)?;
        let value = meta.get(ROLLBACKS).map_err(store_error)?;
        Ok(value.map_or(0, |v| v.value()))
    }

    /// Rollbacks made so far.
    pub fn rollbacks(&self) -> Result<u64, Error> {
        let tx = self.db.begin_read().map_err(store_error)?;
        let meta = tx.open_table(META).map_err(store_error)?;
        let value = meta.get(ROLLBACKS).map_err(store_error)?;
        Ok(value.map_or(0, |v| v.value()))
    }

    /// What a learner needs, read in one transaction so that the rollback count matches the
    /// demonstrations.
    pub fn snapshot(&self) -> Result<Snapshot, Error> {
        let tx = self.db.begin_read().map_err(store_error)?;
        let demos = Self::read_demos(&tx)?;
        let versions = tx.open_table(VERSIONS).map_err(store_error)?;
        let last = versions
            .last()
            .map_err(store_error)?
            .map(|(k, _)| k.value());
        let meta = tx.open_table(META).map_err(store_error)?;
        let rollbacks = meta.get(ROLLBACKS).map_err(store_error)?;
        Ok(Snapshot {
            demos,
            next_version: last.map_or(1, |v| v.saturating_add(1)),
            rollbacks: rollbacks.map_or(0, |v| v.value()),
        })
    }

    /// Stores a learned `library` and makes it current, unless a rollback came after the
    /// learner's [`Snapshot`] (whose count is `rollbacks`): then nothing is written and the
    /// result is [`Error::Superseded`], so a rollback is never undone by learning that started
    /// before it. Checked and written in one transaction, and redb runs those one at a time.
    pub fn add_learned(&self, library: &MotionLibrary, rollbacks: u64) -> Result<(), Error> {
        let bytes = wire::encode_as(STORE_FORMAT, library)?;
        let tx = self.db.begin_write().map_err(store_error)?;
        if Self::rollbacks_in(&tx)? != rollbacks {
            return Err(Error::Superseded {
                version: library.version,
            });
        }
        Self::put_version(&tx, library, &bytes)?;
        tx.commit().map_err(store_error)
    }

    /// Every stored demonstration, by id.
    pub fn demos(&self) -> Result<Vec<Demonstration>, Error> {
        let tx = self.db.begin_read().map_err(store_error)?;
        Self::read_demos(&tx)
    }

    fn read_demos(tx: &redb::ReadTransaction) -> Result<Vec<Demonstration>, Error> {
        let table = tx.open_table(DEMOS).map_err(store_error)?;
        let mut out = Vec::with_capacity(table.len().map_err(store_error)? as usize);
        for row in table.iter().map_err(store_error)? {
            let (_, value) = row.map_err(store_error)?;
            out.push(wire::decode_as(STORE_FORMAT, value.value())?);
        }
        Ok(out)
    }

    /// Number of demonstrations stored for `goal`, or in all when `None`.
    pub fn demo_count(&self, goal: Option<GoalId>) -> Result<u64, Error> {
        let tx = self.db.begin_read().map_err(store_error)?;
        let per_goal = tx.open_table(PER_GOAL).map_err(store_error)?;
        match goal {
            Some(g) => Ok(per_goal
                .get(g)
                .map_err(store_error)?
                .map_or(0, |v| v.value())),
            None => {
                let mut total = 0;
                for row in per_goal.iter().map_err(store_error)? {
                    total += row.map_err(store_error)?.1.value();
                }
                Ok(total)
            }
        }
    }

    /// Stores `library` as its version and makes it current, in one transaction.
    pub fn add_version(&self, library: &MotionLibrary) -> Result<(), Error> {
        let bytes = wire::encode_as(STORE_FORMAT, library)?;
        let tx = self.db.begin_write().map_err(store_error)?;
        Self::put_version(&tx, library, &bytes)?;
        tx.commit().map_err(store_error)
    }

    fn put_version(
        tx: &redb::WriteTransaction,
        library: &MotionLibrary,
        bytes: &[u8],
    ) -> Result<(), Error> {
        let mut versions = tx.open_table(VERSIONS).map_err(store_error)?;
        if versions
            .get(library.version)
            .map_err(store_error)?
            .is_some()
        {
            return Err(Error::Store(format!(
                "version {} is already stored",
                library.version
            )));
        }
        versions
            .insert(library.version, bytes)
            .map_err(store_error)?;
        let mut meta = tx.open_table(META).map_err(store_error)?;
        meta.insert(CURRENT, library.version).map_err(store_error)?;
        Ok(())
    }

    /// The number the next version gets.
    pub fn next_version(&self) -> Result<u64, Error> {
        let tx = self.db.begin_read().map_err(store_error)?;
        let table = tx.open_table(VERSIONS).map_err(store_error)?;
        let last = table.last().map_err(store_error)?.map(|(k, _)| k.value());
        Ok(last.map_or(1, |v| v + 1))
    }

    /// Library version `version`, if stored.
    pub fn version(&self, version: u64) -> Result<Option<MotionLibrary>, Error> {
        let tx = self.db.begin_read().map_err(store_error)?;
        let table = tx.open_table(VERSIONS).map_err(store_error)?;
        let value = table.get(version).map_err(store_error)?;
        value
            .map(|v| wire::decode_as(STORE_FORMAT, v.value()).map_err(Error::from))
            .transpose()
    }

    /// The current version number, if any.
    pub fn current_version(&self) -> Result<Option<u64>, Error> {
        let tx = self.db.begin_read().map_err(store_error)?;
        let meta = tx.open_table(META).map_err(store_error)?;
        Ok(meta.get(CURRENT).map_err(store_error)?.map(|v| v.value()))
    }

    /// The current library, if any.
    pub fn current(&self) -> Result<Option<MotionLibrary>, Error> {
        match self.current_version()? {
            Some(v) => self.version(v),
            None => Ok(None),
        }
    }

    /// Makes stored version `version` current again and counts the rollback, in one
    /// transaction; returns the library and the rollbacks made so far.
    pub fn rollback(&self, version: u64) -> Result<(MotionLibrary, u64), Error> {
        let tx = self.db.begin_write().map_err(store_error)?;
        let library = {
            let table = tx.open_table(VERSIONS).map_err(store_error)?;
            let value = table.get(version).map_err(store_error)?;
            let value = value.ok_or(Error::NoSuchVersion(version))?;
            wire::decode_as::<MotionLibrary>(STORE_FORMAT, value.value())?
        };
        let rollbacks = Self::rollbacks_in(&tx)?.saturating_add(1);
        {
            let mut meta = tx.open_table(META).map_err(store_error)?;
            meta.insert(CURRENT, version).map_err(store_error)?;
            meta.insert(ROLLBACKS, rollbacks).map_err(store_error)?;
        }
        tx.commit().map_err(store_error)?;
        Ok((library, rollbacks))
    }

    /// Every stored version, oldest first.
    pub fn versions(&self) -> Result<Vec<VersionInfo>, Error> {
        let tx = self.db.begin_read().map_err(store_error)?;
        let table = tx.open_table(VERSIONS).map_err(store_error)?;
        let mut out = Vec::new();
        for row in table.iter().map_err(store_error)? {
            let (_, value) = row.map_err(store_error)?;
            let lib: MotionLibrary = wire::decode_as(STORE_FORMAT, value.value())?;
            out.push(VersionInfo {
                version: lib.version,
                created_ns: lib.created_ns,
                demos: lib.demos.len(),
            });
        }
        Ok(out)
    }
}
