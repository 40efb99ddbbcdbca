//! Where a byte offset of a TOML text is: its line, column and the dotted path of the field
//! there, for one-line parse errors of the station file, its `[bus]` section and the rate
//! tables (`file:line:column: field: message`). Here, in the lowest crate all of them link.

/// Where a byte offset of a TOML text is: its 1-based line and column (in characters) and
/// the dotted path of the field there ([`toml_location`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TomlLocation {
    pub line: usize,
    pub column: usize,
    pub field: String,
}

/// The line, column and field of the byte offset `at` of `text`, for parse errors of a
/// station file, its `[bus]` section and a rate table. The field is best effort:
/// the enclosing table's header and the line's key; an array of tables with its index
/// (`bus.line[1].baud`); a header line names its table. An error the parser could not place
/// inside an array of tables (a table a deserializer buffers whole; since session 52 the
/// `[[bus.line]]` tables are read key by key and their errors placed at their values) is
/// reported at the array's first header, so at an array's header the array is named, not
/// an element. Comments after a header are not part of its name.
pub fn toml_location(text: &str, at: usize) -> TomlLocation {
    let (line, column, line_start) = position(text, at);
    // At an array of tables' header the parser may stand for any of its elements: the
    // array is named, without an index.
    let first_line = text[line_start..].lines().next().unwrap_or("");
    let field = match header_name(first_line) {
        Some((name, true)) => name,
        _ => field_at(text, line_start),
    };
    TomlLocation {
        line,
        column,
        field,
    }
}

/// The 1-based line and column (in characters) of the byte offset `at` of `text`, for a
/// place whose field is known otherwise (a checked value's span, `src/config.rs`).
pub fn toml_line_column(text: &str, at: usize) -> (usize, usize) {
    let (line, column, _) = position(text, at);
    (line, column)
}

/// Line, column and the byte offset of the line's start, of `at` (moved back to a character
/// boundary).
fn position(text: &str, at: usize) -> (usize, usize, usize) {
    let start = at.min(text.len());
    let start = (0..=start)
        .rev()
        .find(|&i| text.is_char_boundary(i))
        .unwrap_or(0);
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    (
        text[..start].matches('\n').count() + 1,
        text[line_start..start].chars().count() + 1,
        line_start,
    )
}

/// A table header's name and whether it is an array of tables (`[[...]]`), in any of TOML's
/// spellings of it (`[[ entry ]]`, `[["entry"]]`); `None` for a line that is not a header. A
/// comment after the header is not part of the name.
pub fn header_name(line: &str) -> Option<(String, bool)> {
    let t = line.trim_start();
    let (rest, close, array) = match t.strip_prefix("[[") {
        Some(r) => (r, "]]", true),
        None => (t.strip_prefix('[')?, "]", false),
    };
    let end = rest.find(close)?;
    let name: String = rest[..end]
        .chars()
        .filter(|c| !c.is_whitespace() && *c != '"' && *c != '\'')
        .collect();
    (!name.is_empty()).then_some((name, array))
}

/// The dotted path of the key on the line starting at `line_start` (see [`toml_location`]).
pub fn field_at(text: &str, line_start: usize) -> String {
    // The table a line is in, with the index of an array of tables' element.
    let table_of = |lines: &[&str]| -> String {
        let Some((k, (name, array))) = lines
            .iter()
            .enumerate()
            .rev()
            .find_map(|(k, l)| header_name(l).map(|h| (k, h)))
        else {
            return String::new();
        };
        if !array {
            return name;
        }
        let index = lines[..k]
            .iter()
            .filter(|l| header_name(l) == Some((name.clone(), true)))
            .count();
        format!("{name}[{index}]")
    };
    let before: Vec<&str> = text[..line_start].lines().collect();
    let line = text[line_start..].lines().next().unwrap_or("");
    if header_name(line).is_some() {
        let mut with_header = before;
        with_header.push(line);
        return table_of(&with_header);
    }
    let table = table_of(&before);
    let key = match line.split_once('=') {
        Some((k, _)) => k.trim(),
        None => "",
    };
    match (table.is_empty(), key.is_empty()) {
        (_, true) => table,
        (true, false) => key.to_string(),
        (false, false) => format!("{table}.{key}"),
    }
}
