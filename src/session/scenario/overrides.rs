//! One scenario key set to another value, as `hilbench run --set KEY=VALUE` and the cells of
//! `hilbench sweep` ask for it.
//!
//! The scenario's TOML is parsed to a [`toml::Value`], each key is set, and the text written
//! back is loaded again through [`Scenario::from_toml_str`], so an unknown key, a value of the
//! wrong type or out of its bounds gets the loader's own error (with the key, not a line of
//! the rewritten text, which nobody has seen). The result is the scenario the run records:
//! its `text` is the rewritten TOML.
//!
//! A key is dotted, with array elements in brackets: `policy.f_dz_n`, `seed`,
//! `start.tilt_deg[1]`. A key the scenario file leaves out is set all the same (the loader
//! knows its default); an element of an array the file leaves out is set in a copy of the
//! default array. A whole number given for a key that holds a float is that float
//! (`policy.f_dz_n=5`), and a float with no fraction given for a key that holds an integer is
//! that integer (`seed=3.0`), so every number a sweep draws is written the one way.

use super::{LoadedScenario, Scenario, ScenarioError, span};

/// One key of a scenario and the value it is set to.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// The dotted key, array indices in brackets (`start.tilt_deg[1]`).
    pub key: String,
    /// The value.
    pub value: toml::Value,
}

/// An override that cannot be applied.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OverrideError {
    /// `KEY=VALUE` is not written as such.
    #[error("`{text}`: expected KEY=VALUE, e.g. policy.f_dz_n=5 or start.tilt_deg[1]=-10")]
    Syntax {
        /// What was given.
        text: String,
    },
    /// The key is not a dotted key.
    #[error(
        "`{key}`: not a scenario key: expected dotted names of letters, digits, `_` and `-`, \
         array elements in brackets (policy.f_dz_n, start.tilt_deg[1])"
    )]
    Key {
        /// The key given.
        key: String,
    },
    /// The key runs through a value that has no keys or elements, or past an array's end.
    #[error("{key}: {message}")]
    Path {
        /// The key given.
        key: String,
        /// What is in the way.
        message: String,
    },
    /// The scenario with the overrides does not load.
    #[error("{origin} with {overrides}: {message}")]
    Rejected {
        /// The scenario's origin.
        origin: String,
        /// The overrides, `KEY=VALUE` separated by spaces.
        overrides: String,
        /// The loader's error, the key first.
        message: String,
    },
}

impl Override {
    /// `KEY=VALUE`. The value is a TOML value (`5`, `0.3`, `"paper"`, `[1.0, 2.0]`, `true`);
    /// anything that is not one is a string (`contact.model=paper`).
    pub fn parse(text: &str) -> Result<Override, OverrideError> {
        let Some((key, value)) = text.split_once('=') else {
            return Err(OverrideError::Syntax {
                text: super::escape_controls(text),
            });
        };
        let key = key.trim();
        let value = value.trim();
        if value.is_empty() {
            return Err(OverrideError::Syntax {
                text: super::escape_controls(text),
            });
        }
        steps(key)?;
        let value = value
            .parse::<toml::Value>()
            .unwrap_or_else(|_| toml::Value::String(value.to_string()));
        Ok(Override {
            key: key.to_string(),
            value,
        })
    }

    /// `key` set to the number `value`.
    pub fn number(key: &str, value: f64) -> Override {
        Override {
            key: key.to_string(),
            value: toml::Value::Float(value),
        }
    }

    /// The value as [`Override::parse`] reads it back to the same value: numbers short and
    /// exact (`5`, `0.3`, `1e-7`), a string bare unless it would read as something else.
    pub fn value_text(&self) -> String {
        value_text(&self.value)
    }

    /// `KEY=VALUE`, as [`Override::parse`] reads it back.
    pub fn to_arg(&self) -> String {
        format!("{}={}", self.key, self.value_text())
    }
}

impl std::fmt::Display for Override {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.to_arg())
    }
}

impl std::str::FromStr for Override {
    type Err = OverrideError;
    fn from_str(s: &str) -> Result<Override, OverrideError> {
        Override::parse(s)
    }
}

/// `v` written so that [`Override::parse`] gives `v` back.
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(x) => number_text(*x),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::String(s) => {
            let bare = !s.is_empty()
                && s.parse::<toml::Value>().is_err()
                && s.chars()
                    .all(|c| c.is_ascii_graphic() && c != '"' && c != '\'');
            if bare { s.clone() } else { v.to_string() }
        }
        other => other.to_string(),
    }
}

/// A float, shortest and exact: whole numbers without a fraction (`5`), exponent form where
/// the plain form is long and the exponent form shorter (`1e-12`, `1e300`).
pub fn number_text(x: f64) -> String {
    if !x.is_finite() {
        return toml::Value::Float(x).to_string();
    }
    let (plain, exponent) = (format!("{x}"), format!("{x:e}"));
    if plain.len() > 12 && exponent.len() < plain.len() {
        exponent
    } else {
        plain
    }
}

/// The steps of `key`, or why it is not a key.
fn steps(key: &str) -> Result<Vec<span::Step>, OverrideError> {
    let bad = || OverrideError::Key {
        key: super::escape_controls(key),
    };
    let name_ok = |n: &str| {
        !n.is_empty()
            && n.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    };
    let mut out = Vec::new();
    for part in key.split('.') {
        let (name, mut rest) = part.split_once('[').map_or((part, ""), |(n, r)| (n, r));
        if !name_ok(name) {
            return Err(bad());
        }
        out.push(span::Step::Key(name.to_string()));
        if part.contains('[') {
            loop {
                let (index, after) = rest.split_once(']').ok_or_else(bad)?;
                out.push(span::Step::Index(index.parse().map_err(|_| bad())?));
                if after.is_empty() {
                    break;
                }
                rest = after.strip_prefix('[').ok_or_else(bad)?;
            }
        }
    }
    Ok(out)
}

/// The value `key` holds in `loaded` with every key written out (defaults included), or
/// `None` when it holds none there: an optional key left unset, or no key of the scenario
/// at all (the loader says which when the key is set).
pub fn current_value(
    loaded: &LoadedScenario,
    key: &str,
) -> Result<Option<toml::Value>, OverrideError> {
    let steps = steps(key)?;
    let full = full_value(&loaded.scenario);
    Ok(lookup(full.as_ref(), &steps).cloned())
}

/// Every key of `scenario` written out, as a TOML value (`None` for a scenario TOML cannot
/// hold, such as a seed above `i64::MAX`).
fn full_value(scenario: &Scenario) -> Option<toml::Value> {
    toml::Value::try_from(scenario).ok()
}

/// The value at `steps` under `root`.
fn lookup<'v>(root: Option<&'v toml::Value>, steps: &[span::Step]) -> Option<&'v toml::Value> {
    let mut at = root;
    for step in steps {
        at = at.and_then(|v| match step {
            span::Step::Key(k) => v.as_table().and_then(|t| t.get(k)),
            span::Step::Index(i) => v.as_array().and_then(|a| a.get(*i)),
        });
    }
    at
}

/// `loaded` with every override applied in order, loaded again (see the module docs).
pub fn apply(
    loaded: &LoadedScenario,
    overrides: &[Override],
) -> Result<LoadedScenario, OverrideError> {
    if overrides.is_empty() {
        return Ok(loaded.clone());
    }
    let full = full_value(&loaded.scenario);
    let said = overrides
        .iter()
        .map(Override::to_arg)
        .collect::<Vec<_>>()
        .join(" ");
    let rejected = |message: String| OverrideError::Rejected {
        origin: loaded.origin.clone(),
        overrides: super::escape_controls(&said),
        message,
    };
    let mut doc: toml::Value = loaded
        .text
        .parse::<toml::Table>()
        .map(toml::Value::Table)
        .map_err(|e| rejected(format!("the scenario's text is not TOML: {e}")))?;
    for o in overrides {
        let steps = steps(&o.key)?;
        set(&mut doc, full.as_ref(), &steps, &o.key, &o.value)?;
    }
    let text = toml::to_string(&doc)
        .map_err(|e| rejected(format!("cannot write the scenario back as TOML: {e}")))?;
    match Scenario::from_toml_str(&text, &loaded.origin) {
        Ok(mut done) => {
            done.origin = loaded.origin.clone();
            Ok(done)
        }
        Err(ScenarioError::Invalid { key, message, .. }) => {
            Err(rejected(format!("{key}: {message}")))
        }
        Err(ScenarioError::Parse { message, .. }) => Err(rejected(message)),
        Err(other) => Err(rejected(other.to_string())),
    }
}

/// Sets the value at `steps` in `doc`, creating tables the text leaves out and copying the
/// default array where the text leaves one out (from `full`, every key written out).
fn set(
    doc: &mut toml::Value,
    full: Option<&toml::Value>,
    steps: &[span::Step],
    key: &str,
    value: &toml::Value,
) -> Result<(), OverrideError> {
    let path_error = |k: usize, message: String| OverrideError::Path {
        key: key.to_string(),
        message: format!("{}: {message}", span::path_of(&steps[..k])),
    };
    let mut at = doc;
    for (k, step) in steps.iter().enumerate() {
        let last = k + 1 == steps.len();
        let default_here = lookup(full, &steps[..=k]);
        let slot: &mut toml::Value = match step {
            span::Step::Key(name) => {
                let kind = kind(at);
                let Some(table) = at.as_table_mut() else {
                    return Err(path_error(k, format!("is {kind}, which has no keys")));
                };
                if !table.contains_key(name) {
                    let fill = if last {
                        value.clone()
                    } else {
                        match (default_here, &steps[k + 1]) {
                            (Some(d), _) => d.clone(),
                            (None, span::Step::Key(_)) => toml::Value::Table(toml::Table::new()),
                            (None, span::Step::Index(_)) => {
                                return Err(OverrideError::Path {
                                    key: key.to_string(),
                                    message: format!(
                                        "{}: no array here to take an element of",
                                        span::path_of(&steps[..=k])
                                    ),
                                });
                            }
                        }
                    };
                    table.insert(name.clone(), fill);
                }
                table.get_mut(name).expect("inserted above")
            }
            span::Step::Index(i) => {
                let kind = kind(at);
                let Some(array) = at.as_array_mut() else {
                    return Err(path_error(k, format!("is {kind}, which has no elements")));
                };
                let len = array.len();
                let Some(element) = array.get_mut(*i) else {
                    return Err(path_error(
                        k,
                        format!(
                            "has {len} element{} ([0] to [{}]); [{i}] is past its end",
                            if len == 1 { "" } else { "s" },
                            len.saturating_sub(1)
                        ),
                    ));
                };
                element
            }
        };
        if last {
            *slot = coerce(value, default_here.or(Some(&*slot)), key)?;
            return Ok(());
        }
        at = slot;
    }
    Ok(())
}

/// `value` in the number type `like` holds (see the module docs).
fn coerce(
    value: &toml::Value,
    like: Option<&toml::Value>,
    key: &str,
) -> Result<toml::Value, OverrideError> {
    Ok(match (value, like) {
        (toml::Value::Integer(i), Some(toml::Value::Float(_))) => toml::Value::Float(*i as f64),
        (toml::Value::Float(x), Some(toml::Value::Integer(_))) => {
            if x.fract() == 0.0 && x.abs() < 9.0e15 {
                toml::Value::Integer(*x as i64)
            } else {
                return Err(OverrideError::Path {
                    key: key.to_string(),
                    message: format!("takes a whole number; {} is not one", number_text(*x)),
                });
            }
        }
        (v, _) => v.clone(),
    })
}

/// What a value is, in words.
pub fn kind(v: &toml::Value) -> &'static str {
    match v {
        toml::Value::String(_) => "a string",
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a float",
        toml::Value::Boolean(_) => "a boolean",
        toml::Value::Datetime(_) => "a date",
        toml::Value::Array(_) => "an array",
        toml::Value::Table(_) => "a table",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bottle() -> LoadedScenario {
        Scenario::resolve("bottle").unwrap()
    }

    #[test]
    fn set_keys_reach_the_scenario_and_numbers_take_the_key_type() {
        let loaded = bottle();
        let sets = [
            Override::parse("policy.f_dz_n=4").unwrap(),
            Override::parse("seed=3.0").unwrap(),
            Override::parse("start.tilt_deg[1]=-10").unwrap(),
            Override::parse("contact.model=paper").unwrap(),
            Override::parse("bus.latency_ticks=2").unwrap(),
        ];
        let done = apply(&loaded, &sets).unwrap();
        let s = &done.scenario;
        assert_eq!(s.policy.f_dz_n, 4.0);
        assert_eq!(s.seed, 3);
        assert_eq!(s.start.tilt_deg, [4.0, -10.0]);
        assert_eq!(
            s.contact.model,
            firmware_sim::plant::contact::ModelKind::Paper
        );
        assert_eq!(s.bus.latency_ticks, 2);
        assert_eq!(done.origin, "builtin:bottle");
        // Untouched keys keep their values.
        assert_eq!(s.duration_s, loaded.scenario.duration_s);
        assert_eq!(s.acceptance, loaded.scenario.acceptance);
    }

    #[test]
    fn values_read_back_as_written() {
        for text in [
            "a.b=5",
            "a.b=0.3",
            "a.b=1e-7",
            "a.b=1e-12",
            "a.b=-2.5",
            "a.b=paper",
            "a.b=\"true\"",
            "a.b=[1.0, 2.0]",
        ] {
            let o = Override::parse(text).unwrap();
            let again = Override::parse(&o.to_arg()).unwrap();
            assert_eq!(o, again, "{text} -> {}", o.to_arg());
        }
        assert_eq!(Override::number("k", 5.0).to_arg(), "k=5");
        assert_eq!(
            Override::number("k", 0.1 + 0.2).to_arg(),
            "k=0.30000000000000004"
        );
        assert_eq!(Override::number("k", 1e-7).to_arg(), "k=0.0000001");
        assert_eq!(Override::number("k", 1e-12).to_arg(), "k=1e-12");
        assert_eq!(Override::number("k", 2e300).to_arg(), "k=2e300");
    }

    #[test]
    fn bad_keys_and_values_say_which() {
        let loaded = bottle();
        let err = |text: &str| match Override::parse(text) {
            Ok(o) => apply(&loaded, &[o]).unwrap_err().to_string(),
            Err(e) => e.to_string(),
        };
        assert!(err("policy.f_dz_n").contains("expected KEY=VALUE"));
        assert!(err("policy..x=1").contains("not a scenario key"));
        assert!(err("start.tilt_deg[x]=1").contains("not a scenario key"));
        let e = err("policy.no_such_gain=1");
        assert!(
            e.contains("builtin:bottle with policy.no_such_gain=1"),
            "{e}"
        );
        assert!(e.contains("no_such_gain"), "{e}");
        let e = err("policy.f_dz_n=-5");
        assert!(e.contains("policy.f_dz_n: "), "{e}");
        let e = err("start.tilt_deg[2]=1");
        assert!(
            e.contains("has 2 elements ([0] to [1]); [2] is past its end"),
            "{e}"
        );
        let e = err("seed=2.5");
        assert!(
            e.contains("seed: takes a whole number; 2.5 is not one"),
            "{e}"
        );
        let e = err("policy.f_dz_n.x=1");
        assert!(e.contains("is a float, which has no keys"), "{e}");
    }

    #[test]
    fn current_values_come_with_defaults_written_out() {
        let loaded = Scenario::from_toml_str("name = \"x\"\n", "x.toml").unwrap();
        assert_eq!(
            current_value(&loaded, "bus.latency_ticks").unwrap(),
            Some(toml::Value::Integer(0))
        );
        assert!(matches!(
            current_value(&loaded, "policy.f_dz_n").unwrap(),
            Some(toml::Value::Float(_))
        ));
        assert_eq!(current_value(&loaded, "policy.nothing").unwrap(), None);
        // Set where the file leaves the table and the array out.
        let done = apply(
            &loaded,
            &[
                Override::parse("start.offset_m[2]=-0.01").unwrap(),
                Override::parse("bus.queue_capacity=512").unwrap(),
            ],
        )
        .unwrap();
        assert_eq!(done.scenario.start.offset_m, [0.0, 0.0, -0.01]);
        assert_eq!(done.scenario.bus.queue_capacity, 512);
    }
}
