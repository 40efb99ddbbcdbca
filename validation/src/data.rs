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

/// Whether an extra column is numeric (every good row parses) or text.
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
#[derive(Debug, Clone, PartialEq)]
pub struct BadRow {
    pub line: u64,
    pub problem: String,
}

/// A parsed bench log.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub origin: String,
    pub columns: Vec<Column>,
    pub rows: Vec<Row>,
    pub bad: Vec<BadRow>,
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

    /// Human summary of the bad rows, one per line.
    pub fn bad_summary(&self) -> String {
        self.bad
            .iter()
            .map(|b| format!("  line {}: {}", b.line, b.problem))
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// Reads a bench log from a file. `classes` are the class names accepted.
pub fn read_csv(path: &Path, classes: &[String]) -> Result<Dataset, ValidationError> {
    let text = std::fs::read_to_string(path).map_err(|error| ValidationError::Io {
        path: path.display().to_string(),
        error,
    })?;
    read_csv_str(&text, &path.display().to_string(), classes)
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
    for h in &header {
        if h.is_empty() {
            return Err(ValidationError::Csv {
                origin: origin.into(),
                line: 1,
                problem: "empty column name in the header".into(),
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
        req[k] = idx(name).ok_or_else(|| ValidationError::MissingColumn {
            origin: origin.into(),
            column: name.to_string(),
        })?;
    }
    let extra_idx: Vec<usize> = (0..header.len()).filter(|i| !req.contains(i)).collect();

    // First pass: raw records with their line numbers.
    let mut raw: Vec<(u64, Vec<String>)> = Vec::new();
    let mut bad = Vec::new();
    for rec in rdr.records() {
        match rec {
            Ok(r) => {
                let line = r.position().map(|p| p.line()).unwrap_or(0);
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
                let line = e.position().map(|p| p.line()).unwrap_or(0);
                bad.push(BadRow {
                    line,
                    problem: e.to_string(),
                });
            }
        }
    }

    // Column kinds: known numeric columns are numeric; other extras are numeric when every
    // non-empty value parses, text otherwise.
    let columns: Vec<Column> = extra_idx
        .iter()
        .map(|&i| {
            let name = header[i].clone();
            let numeric = KNOWN_NUMERIC.contains(&name.as_str())
                || raw
                    .iter()
                    .filter(|(_, f)| !f[i].is_empty())
                    .all(|(_, f)| parse_num(&f[i]).is_some());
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
    })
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

    #[test]
    fn missing_required_column_is_named() {
        let e = read_csv_str("class,baffle_mm,open_ms\nA,28,800\n", "x.csv", &abc()).unwrap_err();
        assert!(e.to_string().contains("measured_g"), "{e}");
    }
}
