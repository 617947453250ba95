//! The registry: training sets and models in memory, backed by the models directory.
//!
//! Layout of the models directory:
//! - `{id}.model.json`: a fitted [`Model`] (versioned), exactly what `GET
//!   /v1/models/{id}/export` returns.
//! - `{id}.record.json`: the model resource's bookkeeping ([`ModelRecord`]: name, training
//!   set, status, times, error). A model file without a record (the demo model, a file copied
//!   in by hand) is served as a ready model.
//! - `training-sets/{id}.json`: an uploaded training set in the JSON form of SPEC 4.
//! - `.tmp-*`: a write in progress, removed at start-up.
//!
//! Every write is atomic ([`files::write_atomic`]) and happens outside the locks that
//! readers take: a model's record is guarded by a mutex held only to read or swap it, and
//! writers of one model take turns on a second mutex that they hold across their disk work;
//! a fitted model's file (megabytes) is written before either is taken. Start-up loads every valid file and lists
//! the others in [`Registry::skipped`] without touching them; a fit that was queued or running
//! when the server stopped is marked `interrupted`, unless its (atomically written) model file
//! is complete, in which case only the record update was lost and the model is ready.

pub mod files;

use std::collections::BTreeMap;
use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, RwLock, RwLockReadGuard, RwLockWriteGuard};

use serde::{Deserialize, Serialize};

use crate::cancel::Cancel;
use crate::dataset::{Format, Limits, Summary, TrainingSet, read_training_set};
use crate::model::memory::{Budget, Counts, OverBudget};
use crate::model::{Model, ModelOptions, ReadyModel};
use files::{modified, now, remove, remove_temporaries, valid_id, write_atomic};

/// Version of [`ModelRecord`] files.
pub const RECORD_VERSION: u32 = 1;
const MODEL_SUFFIX: &str = ".model.json";
const RECORD_SUFFIX: &str = ".record.json";
const SETS_DIR: &str = "training-sets";

/// Why [`Registry::import_model`] stored nothing.
#[derive(Debug)]
pub enum NotImported {
    OverBudget(OverBudget),
    /// The request was cancelled (timed out, or its client left) before the model was written.
    Cancelled,
}

/// Where a model is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Queued,
    Fitting,
    Ready,
    Failed,
    Interrupted,
}

impl Status {
    pub const ALL: [Status; 5] = [
        Status::Queued,
        Status::Fitting,
        Status::Ready,
        Status::Failed,
        Status::Interrupted,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Status::Queued => "queued",
            Status::Fitting => "fitting",
            Status::Ready => "ready",
            Status::Failed => "failed",
            Status::Interrupted => "interrupted",
        }
    }
}

/// The bookkeeping of one model, stored as `{id}.record.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelRecord {
    pub format_version: u32,
    pub id: String,
    pub name: String,
    /// Id of the training set it was fitted from (`None` for an imported model).
    pub training_set: Option<String>,
    pub status: Status,
    pub created_at: String,
    pub updated_at: String,
    /// Options as requested (the fitted model's `options` hold the calibrated thresholds).
    pub options: ModelOptions,
    /// Why the fit failed or was interrupted.
    pub error: Option<String>,
}

impl ModelRecord {
    /// A record created now (or at `at`), without error.
    pub fn new(
        id: String,
        name: String,
        training_set: Option<String>,
        status: Status,
        at: String,
        options: ModelOptions,
    ) -> Self {
        Self {
            format_version: RECORD_VERSION,
            id,
            name,
            training_set,
            status,
            created_at: at.clone(),
            updated_at: at,
            options,
            error: None,
        }
    }
}

/// One model in the registry.
#[derive(Debug)]
pub struct ModelEntry {
    /// Held only to read or swap the record, never across disk work.
    record: Mutex<ModelRecord>,
    /// Held by whoever changes the model on disk (status, fit result, deletion, shutdown),
    /// across the write, so that changes apply in order.
    writing: Mutex<()>,
    ready: RwLock<Option<Arc<ReadyModel>>>,
    /// Fit progress in [0, 1], as `f64` bits.
    progress: AtomicU64,
    deleted: AtomicBool,
    /// Estimated resident bytes of the served model ([`crate::model::memory`]); 0 until ready.
    memory_bytes: AtomicU64,
    /// Cancelled when the model is deleted or the registry closes: a running fit stops.
    cancel: Cancel,
}

impl ModelEntry {
    fn new(record: ModelRecord, ready: Option<Arc<ReadyModel>>) -> Self {
        let progress = if record.status == Status::Ready {
            1.0
        } else {
            0.0
        };
        Self {
            record: Mutex::new(record),
            writing: Mutex::new(()),
            ready: RwLock::new(ready),
            progress: AtomicU64::new(f64::to_bits(progress)),
            deleted: AtomicBool::new(false),
            memory_bytes: AtomicU64::new(0),
            cancel: Cancel::new(),
        }
    }

    pub fn record(&self) -> ModelRecord {
        lock(&self.record).clone()
    }

    pub fn id(&self) -> String {
        lock(&self.record).id.clone()
    }

    pub fn status(&self) -> Status {
        lock(&self.record).status
    }

    pub fn ready(&self) -> Option<Arc<ReadyModel>> {
        read(&self.ready).clone()
    }

    pub fn progress(&self) -> f64 {
        f64::from_bits(self.progress.load(Ordering::Relaxed))
    }

    pub fn set_progress(&self, p: f64) {
        self.progress
            .store(p.clamp(0.0, 1.0).to_bits(), Ordering::Relaxed);
    }

    pub fn is_deleted(&self) -> bool {
        self.deleted.load(Ordering::Relaxed)
    }

    /// The token a fit of this model runs with: cancelled on deletion and at shutdown.
    pub fn cancel(&self) -> &Cancel {
        &self.cancel
    }

    /// Estimated resident bytes of the served model (0 when none is served).
    pub fn memory_bytes(&self) -> u64 {
        self.memory_bytes.load(Ordering::Relaxed)
    }
}

/// A stored training set.
#[derive(Debug)]
pub struct StoredSet {
    pub id: String,
    pub created_at: String,
    pub set: TrainingSet,
    pub summary: Summary,
}

/// A file in the models directory that was not loaded, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SkippedFile {
    pub file: String,
    pub error: String,
}

/// Training sets and models, in memory and on disk.
#[derive(Debug)]
pub struct Registry {
    dir: PathBuf,
    sets: RwLock<BTreeMap<String, Arc<StoredSet>>>,
    /// Held across a training set's deletion on disk (the map's lock only to change it).
    deleting_sets: Mutex<()>,
    models: RwLock<BTreeMap<String, Arc<ModelEntry>>>,
    skipped: Vec<SkippedFile>,
    /// Set at shutdown: fits finishing after it are discarded (they were marked interrupted).
    closing: AtomicBool,
    budget: Budget,
    /// Estimated bytes held by the served models (sum of their `memory_bytes`).
    in_use: Mutex<u64>,
}

// A panic while a lock was held leaves plain data behind; keep serving it.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn read<T>(l: &RwLock<T>) -> RwLockReadGuard<'_, T> {
    l.read().unwrap_or_else(|e| e.into_inner())
}

fn write<T>(l: &RwLock<T>) -> RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(|e| e.into_inner())
}

impl Registry {
    /// Opens (creating if needed) the models directory `dir` and loads what it holds.
    /// A model over `budget` is not loaded (listed in [`Registry::skipped`] with the
    /// numbers); its size is read from the file before anything is built.
    pub fn open(dir: impl Into<PathBuf>, limits: &Limits, budget: Budget) -> io::Result<Self> {
        let dir = dir.into();
        let sets_dir = dir.join(SETS_DIR);
        fs::create_dir_all(&sets_dir)?;
        for d in [&dir, &sets_dir] {
            // A read-only directory (served from a snapshot) keeps a crash's leftovers.
            if let Err(error) = remove_temporaries(d) {
                tracing::warn!(dir = %d.display(), %error, "temporary files not removed");
            }
        }
        let mut skipped = Vec::new();
        let sets = load_sets(&sets_dir, limits, &mut skipped)?;
        let mut in_use = 0;
        let models = load_models(&dir, &mut skipped, budget, &mut in_use)?;
        Ok(Self {
            dir,
            sets: RwLock::new(sets),
            deleting_sets: Mutex::new(()),
            models: RwLock::new(models),
            skipped,
            closing: AtomicBool::new(false),
            budget,
            in_use: Mutex::new(in_use),
        })
    }

    pub fn budget(&self) -> Budget {
        self.budget
    }

    /// Estimated bytes held by the served models.
    pub fn memory_in_use(&self) -> u64 {
        *lock(&self.in_use)
    }

    /// Whether a model of `needed` bytes fits beside the ones served now (nothing reserved).
    pub fn admits(&self, needed: u64) -> Result<(), OverBudget> {
        self.budget.admits(needed, self.memory_in_use())
    }

    /// Reserves `needed` bytes for a model about to be served.
    fn reserve(&self, needed: u64) -> Result<(), OverBudget> {
        let mut in_use = lock(&self.in_use);
        self.budget.admits(needed, *in_use)?;
        *in_use += needed;
        Ok(())
    }

    fn release(&self, bytes: u64) {
        let mut in_use = lock(&self.in_use);
        *in_use = in_use.saturating_sub(bytes);
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Files found at start-up that were not loaded.
    pub fn skipped(&self) -> &[SkippedFile] {
        &self.skipped
    }

    fn set_path(&self, id: &str) -> PathBuf {
        self.dir.join(SETS_DIR).join(format!("{id}.json"))
    }

    fn model_path(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}{MODEL_SUFFIX}"))
    }

    fn record_path(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}{RECORD_SUFFIX}"))
    }

    /// Stores a validated training set under a new id.
    pub fn add_training_set(&self, set: TrainingSet) -> io::Result<Arc<StoredSet>> {
        let id = files::new_id("ts-");
        let bytes = serde_json::to_vec(&set.to_doc()).map_err(io::Error::other)?;
        write_atomic(&self.set_path(&id), &bytes)?;
        let stored = Arc::new(StoredSet {
            id: id.clone(),
            created_at: now(),
            summary: set.summary(),
            set,
        });
        write(&self.sets).insert(id, stored.clone());
        Ok(stored)
    }

    pub fn training_sets(&self) -> Vec<Arc<StoredSet>> {
        let sets = read(&self.sets);
        sets.values().cloned().collect()
    }

    pub fn training_set(&self, id: &str) -> Option<Arc<StoredSet>> {
        let sets = read(&self.sets);
        sets.get(id).cloned()
    }

    /// Deletes a training set; models fitted from it are kept. `false` if there was none.
    pub fn delete_training_set(&self, id: &str) -> io::Result<bool> {
        if !valid_id(id) {
            return Ok(false);
        }
        let _deleting = lock(&self.deleting_sets);
        if !read(&self.sets).contains_key(id) {
            return Ok(false);
        }
        remove(&self.set_path(id))?;
        write(&self.sets).remove(id);
        Ok(true)
    }

    /// Records a new model to be fitted from `training_set`, status `queued`.
    pub fn create_model(
        &self,
        name: String,
        training_set: &str,
        options: ModelOptions,
    ) -> io::Result<Arc<ModelEntry>> {
        let id = files::new_id("m-");
        let record = ModelRecord::new(
            id.clone(),
            name,
            Some(training_set.to_string()),
            Status::Queued,
            now(),
            options,
        );
        self.write_record(&record)?;
        let entry = Arc::new(ModelEntry::new(record, None));
        write(&self.models).insert(id, entry.clone());
        Ok(entry)
    }

    /// Stores a model file from elsewhere under a new id, ready at once, if it fits the
    /// memory budget and `cancel` is not set by the time its classifier is built (`Ok(Err)`
    /// otherwise, nothing written): a request that timed out while the index was built does
    /// not leave a model behind its 408.
    pub fn import_model(
        &self,
        model: Model,
        name: Option<String>,
        cancel: &Cancel,
    ) -> io::Result<Result<Arc<ModelEntry>, NotImported>> {
        let bytes_needed = Counts::of_model(&model).bytes();
        if let Err(e) = self.reserve(bytes_needed) {
            return Ok(Err(NotImported::OverBudget(e)));
        }
        let stored = self.store_imported(model, name, cancel);
        match stored {
            Ok(Some(entry)) => {
                entry.memory_bytes.store(bytes_needed, Ordering::Relaxed);
                Ok(Ok(entry))
            }
            Ok(None) => {
                self.release(bytes_needed);
                Ok(Err(NotImported::Cancelled))
            }
            Err(e) => {
                self.release(bytes_needed);
                Err(e)
            }
        }
    }

    /// `None`: cancelled after the classifier was built, before anything was written.
    fn store_imported(
        &self,
        model: Model,
        name: Option<String>,
        cancel: &Cancel,
    ) -> io::Result<Option<Arc<ModelEntry>>> {
        let id = files::new_id("m-");
        let record = ModelRecord::new(
            id.clone(),
            name.unwrap_or_else(|| model.name.clone()),
            None,
            Status::Ready,
            now(),
            model.options.clone(),
        );
        let bytes = serde_json::to_vec(&model).map_err(io::Error::other)?;
        let ready = Arc::new(ReadyModel::new(model));
        if cancel.is_cancelled() {
            return Ok(None);
        }
        write_atomic(&self.model_path(&id), &bytes)?;
        self.write_record(&record)?;
        let entry = Arc::new(ModelEntry::new(record, Some(ready)));
        write(&self.models).insert(id, entry.clone());
        Ok(Some(entry))
    }

    pub fn models(&self) -> Vec<Arc<ModelEntry>> {
        let models = read(&self.models);
        models.values().cloned().collect()
    }

    pub fn model(&self, id: &str) -> Option<Arc<ModelEntry>> {
        let models = read(&self.models);
        models.get(id).cloned()
    }

    /// Deletes a model (a running fit's result is discarded). `false` if there was none.
    pub fn delete_model(&self, id: &str) -> io::Result<bool> {
        let Some(entry) = self.model(id) else {
            return Ok(false);
        };
        let writing = lock(&entry.writing);
        if entry.is_deleted() {
            return Ok(false);
        }
        // Record first: an orphaned model file is served again, an orphaned record would be
        // reported as a missing model file.
        remove(&self.record_path(id))?;
        remove(&self.model_path(id))?;
        entry.deleted.store(true, Ordering::Relaxed);
        entry.cancel.cancel();
        self.release(entry.memory_bytes.swap(0, Ordering::Relaxed));
        drop(writing);
        write(&self.models).remove(id);
        Ok(true)
    }

    fn write_record(&self, record: &ModelRecord) -> io::Result<()> {
        let bytes = serde_json::to_vec_pretty(record).map_err(io::Error::other)?;
        write_atomic(&self.record_path(&record.id), &bytes)
    }

    /// Moves a model to `status` (with `error`), on disk first. Does nothing to a deleted
    /// model, or once the registry is closing.
    pub fn set_status(
        &self,
        entry: &ModelEntry,
        status: Status,
        error: Option<String>,
    ) -> io::Result<()> {
        let _writing = lock(&entry.writing);
        if entry.is_deleted() || self.closing.load(Ordering::Relaxed) {
            return Ok(());
        }
        let mut next = entry.record();
        next.status = status;
        next.error = error;
        next.updated_at = now();
        self.write_record(&next)?;
        *lock(&entry.record) = next;
        Ok(())
    }

    /// Stores a finished fit: the model file (before any lock), then, if the model is still
    /// wanted, the record as `ready`. Returns `false` when the model was deleted or the
    /// registry is closing, and leaves no model file behind then. A model that would not read
    /// back from its file ([`Model::into_stored`]) or does not fit the memory budget is an
    /// error (the fit fails with it), and nothing is written.
    pub fn finish_fit(&self, entry: &ModelEntry, model: Model) -> io::Result<bool> {
        let unwanted = || entry.is_deleted() || self.closing.load(Ordering::Relaxed);
        if unwanted() {
            return Ok(false);
        }
        let needed = Counts::of_model(&model).bytes();
        self.budget
            .admits(needed, self.memory_in_use())
            .map_err(io::Error::other)?;
        let (bytes, model) = model.into_stored().map_err(io::Error::other)?;
        self.reserve(needed).map_err(io::Error::other)?;
        let path = self.model_path(&entry.id());
        let stored = write_atomic(&path, &bytes);
        drop(bytes);
        if let Err(e) = stored {
            self.release(needed);
            return Err(e);
        }
        let ready = Arc::new(ReadyModel::new(model));
        let _writing = lock(&entry.writing);
        if unwanted() {
            // Deleted or interrupted while the file was written: it must not be served.
            self.release(needed);
            remove(&path)?;
            return Ok(false);
        }
        let mut next = entry.record();
        next.status = Status::Ready;
        next.error = None;
        next.updated_at = now();
        if let Err(e) = self.write_record(&next) {
            self.release(needed);
            return Err(e);
        }
        *write(&entry.ready) = Some(ready);
        entry.memory_bytes.store(needed, Ordering::Relaxed);
        entry.set_progress(1.0);
        *lock(&entry.record) = next;
        Ok(true)
    }

    /// At shutdown: marks every queued or running fit `interrupted`, cancels it, and discards
    /// any fit that finishes later. Returns the ids marked.
    pub fn close(&self) -> Vec<String> {
        // First, so that a fit finishing meanwhile cannot turn a marked record back to ready.
        self.closing.store(true, Ordering::Relaxed);
        let mut marked = Vec::new();
        for entry in self.models() {
            let _writing = lock(&entry.writing);
            let mut next = entry.record();
            if entry.is_deleted() || !matches!(next.status, Status::Queued | Status::Fitting) {
                continue;
            }
            entry.cancel.cancel();
            next.status = Status::Interrupted;
            next.error = Some("the server stopped before the fit finished".into());
            next.updated_at = now();
            if let Err(e) = self.write_record(&next) {
                tracing::error!(model = %next.id, error = %e, "cannot record the interruption");
            }
            marked.push(next.id.clone());
            *lock(&entry.record) = next;
        }
        marked
    }

    /// Number of models in each status.
    pub fn status_counts(&self) -> [(Status, usize); 5] {
        let mut counts = Status::ALL.map(|s| (s, 0));
        for entry in self.models() {
            let s = entry.status();
            if let Some(c) = counts.iter_mut().find(|(k, _)| *k == s) {
                c.1 += 1;
            }
        }
        counts
    }
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn load_sets(
    dir: &Path,
    limits: &Limits,
    skipped: &mut Vec<SkippedFile>,
) -> io::Result<BTreeMap<String, Arc<StoredSet>>> {
    let mut sets = BTreeMap::new();
    for entry in fs::read_dir(dir)? {
        let path = entry?.path();
        let name = format!("{SETS_DIR}/{}", file_name(&path));
        let Some(id) = file_name(&path).strip_suffix(".json").map(str::to_owned) else {
            continue;
        };
        if !valid_id(&id) {
            skipped.push(SkippedFile {
                file: name,
                error: "file name is not a valid training set id".into(),
            });
            continue;
        }
        let loaded = fs::read(&path)
            .map_err(|e| e.to_string())
            .and_then(|bytes| {
                read_training_set(&bytes, Format::Json, limits).map_err(|e| e.to_string())
            });
        match loaded {
            Ok(set) => {
                let stored = StoredSet {
                    id: id.clone(),
                    created_at: modified(&path),
                    summary: set.summary(),
                    set,
                };
                sets.insert(id, Arc::new(stored));
            }
            Err(error) => {
                tracing::warn!(file = %name, %error, "training set not loaded");
                skipped.push(SkippedFile { file: name, error });
            }
        }
    }
    Ok(sets)
}

fn load_models(
    dir: &Path,
    skipped: &mut Vec<SkippedFile>,
    budget: Budget,
    in_use: &mut u64,
) -> io::Result<BTreeMap<String, Arc<ModelEntry>>> {
    let mut load = |path: &Path| {
        let (model, bytes) = read_model_within(path, budget, *in_use)?;
        *in_use += bytes;
        Ok::<_, String>((model, bytes))
    };
    let mut records = BTreeMap::new();
    let mut model_files = BTreeMap::new();
    for entry in fs::read_dir(dir)? {
        let path = entry?.path();
        if path.is_dir() {
            continue;
        }
        let name = file_name(&path);
        let (id, is_record) = if let Some(id) = name.strip_suffix(RECORD_SUFFIX) {
            (id.to_owned(), true)
        } else if let Some(id) = name.strip_suffix(MODEL_SUFFIX) {
            (id.to_owned(), false)
        } else {
            if name.ends_with(".json") {
                skipped.push(SkippedFile {
                    file: name,
                    error: format!(
                        "not a registry file (expected {{id}}{MODEL_SUFFIX} or {{id}}{RECORD_SUFFIX})"
                    ),
                });
            }
            continue;
        };
        if !valid_id(&id) {
            skipped.push(SkippedFile {
                file: name,
                error: "file name is not a valid model id".into(),
            });
            continue;
        }
        if is_record {
            records.insert(id, path);
        } else {
            model_files.insert(id, path);
        }
    }

    let mut models = BTreeMap::new();
    for (id, path) in &records {
        let record = match fs::read(path)
            .map_err(|e| e.to_string())
            .and_then(|b| serde_json::from_slice::<ModelRecord>(&b).map_err(|e| e.to_string()))
        {
            Ok(r) if r.format_version != RECORD_VERSION => Err(format!(
                "record format version {} is not supported (this build reads {RECORD_VERSION})",
                r.format_version
            )),
            Ok(r) if r.id != *id => Err(format!("record names id {:?}, not {id:?}", r.id)),
            other => other,
        };
        let mut record = match record {
            Ok(r) => r,
            Err(error) => {
                tracing::warn!(file = %file_name(path), %error, "model record not loaded");
                skipped.push(SkippedFile {
                    file: file_name(path),
                    error,
                });
                continue;
            }
        };
        let mut ready = None;
        match record.status {
            Status::Ready => match model_files.get(id).map(|p| load(p)) {
                Some(Ok(loaded)) => ready = Some(loaded),
                Some(Err(error)) => {
                    skipped.push(SkippedFile {
                        file: format!("{id}{MODEL_SUFFIX}"),
                        error: error.clone(),
                    });
                    record.status = Status::Failed;
                    record.error = Some(format!("model file not loaded: {error}"));
                }
                None => {
                    record.status = Status::Failed;
                    record.error = Some(format!("model file {id}{MODEL_SUFFIX} is missing"));
                }
            },
            Status::Queued | Status::Fitting => {
                // A complete model file means the fit finished and only its record update was
                // lost (the file is written first, atomically): it is ready.
                match model_files.get(id).map(|p| load(p)) {
                    Some(Ok(loaded)) => {
                        ready = Some(loaded);
                        record.status = Status::Ready;
                        record.error = None;
                    }
                    _ => {
                        record.status = Status::Interrupted;
                        record.error = Some("the server stopped before the fit finished".into());
                    }
                }
                record.updated_at = now();
                let bytes = serde_json::to_vec_pretty(&record).map_err(io::Error::other)?;
                if let Err(error) = write_atomic(path, &bytes) {
                    // A read-only directory: the status holds in memory until a restart.
                    tracing::warn!(file = %file_name(path), %error, "record not updated");
                }
            }
            Status::Failed | Status::Interrupted => {}
        }
        if record.status == Status::Failed && ready.is_none() {
            tracing::warn!(model = %id, error = ?record.error, "model not ready");
        }
        models.insert(id.clone(), served_entry(record, ready));
    }
    for (id, path) in &model_files {
        if records.contains_key(id) {
            continue;
        }
        match load(path) {
            Ok(loaded) => {
                let model = &loaded.0.model;
                let record = ModelRecord::new(
                    id.clone(),
                    model.name.clone(),
                    None,
                    Status::Ready,
                    modified(path),
                    model.options.clone(),
                );
                models.insert(id.clone(), served_entry(record, Some(loaded)));
            }
            Err(error) => {
                tracing::warn!(file = %file_name(path), %error, "model file not loaded");
                skipped.push(SkippedFile {
                    file: file_name(path),
                    error,
                });
            }
        }
    }
    Ok(models)
}

/// An entry serving `ready` (a loaded model and its estimated bytes), if any.
fn served_entry(record: ModelRecord, ready: Option<(ReadyModel, u64)>) -> Arc<ModelEntry> {
    let (ready, bytes) = match ready {
        Some((model, bytes)) => (Some(Arc::new(model)), bytes),
        None => (None, 0),
    };
    let entry = ModelEntry::new(record, ready);
    entry.memory_bytes.store(bytes, Ordering::Relaxed);
    Arc::new(entry)
}

/// Reads a model file and builds it for serving, if its declared sizes fit `budget` beside
/// `in_use` bytes (checked before anything is built); returns it with its estimated bytes.
pub fn read_model_within(
    path: &Path,
    budget: Budget,
    in_use: u64,
) -> Result<(ReadyModel, u64), String> {
    let bytes = fs::read(path).map_err(|e| e.to_string())?;
    Model::check_version(&bytes).map_err(|e| e.to_string())?;
    let needed = Counts::from_json(&bytes)
        .map_err(|e| format!("model file is not valid: {e}"))?
        .bytes();
    budget
        .admits(needed, in_use)
        .map_err(|e| format!("not loaded: {e}"))?;
    let model = Model::from_json(&bytes).map_err(|e| e.to_string())?;
    drop(bytes);
    model.check().map_err(|e| e.to_string())?;
    let needed = Counts::of_model(&model).bytes();
    Ok((ReadyModel::new(model), needed))
}

/// Reads and checks a model file.
pub fn read_model(path: &Path) -> Result<Model, String> {
    let bytes = fs::read(path).map_err(|e| e.to_string())?;
    let model = Model::from_json(&bytes).map_err(|e| e.to_string())?;
    model.check().map_err(|e| e.to_string())?;
    Ok(model)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::synth::{SynthOptions, generate};

    fn small_model() -> Model {
        let set = TrainingSet::from_doc(generate(&SynthOptions {
            seed: 5,
            conditions: 2,
            trajectories: 3,
            rate_hz: 60.0,
        }))
        .expect("set");
        let mut options = ModelOptions::default();
        options.fit.max_points = Some(80);
        options.fit.hyper_points = Some(40);
        options.calibrate = false;
        Model::fit(&set, "small", options, &|_| {}).expect("fit")
    }

    #[test]
    fn a_cancelled_import_writes_nothing_and_gives_its_memory_back() {
        let dir = tempfile::tempdir().expect("dir");
        let registry =
            Registry::open(dir.path(), &Limits::default(), Budget::UNLIMITED).expect("open");
        let files_before = fs::read_dir(dir.path()).expect("dir").count();
        let cancel = Cancel::new();
        cancel.cancel();
        let refused = registry
            .import_model(small_model(), None, &cancel)
            .expect("no disk error");
        assert!(
            matches!(refused, Err(NotImported::Cancelled)),
            "{refused:?}"
        );
        assert!(registry.models().is_empty());
        assert_eq!(registry.memory_in_use(), 0);
        assert_eq!(fs::read_dir(dir.path()).expect("dir").count(), files_before);

        // The same import, not cancelled, is stored and counted.
        let entry = registry
            .import_model(small_model(), None, &Cancel::new())
            .expect("no disk error")
            .expect("stored");
        assert_eq!(registry.models().len(), 1);
        assert!(registry.memory_in_use() > 0);
        assert!(registry.model_path(&entry.id()).exists());
    }
}
