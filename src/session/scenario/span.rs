//! Where a key or a value sits in a scenario's TOML text, so that an error found after
//! parsing (a value out of bounds, a type the reader refused) can name the file, the line and
//! the column.
//!
//! The positions are the toml crate's own: [`toml::de::DeTable::parse`] keeps the byte span
//! of every key and value, in `[table]` and `[[array]]` headers, dotted keys, inline tables
//! and arrays alike. This module only walks that tree and turns byte offsets into lines and
//! columns.

use std::ops::Range;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// A 1-based line and column (in characters) in a text; both 0 when unknown.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Location {
    /// 1-based line, 0 when unknown.
    pub line: usize,
    /// 1-based column in characters, 0 when unknown.
    pub column: usize,
}

impl Location {
    /// The line and column of byte `offset` in `text` (clamped to the text).
    pub fn of_offset(text: &str, offset: usize) -> Location {
        let mut offset = offset.min(text.len());
        while !text.is_char_boundary(offset) {
            offset -= 1;
        }
        let before = &text[..offset];
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        Location {
            line: before.matches('\n').count() + 1,
            column: before[line_start..].chars().count() + 1,
        }
    }
}

/// One step of a key path: a key in a table or an index in an array.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Step {
    /// A key of a table.
    Key(String),
    /// An element of an array (an array of tables included).
    Index(usize),
}

/// Splits a path as the scenario's checks write it, `a.b[2].c`, into its steps. Keys are
/// bare (letters, digits, `_` and `-`), as every scenario key is.
pub fn parse_path(path: &str) -> Vec<Step> {
    let mut steps = Vec::new();
    for part in path.split('.') {
        let (key, mut rest) = part.split_once('[').map_or((part, ""), |(k, r)| (k, r));
        if !key.is_empty() {
            steps.push(Step::Key(key.to_string()));
        }
        while let Some((index, after)) = rest.split_once(']') {
            if let Ok(i) = index.parse() {
                steps.push(Step::Index(i));
            }
            rest = after.strip_prefix('[').unwrap_or(after);
        }
    }
    steps
}

/// The dotted key of `steps`, without array indices: `contact.stiffness_n_per_m`.
pub fn key_of(steps: &[Step]) -> String {
    let keys: Vec<String> = steps
        .iter()
        .filter_map(|s| match s {
            Step::Key(k) => Some(quote_key(k)),
            Step::Index(_) => None,
        })
        .collect();
    keys.join(".")
}

/// A key as TOML writes it: bare when it can be, else quoted with escapes (control
/// characters never reach a terminal raw).
fn quote_key(k: &str) -> String {
    let bare = !k.is_empty()
        && k.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if bare {
        k.to_string()
    } else {
        format!("{k:?}")
    }
}

/// `steps` written back as a path, indices included: `start.tilt_deg[1]`.
pub fn path_of(steps: &[Step]) -> String {
    let mut out = String::new();
    for s in steps {
        match s {
            Step::Key(k) => {
                if !out.is_empty() {
                    out.push('.');
                }
                out.push_str(&quote_key(k));
            }
            Step::Index(i) => out.push_str(&format!("[{i}]")),
        }
    }
    out
}

/// A parsed TOML document with the spans of its keys and values.
#[derive(Debug)]
pub struct Document<'i> {
    text: &'i str,
    /// `None` when the text is not valid TOML (then nothing can be located).
    root: Option<Spanned<DeTable<'i>>>,
}

impl<'i> Document<'i> {
    /// Parses `text`; a text that is not TOML gives a document where nothing is found.
    pub fn parse(text: &'i str) -> Document<'i> {
        Document {
            text,
            root: DeTable::parse(text).ok(),
        }
    }

    /// Where `steps` is written: the value of a key or the element of an array (for a table,
    /// its `[header]`, its inline `{` or its first dotted key). A path that is not written
    /// out (a default) gives the closest enclosing key or table that is; nothing written at
    /// all gives the unknown location.
    pub fn locate(&self, steps: &[Step]) -> Location {
        let Some(root) = &self.root else {
            return Location::default();
        };
        // `None` stands for the root table.
        let mut current: Option<&Spanned<DeValue<'_>>> = None;
        for step in steps {
            let next = match step {
                Step::Key(k) => current
                    .map_or(Some(root.get_ref()), |v| v.get_ref().as_table())
                    .and_then(|t| t.iter().find(|(key, _)| key.get_ref() == k))
                    .map(|(_, v)| v),
                Step::Index(i) => current
                    .and_then(|v| v.get_ref().as_array())
                    .and_then(|a| a.get(*i)),
            };
            let Some(next) = next else { break };
            current = Some(next);
        }
        current.map_or(Location::default(), |v| {
            Location::of_offset(self.text, v.span().start)
        })
    }

    /// The path (indices included) of the key or value whose span is exactly `span`, the
    /// deepest one when several share it (an implicit table and its first key).
    pub fn path_at(&self, span: Range<usize>) -> Option<Vec<Step>> {
        let root = self.root.as_ref()?;
        let mut found = None;
        let mut steps = Vec::new();
        find_in_table(root.get_ref(), &span, &mut steps, &mut found);
        found
    }
}

impl Document<'_> {
    /// Every array written in the document, as (path, number of elements), outer arrays
    /// before the arrays inside them.
    pub fn arrays(&self) -> Vec<(Vec<Step>, usize)> {
        let mut found = Vec::new();
        if let Some(root) = &self.root {
            arrays_in_table(root.get_ref(), &mut Vec::new(), &mut found);
        }
        found
    }
}

fn arrays_in_table(t: &DeTable<'_>, steps: &mut Vec<Step>, found: &mut Vec<(Vec<Step>, usize)>) {
    for (key, v) in t.iter() {
        steps.push(Step::Key(key.get_ref().to_string()));
        arrays_in(v.get_ref(), steps, found);
        steps.pop();
    }
}

fn arrays_in(value: &DeValue<'_>, steps: &mut Vec<Step>, found: &mut Vec<(Vec<Step>, usize)>) {
    match value {
        DeValue::Table(t) => arrays_in_table(t, steps, found),
        DeValue::Array(a) => {
            found.push((steps.clone(), a.len()));
            for (i, element) in a.iter().enumerate() {
                steps.push(Step::Index(i));
                arrays_in(element.get_ref(), steps, found);
                steps.pop();
            }
        }
        _ => {}
    }
}

fn find_in_table(
    table: &DeTable<'_>,
    span: &Range<usize>,
    steps: &mut Vec<Step>,
    found: &mut Option<Vec<Step>>,
) {
    for (key, value) in table.iter() {
        steps.push(Step::Key(key.get_ref().to_string()));
        if key.span() == *span || value.span() == *span {
            *found = Some(steps.clone());
        }
        find_in_value(value.get_ref(), span, steps, found);
        steps.pop();
    }
}

fn find_in_value(
    value: &DeValue<'_>,
    span: &Range<usize>,
    steps: &mut Vec<Step>,
    found: &mut Option<Vec<Step>>,
) {
    match value {
        DeValue::Table(t) => find_in_table(t, span, steps, found),
        DeValue::Array(a) => {
            for (i, element) in a.iter().enumerate() {
                steps.push(Step::Index(i));
                if element.span() == *span {
                    *found = Some(steps.clone());
                }
                find_in_value(element.get_ref(), span, steps, found);
                steps.pop();
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(doc: &str, path: &str) -> (usize, usize) {
        let l = Document::parse(doc).locate(&parse_path(path));
        (l.line, l.column)
    }

    const DOC: &str = "name = \"x\"\n\n[contact]\n# comment\nstiffness_n_per_m = 3000 # N/m\n\n\
        [surface.pose]\nposition_m = [0, 0, 0]\n[policy]\nm_d = { x = 1, y = 2 }\narm.tau_s = 0.05\n\
        [[probe]]\nk = 1\n[[probe]]\nk = 2\nlist = [\n  1,\n  2,\n]\n";

    #[test]
    fn finds_values_in_tables_inline_tables_dotted_keys_and_arrays_of_tables() {
        let cases: &[(&str, (usize, usize))] = &[
            ("name", (1, 8)),
            ("contact.stiffness_n_per_m", (5, 21)),
            ("surface.pose.position_m", (8, 14)),
            ("surface.pose.position_m[2]", (8, 21)),
            ("policy.m_d", (10, 7)),
            ("policy.m_d.y", (10, 20)),
            ("policy.arm.tau_s", (11, 13)),
            ("probe[0].k", (13, 5)),
            ("probe[1].k", (15, 5)),
            ("probe[1].list[1]", (18, 3)),
        ];
        for (path, want) in cases {
            assert_eq!(at(DOC, path), *want, "{path}");
        }
    }

    #[test]
    fn a_default_falls_back_to_the_closest_enclosing_table_that_is_written() {
        assert_eq!(at(DOC, "contact.damping_n_s_per_m"), (3, 1));
        assert_eq!(at(DOC, "surface.shape.radius_m").0, 7);
        assert_eq!(at(DOC, "probe[1].missing"), (14, 1));
        assert_eq!(at(DOC, "probe[7].k").0, 12);
        assert_eq!(at(DOC, "nothing.here"), (0, 0));
        assert_eq!(at("not = = toml", "not"), (0, 0));
    }

    #[test]
    fn a_header_inside_a_multiline_string_is_not_a_table() {
        let doc = "description = \"\"\"\n[contact]\nstiffness_n_per_m = 1\n\"\"\"\n\
            stiffness_n_per_m = 2\n[contact]\nstiffness_n_per_m = 3\n";
        assert_eq!(at(doc, "contact.stiffness_n_per_m"), (7, 21));
        assert_eq!(at(doc, "stiffness_n_per_m"), (5, 21));
    }

    #[test]
    fn spans_map_back_to_the_path_that_holds_them() {
        let d = Document::parse(DOC);
        let find = |needle: &str, nth: usize| {
            let start = DOC.match_indices(needle).nth(nth).map_or(0, |(i, _)| i);
            d.path_at(start..start + needle.len()).map(|s| path_of(&s))
        };
        assert_eq!(
            find("3000", 0).as_deref(),
            Some("contact.stiffness_n_per_m")
        );
        assert_eq!(
            find("stiffness_n_per_m", 0).as_deref(),
            Some("contact.stiffness_n_per_m")
        );
        assert_eq!(find("k", 1).as_deref(), Some("probe[1].k"));
        assert_eq!(find("2", 0).as_deref(), Some("policy.m_d.y"));
        assert_eq!(find("0.05", 0).as_deref(), Some("policy.arm.tau_s"));
        assert_eq!(find("nowhere", 0), None);
    }

    #[test]
    fn every_array_is_listed_with_its_length() {
        let arrays: Vec<(String, usize)> = Document::parse(DOC)
            .arrays()
            .into_iter()
            .map(|(steps, n)| (path_of(&steps), n))
            .collect();
        let want = [
            ("probe", 2),
            ("probe[1].list", 2),
            ("surface.pose.position_m", 3),
        ];
        let want: Vec<(String, usize)> = want.iter().map(|(p, n)| (p.to_string(), *n)).collect();
        assert_eq!(arrays, want);
    }

    #[test]
    fn paths_split_into_keys_and_indices_and_back() {
        let steps = parse_path("a.b[2][3].c");
        assert_eq!(
            steps,
            vec![
                Step::Key("a".into()),
                Step::Key("b".into()),
                Step::Index(2),
                Step::Index(3),
                Step::Key("c".into())
            ]
        );
        assert_eq!(path_of(&steps), "a.b[2][3].c");
        assert_eq!(key_of(&steps), "a.b.c");
        assert_eq!(
            key_of(&[Step::Key("odd\u{1b}key".into())]),
            "\"odd\\u{1b}key\""
        );
    }

    #[test]
    fn columns_count_characters_not_bytes() {
        assert_eq!(
            Location::of_offset("é = 1\nkey = 2", 12),
            Location { line: 2, column: 6 }
        );
        assert_eq!(
            Location::of_offset("ab", 99),
            Location { line: 1, column: 3 }
        );
    }
}
