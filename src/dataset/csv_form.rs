//! The CSV form of a training set (SPEC 4): one row per sample under the header
//! `condition,trajectory,t,x,y,z,qw,qx,qy,qz`.
//!
//! Rows are grouped by condition, then by trajectory, each in order of first appearance; samples
//! keep their row order. An empty `trajectory` cell means "no id" (the default
//! `"{label}-{index}"` is given at validation). Cells are trimmed. Parse errors name the 1-based
//! line and the column; validation issues name the line of the offending row besides the
//! pointer into the equivalent JSON document.

use std::collections::HashMap;
use std::io::{self, Write};

use super::load::LoadError;
use super::validate::{self, LineOf, Loc};
use super::{ConditionDoc, Limits, SampleDoc, TrainingSet, TrainingSetDoc, TrajectoryDoc};

/// The columns, in the order [`write_csv`] writes them (readers accept any order).
pub const CSV_HEADER: [&str; 10] = [
    "condition",
    "trajectory",
    "t",
    "x",
    "y",
    "z",
    "qw",
    "qx",
    "qy",
    "qz",
];

/// A parsed CSV training set: the document plus the line of every sample, so that validation
/// issues can name lines.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvDoc {
    pub doc: TrainingSetDoc,
    lines: CsvLines,
}

/// 1-based source lines: `samples[c][j][s]` is the row of sample `s` of trajectory `j` of
/// condition `c`.
#[derive(Debug, Clone, PartialEq, Default)]
struct CsvLines {
    samples: Vec<Vec<Vec<u64>>>,
}

impl CsvLines {
    fn first_of_condition(&self, c: usize) -> Option<u64> {
        self.samples.get(c)?.iter().flatten().min().copied()
    }

    fn first_of_trajectory(&self, c: usize, j: usize) -> Option<u64> {
        self.samples.get(c)?.get(j)?.first().copied()
    }
}

impl LineOf for CsvLines {
    fn line_of(&self, loc: &Loc) -> Option<u64> {
        match *loc {
            Loc::Conditions => None,
            Loc::Label(c) | Loc::Trajectories(c) => self.first_of_condition(c),
            Loc::Id(c, j) | Loc::Samples(c, j) => self.first_of_trajectory(c, j),
            Loc::Sample(c, j, s, _) => self.samples.get(c)?.get(j)?.get(s).copied(),
        }
    }
}

impl CsvDoc {
    /// The 1-based line of sample `s` of trajectory `j` of condition `c`.
    pub fn line_of_sample(&self, c: usize, j: usize, s: usize) -> Option<u64> {
        self.lines
            .line_of(&Loc::Sample(c, j, s, validate::Field::T))
    }

    /// Validates the document; issues carry the line of the offending row.
    pub fn validate(self, limits: &Limits) -> Result<TrainingSet, super::ValidationErrors> {
        validate::validate(self.doc, limits, &self.lines)
    }
}

/// Parses the CSV form. Rows are grouped by condition then trajectory in order of first
/// appearance. Fails on the first malformed row, naming its line and column.
pub fn parse_csv(bytes: &[u8]) -> Result<CsvDoc, LoadError> {
    let mut reader = ::csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(::csv::Trim::All)
        .flexible(false)
        .from_reader(bytes);

    let headers = reader.headers().map_err(csv_error)?.clone();
    let mut columns = [usize::MAX; 10];
    for (i, name) in headers.iter().enumerate() {
        match CSV_HEADER.iter().position(|h| *h == name) {
            Some(k) if columns[k] == usize::MAX => columns[k] = i,
            Some(_) => return Err(header_error(name, "appears twice")),
            None => {
                return Err(header_error(
                    name,
                    &format!("is not a known column (expected {})", CSV_HEADER.join(",")),
                ));
            }
        }
    }
    if let Some(k) = columns.iter().position(|&i| i == usize::MAX) {
        return Err(header_error(CSV_HEADER[k], "is missing"));
    }

    let mut doc = TrainingSetDoc {
        name: None,
        source: None,
        note: None,
        conditions: Vec::new(),
    };
    let mut lines = CsvLines::default();
    let mut condition_index: HashMap<String, usize> = HashMap::new();
    let mut trajectory_index: Vec<HashMap<String, usize>> = Vec::new();

    for record in reader.records() {
        let record = record.map_err(csv_error)?;
        let line = record.position().map_or(0, ::csv::Position::line);
        let cell = |k: usize| record.get(columns[k]).unwrap_or("");
        let number = |k: usize| -> Result<f64, LoadError> {
            let text = cell(k);
            text.parse::<f64>().map_err(|_| LoadError::Csv {
                line: Some(line),
                column: Some(CSV_HEADER[k].to_owned()),
                message: format!("cannot read {text:?} as a number"),
            })
        };
        let sample = SampleDoc {
            t: number(2)?,
            position: [number(3)?, number(4)?, number(5)?],
            orientation: [number(6)?, number(7)?, number(8)?, number(9)?],
        };

        let label = cell(0);
        let c = match condition_index.get(label) {
            Some(&c) => c,
            None => {
                let c = doc.conditions.len();
                condition_index.insert(label.to_owned(), c);
                doc.conditions.push(ConditionDoc {
                    label: label.to_owned(),
                    trajectories: Vec::new(),
                });
                trajectory_index.push(HashMap::new());
                lines.samples.push(Vec::new());
                c
            }
        };
        let id = cell(1);
        let j = match trajectory_index[c].get(id) {
            Some(&j) => j,
            None => {
                let trajectories = &mut doc.conditions[c].trajectories;
                let j = trajectories.len();
                trajectory_index[c].insert(id.to_owned(), j);
                trajectories.push(TrajectoryDoc {
                    id: (!id.is_empty()).then(|| id.to_owned()),
                    samples: Vec::new(),
                });
                lines.samples[c].push(Vec::new());
                j
            }
        };
        doc.conditions[c].trajectories[j].samples.push(sample);
        lines.samples[c][j].push(line);
    }
    Ok(CsvDoc { doc, lines })
}

/// Writes the CSV form: the header, then one row per sample in document order. A trajectory
/// without an id is written with its default id `"{label}-{index}"`, so that reading the file
/// back gives the same validated set. `name`, `source` and `note` have no place in CSV and are
/// not written. Numbers are written in their shortest exact form.
pub fn write_csv<W: Write>(doc: &TrainingSetDoc, writer: W) -> io::Result<()> {
    let mut out = ::csv::Writer::from_writer(writer);
    out.write_record(CSV_HEADER)?;
    for condition in &doc.conditions {
        for (j, trajectory) in condition.trajectories.iter().enumerate() {
            let id = validate::trajectory_id(&condition.label, j, trajectory);
            for s in &trajectory.samples {
                let [x, y, z] = s.position;
                let [qw, qx, qy, qz] = s.orientation;
                let numbers = [s.t, x, y, z, qw, qx, qy, qz].map(|v| v.to_string());
                out.write_record(
                    [condition.label.as_str(), id.as_str()]
                        .into_iter()
                        .chain(numbers.iter().map(String::as_str)),
                )?;
            }
        }
    }
    out.flush()?;
    Ok(())
}

fn header_error(column: &str, what: &str) -> LoadError {
    LoadError::Csv {
        line: Some(1),
        column: Some(column.to_owned()),
        message: format!("header column {column:?} {what}"),
    }
}

fn csv_error(e: ::csv::Error) -> LoadError {
    let line = e.position().map(::csv::Position::line);
    let message = match e.kind() {
        ::csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("row has {len} fields, the header has {expected_len}"),
        ::csv::ErrorKind::Utf8 { .. } => "row is not valid UTF-8".to_owned(),
        _ => e.to_string(),
    };
    LoadError::Csv {
        line,
        column: None,
        message,
    }
}
