//! Finding where a dotted key sits in a TOML document, so a validation error found after
//! parsing can still name the file and line.

/// The 1-based line of `path` (e.g. `["contact", "stiffness_n_per_m"]`) in `text`, or of the
/// closest enclosing table header when the key itself is not written out (a default).
///
/// Handles `[table]` / `[[array]]` headers, dotted keys (`a.b = 1`), inline tables on one line
/// and quoted keys; it is a locator for error messages, not a TOML parser.
pub fn locate(text: &str, path: &[&str]) -> Option<usize> {
    let mut table: Vec<String> = Vec::new();
    let mut best: Option<(usize, usize)> = None; // (matched depth, line)
    for (i, raw) in text.lines().enumerate() {
        let line = strip_comment(raw).trim();
        if line.is_empty() {
            continue;
        }
        if let Some(h) = line
            .strip_prefix("[[")
            .and_then(|l| l.strip_suffix("]]"))
            .or_else(|| line.strip_prefix('[').and_then(|l| l.strip_suffix(']')))
        {
            table = split_key(h);
            let depth = common_prefix(&table, path);
            if depth == table.len() && best.is_none_or(|(d, _)| depth > d) {
                best = Some((depth, i + 1));
            }
            continue;
        }
        let Some((k, v)) = line.split_once('=') else {
            continue;
        };
        let mut full = table.clone();
        full.extend(split_key(k));
        let depth = common_prefix(&full, path);
        if depth == full.len() && depth > best.map_or(0, |(d, _)| d) {
            best = Some((depth, i + 1));
        }
        // An inline table `key = { a = 1, b = 2 }` holding the rest of the path.
        if depth == full.len() && depth < path.len() && v.trim_start().starts_with('{') {
            let rest = path[depth];
            if v.contains(&format!("{rest} =")) || v.contains(&format!("{rest}=")) {
                best = Some((path.len(), i + 1));
            }
        }
    }
    best.map(|(_, l)| l)
}

fn strip_comment(line: &str) -> &str {
    let mut in_str: Option<char> = None;
    for (i, c) in line.char_indices() {
        match (in_str, c) {
            (None, '#') => return &line[..i],
            (None, '"' | '\'') => in_str = Some(c),
            (Some(q), c) if c == q => in_str = None,
            _ => {}
        }
    }
    line
}

fn split_key(k: &str) -> Vec<String> {
    k.split('.')
        .map(|p| p.trim().trim_matches('"').trim_matches('\'').to_string())
        .collect()
}

fn common_prefix(a: &[String], b: &[&str]) -> usize {
    a.iter()
        .zip(b)
        .take_while(|(x, y)| x.as_str() == **y)
        .count()
}

#[cfg(test)]
mod tests {
    use super::locate;

    const DOC: &str = "name = \"x\"\n\n[contact]\n# comment\nstiffness_n_per_m = 3000 # N/m\n\n[surface.pose]\nposition_m = [0, 0, 0]\n[policy]\nm_d = { x = 1, y = 2 }\narm.tau_s = 0.05\n";

    #[test]
    fn finds_keys_tables_inline_tables_and_dotted_keys() {
        assert_eq!(locate(DOC, &["name"]), Some(1));
        assert_eq!(locate(DOC, &["contact", "stiffness_n_per_m"]), Some(5));
        assert_eq!(locate(DOC, &["surface", "pose", "position_m"]), Some(8));
        assert_eq!(locate(DOC, &["policy", "m_d", "y"]), Some(10));
        assert_eq!(locate(DOC, &["policy", "arm", "tau_s"]), Some(11));
    }

    #[test]
    fn falls_back_to_the_enclosing_table_for_defaults() {
        assert_eq!(locate(DOC, &["contact", "damping_n_s_per_m"]), Some(3));
        assert_eq!(locate(DOC, &["nothing", "here"]), None);
    }
}
