//! Bench-log CSV reading: required and optional columns, typed extra columns, and bad rows
//! reported with their line numbers instead of aborting the run.

use crate::ValidationError;
use std::collections::BTreeSet;
use std::path::Path;

/// Columns every bench log must have.
pub const REQUIRED: [&str; 4] = ["class", "baffle_mm", "open_ms", "measured_g"];
/// Optional columns that, when present, must hold numbers.
pub const KNOWN_NUMERIC: [&str; 8] = [
    "predicted_g",
    "target_g",
    "slope_deg",
    "trial",
    "fill_g",
    "humidity_pct",
    "temp_c",
    "prev_baffle_mm",
];

/// A cell of an extra (non-required) column.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Num(f64),
    Text(String),
}

/// Whether an extra column is numeric (most of its cells parse as numbers; the others make
/// their rows bad rows) or text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Numeric,
    Text,
}

/// An extra column: everything except the four required ones.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    pub name: String,
    pub kind: Kind,
}

/// One good row (one timed feed).
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Line number in the file (header is line 1).
    pub line: u64,
    pub class: String,
    pub baffle_mm: f64,
    pub open_ms: f64,
    pub measured_g: f64,
    /// One value per entry of [`Dataset::columns`].
    pub values: Vec<Value>,
}

/// A rejected row and why.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BadRow {
    pub line: u64,
    pub problem: String,
}

/// Something read as it stands that may be a mistake (a trial id that repeats, a known
/// column's name with a unit after it): reported with the lines it concerns, in the text
/// report and the JSON's `warnings`; it skips no row and refuses no file.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Warning {
    /// The lines it concerns (the header is line 1).
    pub lines: Vec<u64>,
    pub problem: String,
}

/// A parsed bench log.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub origin: String,
    pub columns: Vec<Column>,
    pub rows: Vec<Row>,
    pub bad: Vec<BadRow>,
    pub warnings: Vec<Warning>,
}

impl Dataset {
    /// Index of an extra column by name.
    pub fn col(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c.name == name)
    }

    /// Numeric value of an extra column in a row, if the column exists and is numeric.
    pub fn num(&self, row: &Row, col: usize) -> Option<f64> {
        match row.values.get(col) {
            Some(Value::Num(x)) => Some(*x),
            _ => None,
        }
    }

    /// The value of an extra column as text (numbers formatted).
    pub fn text(&self, row: &Row, col: usize) -> String {
        match &row.values[col] {
            Value::Num(x) => format!("{x}"),
            Value::Text(s) => s.clone(),
        }
    }

    /// Column `col` as levels: each row's index into the column's distinct values (as
    /// text, sorted), and how many there are (the session column's sessions).
    pub fn level_index(&self, col: usize) -> (Vec<usize>, usize) {
        let labels: Vec<String> = self.rows.iter().map(|r| self.text(r, col)).collect();
        let mut lv = labels.clone();
        lv.sort();
        lv.dedup();
        let idx = labels
            .iter()
            .map(|l| lv.binary_search(l).expect("a level of the column"))
            .collect();
        (idx, lv.len())
    }

    /// Human summary of the bad rows, one per line; `  none` (and why) when there are none, so
    /// a message that lists them after "bad rows:" does not end on nothing.
    pub fn bad_summary(&self) -> String {
        if self.bad.is_empty() {
            return "  none: every row of the log is good; it has too few rows".into();
        }
        self.bad
            .iter()
            .map(|b| format!("  line {}: {}", b.line, b.problem))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// Reads a bench log from a file. `classes` are the class names accepted.
///
/// The file is read as bytes: a file that is not UTF-8 (a spreadsheet's Latin-1 export) is
/// refused with the line and column of its first bad byte, not as a whole.
pub fn read_csv(path: &Path, classes: &[String]) -> Result<Dataset, ValidationError> {
    let origin = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|error| ValidationError::Io {
        path: origin.clone(),
        error,
    })?;
    let text = utf8(&bytes, &origin)?;
    read_csv_str(text, &origin, classes)
}

/// `bytes` as UTF-8 text, or the error naming the first byte that is not.
fn utf8<'a>(bytes: &'a [u8], origin: &str) -> Result<&'a str, ValidationError> {
    std::str::from_utf8(bytes).map_err(|e| {
        let at = e.valid_up_to();
        let lines = Lines::new(bytes);
        let line = lines.line_at(at);
        let line_start = lines.start_of(line);
        // Characters (not bytes) before it on its line: what an editor's column shows.
        let column = 1 + String::from_utf8_lossy(&bytes[line_start..at])
            .chars()
            .count();
        ValidationError::Csv {
            origin: origin.into(),
            line,
            problem: format!(
                "byte 0x{:02X} at column {column} is not UTF-8 text (a Latin-1 or Windows \
                 export?): save the file as UTF-8",
                bytes[at]
            ),
        }
    })
}

/// Where each line of a text starts, a line ending where the csv reader ends a record: at
/// `\r\n` (Excel's default), a lone `\n` or a lone `\r` (an old Mac export); the line
/// numbers an editor shows.
///
/// The csv crate's own `Position::line` is not used for a row's line: it counts the `\n`
/// bytes read so far, and a record's position is taken where the reader stopped after the
/// record before. A CRLF record ends at its `\r`, so the next one's position is taken before
/// that line's `\n` is counted: every row of a CRLF file was one line too low (the first
/// row "line 1", the header's), and in a lone-CR file every row was line 1.
struct Lines {
    /// Byte offset of each line's first byte; line 1 starts at 0.
    starts: Vec<usize>,
}

impl Lines {
    fn new(text: &[u8]) -> Self {
        let mut starts = vec![0];
        for (i, &b) in text.iter().enumerate() {
            let ends_line = match b {
                b'\n' => true,
                // A `\r` ends a line unless the `\n` after it does.
                b'\r' => text.get(i + 1) != Some(&b'\n'),
                _ => false,
            };
            if ends_line {
                starts.push(i + 1);
            }
        }
        Lines { starts }
    }

    /// The line (1-based) that byte `at` is on.
    fn line_at(&self, at: usize) -> u64 {
        self.starts.partition_point(|&s| s <= at) as u64
    }

    /// Byte offset of the first byte of `line` (1-based, at most the last line).
    fn start_of(&self, line: u64) -> usize {
        self.starts[(line as usize).saturating_sub(1)]
    }

    /// The line of a record the csv reader began reading at byte `at`: the line of its first
    /// byte that is not a line break, since the reader's start lies before the line breaks it
    /// skips (the `\n` of the previous record's CRLF, blank lines).
    fn of_record(&self, text: &[u8], at: u64) -> u64 {
        let at = (at as usize).min(text.len());
        let first = text[at..]
            .iter()
            .position(|&b| b != b'\r' && b != b'\n')
            .map_or(text.len(), |k| at + k);
        self.line_at(first)
    }
}

fn parse_num(s: &str) -> Option<f64> {
    s.trim().parse::<f64>().ok().filter(|x| x.is_finite())
}

/// Reads a bench log from text; `origin` names it in messages.
pub fn read_csv_str(
    text: &str,
    origin: &str,
    classes: &[String],
) -> Result<Dataset, ValidationError> {
    // An empty file (or only blank lines) has no header to miss a column of: say so.
    if text.trim_start_matches('\u{feff}').trim().is_empty() {
        return Err(ValidationError::Csv {
            origin: origin.into(),
            line: 1,
            problem: "the file is empty: a bench log starts with a header line naming at \
                      least class, baffle_mm, open_ms and measured_g, then one row per feed"
                .into(),
        });
    }
    let mut rdr = csv::ReaderBuilder::new()
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header: Vec<String> = rdr
        .headers()
        .map_err(|e| ValidationError::Csv {
            origin: origin.into(),
            line: 1,
            problem: e.to_string(),
        })?
        .iter()
        .map(|s| s.to_string())
        .collect();
    let mut seen = BTreeSet::new();
    for (k, h) in header.iter().enumerate() {
        if h.is_empty() {
            let after = match k {
                0 => String::new(),
                _ => format!(", after `{}`", header[k - 1]),
            };
            let trailing = if header[k..].iter().all(|h| h.is_empty()) {
                " (a trailing comma on the header line?)"
            } else {
                ""
            };
            return Err(ValidationError::Csv {
                origin: origin.into(),
                line: 1,
                problem: format!(
                    "empty column name in the header: column {} of {}{after}{trailing}",
                    k + 1,
                    header.len()
                ),
            });
        }
        if !seen.insert(h.clone()) {
            return Err(ValidationError::Csv {
                origin: origin.into(),
                line: 1,
                problem: format!("duplicate column `{h}`"),
            });
        }
    }
    let idx = |name: &str| header.iter().position(|h| h == name);
    let mut req = [0usize; 4];
    for (k, name) in REQUIRED.iter().enumerate() {
        req[k] = match idx(name) {
            Some(i) => i,
            None => return Err(missing_column(&header, origin, name)),
        };
    }
    let extra_idx: Vec<usize> = (0..header.len()).filter(|i| !req.contains(i)).collect();
    let mut warnings = Vec::new();
    // A known optional column with its unit after the name (`target_g [g]`) is read as an
    // extra column of its own name: said, since the analysis then does not know it.
    for &i in &extra_idx {
        if let Some(known) = KNOWN_NUMERIC
            .iter()
            .chain(&["session", "lot"])
            .find(|k| without_unit(&header[i], k))
            && idx(known).is_none()
        {
            warnings.push(Warning {
                lines: vec![1],
                problem: format!(
                    "header column {} is `{}`: it is read as a column of that name, not as \
                     `{known}`; write the name without its unit",
                    i + 1,
                    header[i]
                ),
            });
        }
    }

    // First pass: raw records with their line numbers.
    let lines = Lines::new(text.as_bytes());
    let line_of =
        |p: Option<&csv::Position>| p.map_or(0, |p| lines.of_record(text.as_bytes(), p.byte()));
    let mut raw: Vec<(u64, Vec<String>)> = Vec::new();
    let mut bad = Vec::new();
    for rec in rdr.records() {
        match rec {
            Ok(r) => {
                let line = line_of(r.position());
                if r.iter().all(|f| f.is_empty()) {
                    continue;
                }
                if r.len() != header.len() {
                    bad.push(BadRow {
                        line,
                        problem: format!("{} fields, the header has {}", r.len(), header.len()),
                    });
                    continue;
                }
                raw.push((line, r.iter().map(|s| s.to_string()).collect()));
            }
            Err(e) => {
                let line = line_of(e.position());
                bad.push(BadRow {
                    line,
                    problem: e.to_string(),
                });
            }
        }
    }

    warnings.extend(repeated_trials(&header, &raw));
    if !header.iter().any(|h| h == "trial") {
        warnings.extend(repeated_rows(&raw));
    }

    // Column kinds: known numeric columns are numeric; other extras are numeric when most of
    // their non-empty cells parse, text otherwise. A cell that does not fit its column's kind
    // (an `n/a` among numbers) makes its row a bad row, reported with its line and column:
    // before session 43 one such cell made the whole column text, and the screening then
    // dropped it as a text column with as many values as rows, without a word.
    let columns: Vec<Column> = extra_idx
        .iter()
        .map(|&i| {
            let name = header[i].clone();
            let cells = raw.iter().filter(|(_, f)| !f[i].is_empty());
            let (numbers, all) = cells.fold((0usize, 0usize), |(k, n), (_, f)| {
                (k + usize::from(parse_num(&f[i]).is_some()), n + 1)
            });
            let numeric = KNOWN_NUMERIC.contains(&name.as_str()) || 2 * numbers > all;
            Column {
                name,
                kind: if numeric { Kind::Numeric } else { Kind::Text },
            }
        })
        .collect();

    let mut rows = Vec::new();
    'rows: for (line, f) in raw {
        let mut nums = [0.0; 3];
        for (k, name) in REQUIRED.iter().enumerate().skip(1) {
            let s = &f[req[k]];
            if s.is_empty() {
                bad.push(BadRow {
                    line,
                    problem: format!("missing value in `{name}`"),
                });
                continue 'rows;
            }
            match parse_num(s) {
                Some(x) => nums[k - 1] = x,
                None => {
                    bad.push(BadRow {
                        line,
                        problem: format!("`{name}` = {s:?} is not a number"),
                    });
                    continue 'rows;
                }
            }
        }
        let class = f[req[0]].clone();
        if class.is_empty() {
            bad.push(BadRow {
                line,
                problem: "missing value in `class`".into(),
            });
            continue;
        }
        if !classes.contains(&class) {
            bad.push(BadRow {
                line,
                problem: format!("unknown class {class:?} (known: {})", classes.join(", ")),
            });
            continue;
        }
        let [baffle_mm, open_ms, measured_g] = nums;
        let range_problem = if baffle_mm <= 0.0 {
            Some("`baffle_mm` must be > 0")
        } else if open_ms < 0.0 {
            Some("`open_ms` must be >= 0")
        } else if measured_g < 0.0 {
            Some("`measured_g` must be >= 0")
        } else {
            None
        };
        if let Some(p) = range_problem {
            bad.push(BadRow {
                line,
                problem: p.into(),
            });
            continue;
        }
        let mut values = Vec::with_capacity(columns.len());
        for (c, &i) in columns.iter().zip(&extra_idx) {
            let s = &f[i];
            if s.is_empty() {
                bad.push(BadRow {
                    line,
                    problem: format!("missing value in `{}`", c.name),
                });
                continue 'rows;
            }
            match c.kind {
                Kind::Numeric => match parse_num(s) {
                    // A target is a ration: a mass, as `measured_g` is (refused like
                    // `baffle_mm` <= 0, the row skipped and listed).
                    Some(x) if c.name == "target_g" && x <= 0.0 => {
                        bad.push(BadRow {
                            line,
                            problem: format!("`target_g` = {x} must be > 0 (a ration in g)"),
                        });
                        continue 'rows;
                    }
                    Some(x) => values.push(Value::Num(x)),
                    None => {
                        bad.push(BadRow {
                            line,
                            problem: format!("`{}` = {s:?} is not a number", c.name),
                        });
                        continue 'rows;
                    }
                },
                Kind::Text => values.push(Value::Text(s.clone())),
            }
        }
        rows.push(Row {
            line,
            class,
            baffle_mm,
            open_ms,
            measured_g,
            values,
        });
    }
    bad.sort_by_key(|b| b.line);
    Ok(Dataset {
        origin: origin.into(),
        columns,
        rows,
        bad,
        warnings,
    })
}

/// Whether header cell `h` is `name` with a unit after it in parentheses or brackets
/// (`mass_g (g)`, `target_g [g]`), or `name`'s stem with its unit so written (`measured (g)`
/// for `measured_g`).
fn without_unit(h: &str, name: &str) -> bool {
    let Some(close) = h.chars().last().filter(|c| *c == ')' || *c == ']') else {
        return false;
    };
    let open = if close == ')' { '(' } else { '[' };
    let Some(at) = h.rfind(open) else {
        return false;
    };
    let stem = h[..at].trim_end();
    let unit = h[at + 1..h.len() - 1].trim();
    !stem.is_empty() && (stem == name || (!unit.is_empty() && format!("{stem}_{unit}") == name))
}

/// A warning per trial id that appears on more than one line, in the order of their first
/// line: ids that are numbers compare as numbers (`7` and `7.0` are one id), others as their
/// text (`T7`); an empty cell is no id. Every row counts, a bad one too: a repeat is a fault
/// of the log whichever row is kept.
fn repeated_trials(header: &[String], raw: &[(u64, Vec<String>)]) -> Vec<Warning> {
    let Some(t) = header.iter().position(|h| h == "trial") else {
        return Vec::new();
    };
    let mut ids: Vec<(String, Vec<u64>)> = Vec::new();
    let mut at: std::collections::HashMap<String, usize> = Default::default();
    for (line, f) in raw {
        let cell = f.get(t).map_or("", |c| c.trim());
        if cell.is_empty() {
            continue;
        }
        // + 0.0: -0 and 0 are one id.
        let id = parse_num(cell).map_or_else(|| cell.to_string(), |x| format!("{}", x + 0.0));
        match at.get(&id) {
            Some(&k) => ids[k].1.push(*line),
            None => {
                at.insert(id.clone(), ids.len());
                ids.push((id, vec![*line]));
            }
        }
    }
    ids.into_iter()
        .filter(|(_, lines)| lines.len() > 1)
        .map(|(id, lines)| {
            let list = line_list(&lines);
            Warning {
                problem: format!(
                    "trial {id} repeats: lines {list} (trial ids are expected to be unique)"
                ),
                lines,
            }
        })
        .collect()
}

/// `lines` as "2, 122".
fn line_list(lines: &[u64]) -> String {
    lines
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// A warning per row that repeats an earlier one cell for cell (cells trimmed), for a log
/// without `trial` (with it, [`repeated_trials`] names the lines). A log pasted twice read
/// without a word (review, session 50): its copies counted as replicates with no deviation
/// (a null log's noise floor 0.55 % became 0.11 %) and as independent feeds in the
/// screening (`fill_g` flagged at Holm p = 0.02).
fn repeated_rows(raw: &[(u64, Vec<String>)]) -> Vec<Warning> {
    let mut groups: Vec<Vec<u64>> = Vec::new();
    let mut at: std::collections::HashMap<Vec<&str>, usize> = Default::default();
    for (line, f) in raw {
        let key: Vec<&str> = f.iter().map(|c| c.trim()).collect();
        if key.iter().all(|c| c.is_empty()) {
            continue;
        }
        match at.get(&key) {
            Some(&k) => groups[k].push(*line),
            None => {
                at.insert(key, groups.len());
                groups.push(vec![*line]);
            }
        }
    }
    groups
        .into_iter()
        .filter(|lines| lines.len() > 1)
        .map(|lines| {
            let list = line_list(&lines);
            Warning {
                problem: format!(
                    "lines {list} are the same row, cell for cell (a feed copied twice?); \
                     each copy is read as a feed of its own"
                ),
                lines,
            }
        })
        .collect()
}

/// The error for a required column `name` not in `header`: when the header is one field
/// holding another separator (`;`, a tab), the file was read with the wrong one, and the
/// message says so instead of naming the first required column.
fn missing_column(header: &[String], origin: &str, name: &str) -> ValidationError {
    if header.len() == 1 {
        let h = &header[0];
        for (sep, called) in [(';', "semicolons"), ('\t', "tabs"), ('|', "bars")] {
            if h.contains(sep) {
                return ValidationError::Csv {
                    origin: origin.into(),
                    line: 1,
                    problem: format!(
                        "the header was read as one field ({h:?}): the file is separated by \
                         {called}, and a bench log's fields are separated by commas (decimal \
                         points, not commas)"
                    ),
                };
            }
        }
    }
    if let Some(k) = header.iter().position(|h| without_unit(h, name)) {
        return ValidationError::MissingColumnUnit {
            origin: origin.into(),
            column: name.to_string(),
            index: k + 1,
            header: header[k].clone(),
        };
    }
    ValidationError::MissingColumn {
        origin: origin.into(),
        column: name.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn abc() -> Vec<String> {
        vec!["A".into(), "B".into(), "C".into()]
    }

    #[test]
    fn bad_rows_carry_line_numbers_and_reasons() {
        let text = "class,baffle_mm,open_ms,measured_g,lot,fill_g\n\
                    A,28,800,600,L1,5000\n\
                    D,28,800,600,L1,5000\n\
                    B,x,800,600,L1,5000\n\
                    C,30,,600,L2,5000\n\
                    A,28,800,600,L2,lots\n\
                    A,28,800\n\
                    B,28,900,700,L2,4000\n";
        let d = read_csv_str(text, "t.csv", &abc()).unwrap();
        assert_eq!(d.rows.len(), 2);
        assert_eq!(d.rows[0].line, 2);
        assert_eq!(d.rows[1].line, 8);
        let lines: Vec<u64> = d.bad.iter().map(|b| b.line).collect();
        assert_eq!(lines, vec![3, 4, 5, 6, 7]);
        assert!(d.bad[0].problem.contains("unknown class \"D\""));
        assert!(d.bad[1].problem.contains("baffle_mm"));
        assert!(d.bad[2].problem.contains("missing value in `open_ms`"));
        assert!(d.bad[3].problem.contains("fill_g"));
        assert!(d.bad[4].problem.contains("fields"));
        assert_eq!(d.columns[0].kind, Kind::Text);
        assert_eq!(d.columns[1].kind, Kind::Numeric);
    }

    /// Excel's CRLF and an old Mac's lone CR number the lines as LF does, the header line 1:
    /// before, every bad row, good row and duplicate-row warning of a CRLF file was one line
    /// too low (a repeated first row was "the same row" as the header, line 1), and every
    /// line of a lone-CR file was line 1.
    #[test]
    fn crlf_and_cr_files_number_their_lines_as_lf_does() {
        let lf = "class,baffle_mm,open_ms,measured_g\n\
                  A,28,abc,300\n\
                  A,28,800,600\n\
                  \n\
                  Z,28,800,300\n\
                  B,28,900,700\n\
                  A,28,800\n\
                  A,28,800,600\n";
        for (ending, text) in [
            ("LF", lf.to_string()),
            ("CRLF", lf.replace('\n', "\r\n")),
            ("CR", lf.replace('\n', "\r")),
        ] {
            let d = read_csv_str(&text, "x.csv", &abc()).unwrap();
            let bad: Vec<u64> = d.bad.iter().map(|b| b.line).collect();
            assert_eq!(bad, vec![2, 5, 7], "{ending}: {}", d.bad_summary());
            assert!(d.bad[0].problem.contains("open_ms"), "{ending}");
            assert!(d.bad[1].problem.contains("unknown class \"Z\""), "{ending}");
            assert!(d.bad[2].problem.contains("3 fields"), "{ending}");
            let good: Vec<u64> = d.rows.iter().map(|r| r.line).collect();
            assert_eq!(good, vec![3, 6, 8], "{ending}");
            let warned: Vec<(&[u64], &str)> = d
                .warnings
                .iter()
                .map(|w| (&w.lines[..], w.problem.as_str()))
                .collect();
            assert_eq!(warned.len(), 1, "{ending}: {warned:?}");
            assert_eq!(warned[0].0, &[3, 8], "{ending}");
            assert!(
                warned[0].1.starts_with("lines 3, 8 are the same row"),
                "{ending}"
            );
        }
    }

    /// A byte that is not UTF-8 is placed on its line and column in a CRLF or lone-CR file
    /// as in an LF one (before, a lone-CR file put every such byte on line 1).
    #[test]
    fn a_bad_byte_has_the_same_line_with_any_line_ending() {
        let lf = b"class,baffle_mm,open_ms,measured_g,lot\nA,28,800,600,L1\nA,28,800,600,L\xb5\n";
        for ending in ["\n", "\r\n", "\r"] {
            let bytes: Vec<u8> = lf
                .split(|&b| b == b'\n')
                .collect::<Vec<_>>()
                .join(ending.as_bytes());
            let e = utf8(&bytes, "l.csv").unwrap_err().to_string();
            assert!(
                e.contains("line 3") && e.contains("0xB5 at column 15"),
                "{ending:?}: {e}"
            );
        }
    }

    #[test]
    fn missing_required_column_is_named() {
        let e = read_csv_str("class,baffle_mm,open_ms\nA,28,800\n", "x.csv", &abc()).unwrap_err();
        assert!(e.to_string().contains("measured_g"), "{e}");
    }

    /// Session 48: a `target_g` that is no ration is a bad row; a repeated trial id a
    /// warning with its lines; a unit after a required column's name the reason it is missing.
    #[test]
    fn targets_repeated_trials_and_units_in_header_names() {
        let text = "trial,class,baffle_mm,open_ms,measured_g,target_g\n\
                    1,A,28,800,600,500\n\
                    2,A,28,800,600,-5\n\
                    1,A,28,800,600,500\n\
                    3,A,28,800,600,0\n";
        let d = read_csv_str(text, "t.csv", &abc()).unwrap();
        assert_eq!(d.rows.len(), 2);
        let bad: Vec<(u64, &str)> = d.bad.iter().map(|b| (b.line, b.problem.as_str())).collect();
        assert_eq!(
            bad,
            vec![
                (3, "`target_g` = -5 must be > 0 (a ration in g)"),
                (5, "`target_g` = 0 must be > 0 (a ration in g)")
            ]
        );
        assert_eq!(d.warnings.len(), 1);
        assert_eq!(d.warnings[0].lines, vec![2, 4]);
        assert!(
            d.warnings[0]
                .problem
                .starts_with("trial 1 repeats: lines 2, 4")
        );

        // Text ids repeat too (they passed without a word); an empty id is none.
        let text = "trial,class,baffle_mm,open_ms,measured_g\n\
                    T1,A,28,800,600\n\
                    ,A,28,800,600\n\
                    T1,A,28,800,600\n\
                    ,A,28,800,600\n";
        let d = read_csv_str(text, "t.csv", &abc()).unwrap();
        let w: Vec<(&[u64], &str)> = d
            .warnings
            .iter()
            .map(|w| (&w.lines[..], w.problem.as_str()))
            .collect();
        assert_eq!(
            w,
            vec![(
                &[2, 4][..],
                "trial T1 repeats: lines 2, 4 (trial ids are expected to be unique)"
            )]
        );

        assert!(without_unit("mass_g (g)", "mass_g"));
        assert!(without_unit("target_g [g]", "target_g"));
        assert!(without_unit("open (ms)", "open_ms"));
        assert!(!without_unit("mass (g)", "measured_g"));
        assert!(!without_unit("(g)", "g"));
        assert!(!without_unit("measured_g", "measured_g"));
        let e = read_csv_str(
            "class,baffle_mm,open_ms,measured_g (g)\nA,28,800,600\n",
            "u.csv",
            &abc(),
        )
        .unwrap_err()
        .to_string();
        assert_eq!(
            e,
            "u.csv: line 1: missing required column `measured_g`: header column 4 is \
             `measured_g (g)`; write the name without its unit (`measured_g`)"
        );
    }

    /// One `n/a` among 120 numbers. Before session 43 the whole column became text, the
    /// screening skipped it as a text column with about as many values as rows, and a log
    /// whose residuals depended on it read "No significant discrepancy found".
    #[test]
    fn a_column_is_typed_by_most_of_its_cells_and_a_cell_that_does_not_fit_is_a_bad_row() {
        let mut text = String::from("class,baffle_mm,open_ms,measured_g,vibration_mm_s,lot\n");
        for i in 0..20 {
            let v = if i == 7 {
                "n/a".to_string()
            } else {
                format!("{}.5", i % 9)
            };
            let lot = if i == 3 {
                "12".to_string()
            } else {
                format!("L{}", i % 3)
            };
            text.push_str(&format!("A,28,800,{},{v},{lot}\n", 600 + i));
        }
        let d = read_csv_str(&text, "t.csv", &abc()).unwrap();
        assert_eq!(d.columns[0].kind, Kind::Numeric);
        // A number among text labels is a label.
        assert_eq!(d.columns[1].kind, Kind::Text);
        assert_eq!(d.rows.len(), 19);
        assert_eq!(d.bad.len(), 1);
        assert_eq!(d.bad[0].line, 9);
        assert_eq!(
            d.bad[0].problem,
            "`vibration_mm_s` = \"n/a\" is not a number"
        );
        // Half and half is no majority: text.
        let half = "class,baffle_mm,open_ms,measured_g,x\nA,28,800,600,1\nA,28,800,600,a\n";
        assert_eq!(
            read_csv_str(half, "h", &abc()).unwrap().columns[0].kind,
            Kind::Text
        );
    }

    /// Before session 52 an empty file said "missing required column `class`".
    #[test]
    fn an_empty_file_says_it_is_empty() {
        for text in ["", "\n", "  \n\r\n", "\u{feff}"] {
            let e = read_csv_str(text, "e.csv", &abc()).unwrap_err().to_string();
            assert!(
                e.starts_with("e.csv: line 1: the file is empty"),
                "{text:?}: {e}"
            );
            assert!(!e.contains("missing required column"), "{e}");
        }
        // A header with no rows is read (and refused later for its number of rows).
        let ds = read_csv_str("class,baffle_mm,open_ms,measured_g\n", "h.csv", &abc()).unwrap();
        assert!(ds.rows.is_empty() && ds.bad.is_empty());
        assert!(
            ds.bad_summary().starts_with("  none"),
            "{}",
            ds.bad_summary()
        );
    }

    /// Before session 43: "missing required column `class`" for a `;`-separated file, "empty
    /// column name in the header" without its place, and "cannot read: stream did not
    /// contain valid UTF-8" without a line for a Latin-1 byte.
    #[test]
    fn a_file_read_with_the_wrong_separator_encoding_or_header_says_which() {
        let semi = "class;baffle_mm;open_ms;measured_g\nA;28;800;600,5\n";
        let e = read_csv_str(semi, "s.csv", &abc()).unwrap_err().to_string();
        assert!(
            e.contains("line 1") && e.contains("read as one field") && e.contains("semicolons"),
            "{e}"
        );
        let trail = "class,baffle_mm,open_ms,measured_g,\nA,28,800,600,\n";
        let e = read_csv_str(trail, "t.csv", &abc())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("column 5 of 5, after `measured_g`") && e.contains("trailing comma"),
            "{e}"
        );
        let inner = "class,,open_ms,measured_g\nA,28,800,600\n";
        let e = read_csv_str(inner, "i.csv", &abc())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("column 2 of 4, after `class`") && !e.contains("trailing"),
            "{e}"
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("latin1.csv");
        let mut bytes = b"class,baffle_mm,open_ms,measured_g,lot\nA,28,800,600,L1\n".to_vec();
        bytes.extend_from_slice(b"A,28,800,600,L\xb5\n");
        std::fs::write(&path, bytes).unwrap();
        let e = read_csv(&path, &abc()).unwrap_err().to_string();
        assert!(
            e.contains("line 3") && e.contains("0xB5 at column 15"),
            "{e}"
        );
        assert!(e.contains("not UTF-8"), "{e}");
    }
}
