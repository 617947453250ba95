//! Reading training sets from files and bytes, JSON or CSV.

use std::io;
use std::path::{Path, PathBuf};

use super::csv_form::parse_csv;
use super::{Limits, TrainingSet, TrainingSetDoc, ValidationErrors};

/// The two wire forms of a training set (SPEC 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    Json,
    Csv,
}

impl Format {
    /// The format named by a path's extension (`.json` or `.csv`, any case).
    pub fn from_extension(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "json" => Some(Self::Json),
            "csv" => Some(Self::Csv),
            _ => None,
        }
    }

    /// Guesses from content: JSON if the first non-blank character (after a UTF-8 byte order
    /// mark) is `{`, CSV otherwise.
    pub fn sniff(bytes: &[u8]) -> Self {
        let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
        match bytes.iter().find(|b| !b.is_ascii_whitespace()) {
            Some(b'{') => Self::Json,
            _ => Self::Csv,
        }
    }

    /// The extension's format if there is one, else the content's.
    pub fn detect(path: Option<&Path>, bytes: &[u8]) -> Self {
        path.and_then(Self::from_extension)
            .unwrap_or_else(|| Self::sniff(bytes))
    }
}

/// Why a training set could not be read.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("cannot read {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// Malformed JSON, or JSON that is not a training set. `pointer` is the RFC 6901 pointer of
    /// the value being read when it failed (empty for the document itself).
    #[error(
        "invalid JSON at line {line}, column {column}{}: {message}",
        json_place(pointer)
    )]
    Json {
        line: usize,
        column: usize,
        pointer: String,
        message: String,
    },
    /// Malformed CSV: the 1-based line and, where known, the column.
    #[error("invalid CSV{}: {message}", csv_place(*line, column.as_deref()))]
    Csv {
        line: Option<u64>,
        column: Option<String>,
        message: String,
    },
    /// Well-formed, but breaks the training-set rules.
    #[error(transparent)]
    Invalid(#[from] ValidationErrors),
}

fn json_place(pointer: &str) -> String {
    if pointer.is_empty() {
        String::new()
    } else {
        format!(" ({pointer})")
    }
}

fn csv_place(line: Option<u64>, column: Option<&str>) -> String {
    match (line, column) {
        (Some(l), Some(c)) => format!(" at line {l}, column {c}"),
        (Some(l), None) => format!(" at line {l}"),
        (None, Some(c)) => format!(" in column {c}"),
        (None, None) => String::new(),
    }
}

/// Parses the JSON form. Errors carry serde_json's line and column and the JSON pointer of the
/// value being read (e.g. `/conditions/0/trajectories/2/samples/5/t` for a string where a
/// number belongs).
pub fn parse_json(bytes: &[u8]) -> Result<TrainingSetDoc, LoadError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let doc = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let pointer = json_pointer(e.path());
        json_error(e.into_inner(), pointer)
    })?;
    de.end().map_err(|e| json_error(e, String::new()))?;
    Ok(doc)
}

fn json_error(e: serde_json::Error, pointer: String) -> LoadError {
    let full = e.to_string();
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    let message = full.strip_suffix(&suffix).unwrap_or(&full).to_owned();
    LoadError::Json {
        line: e.line(),
        column: e.column(),
        pointer,
        message,
    }
}

/// RFC 6901 pointer of a serde path (`~` and `/` in keys escaped as `~0` and `~1`).
pub fn json_pointer(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut pointer = String::new();
    for segment in path.iter() {
        pointer.push('/');
        match segment {
            Segment::Seq { index } => pointer.push_str(&index.to_string()),
            Segment::Map { key } => pointer.push_str(&key.replace('~', "~0").replace('/', "~1")),
            Segment::Enum { variant } => pointer.push_str(variant),
            Segment::Unknown => pointer.push('?'),
        }
    }
    pointer
}

/// Parses and validates bytes of the given format.
pub fn read_training_set(
    bytes: &[u8],
    format: Format,
    limits: &Limits,
) -> Result<TrainingSet, LoadError> {
    read_named(bytes, format, limits, None)
}

fn read_named(
    bytes: &[u8],
    format: Format,
    limits: &Limits,
    default_name: Option<&str>,
) -> Result<TrainingSet, LoadError> {
    let name = |doc: &mut TrainingSetDoc| {
        if doc.name.is_none() {
            doc.name = default_name.map(str::to_owned);
        }
    };
    match format {
        Format::Json => {
            let mut doc = parse_json(bytes)?;
            name(&mut doc);
            Ok(TrainingSet::from_doc_with(doc, limits)?)
        }
        Format::Csv => {
            let mut csv = parse_csv(bytes)?;
            name(&mut csv.doc);
            Ok(csv.validate(limits)?)
        }
    }
}

/// Loads and validates a training set with the default [`Limits`]; see
/// [`load_training_set_with`].
pub fn load_training_set(path: impl AsRef<Path>) -> Result<TrainingSet, LoadError> {
    load_training_set_with(path, &Limits::default())
}

/// Loads and validates a training set: JSON or CSV by the file's extension, else by its
/// content ([`Format::detect`]). A set without a name is named after the file's stem.
pub fn load_training_set_with(
    path: impl AsRef<Path>,
    limits: &Limits,
) -> Result<TrainingSet, LoadError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    let stem = path.file_stem().and_then(|s| s.to_str());
    read_named(&bytes, Format::detect(Some(path), &bytes), limits, stem)
}
