//! `--set dotted.key=value`: edits the scene's TOML before it is validated, so overrides get
//! exactly the checks the file gets.

/// A `--set` that cannot be applied.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum OverrideError {
    /// No `=`.
    #[error("--set {0}: expected KEY=VALUE, e.g. --set solver.cfl=5")]
    NotAnAssignment(String),
    /// A key such as `solver..cfl`.
    #[error("--set {0}: the key has an empty part; expected e.g. solver.cfl")]
    EmptyKeyPart(String),
    /// A list indexed with a name.
    #[error("--set {key}: {here} is a list; index it with a number (e.g. `.0`)")]
    ListNeedsIndex {
        /// The key given.
        key: String,
        /// The list, in the user's terms.
        here: String,
    },
    /// An index past the list's end.
    #[error("--set {key}: {here} has {len} entries, so index {index} does not exist")]
    NoSuchEntry {
        /// The key given.
        key: String,
        /// The list.
        here: String,
        /// Its length.
        len: usize,
        /// The index given.
        index: usize,
    },
    /// An index into a list of tables (`source.0.rate`) the scene does not have.
    #[error("--set {key}: the scene has no `{list}` entries; add a `[[{list}]]` table to the file (--set changes an entry, it cannot make one)")]
    NoSuchList {
        /// The key given.
        key: String,
        /// The list's key.
        list: String,
    },
    /// A key that goes below a plain value.
    #[error("--set {key}: {here} is a value, not a table")]
    NotATable {
        /// The key given.
        key: String,
        /// The value.
        here: String,
    },
}

/// Applies one `KEY=VALUE` override to the scene document `root` (a table). `KEY` is a dotted path
/// (`solver.cfl`, `liquid.0.radius`, where a number indexes an array of tables); `VALUE` is a TOML
/// value, or a bare string.
pub fn apply(root: &mut toml::Value, assignment: &str) -> Result<(), OverrideError> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| OverrideError::NotAnAssignment(assignment.to_string()))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(OverrideError::EmptyKeyPart(assignment.to_string()));
    }
    let value = parse_value(raw.trim());
    let mut node = root;
    for (n, part) in parts.iter().enumerate() {
        let last = n + 1 == parts.len();
        let here = if n == 0 {
            "the scene".to_string()
        } else {
            format!("`{}`", parts[..n].join("."))
        };
        node = match node {
            toml::Value::Table(t) => {
                if last {
                    t.insert(part.to_string(), value);
                    return Ok(());
                }
                // A number next names an entry of a list the scene must already have.
                let indexes = parts[n + 1].parse::<usize>().is_ok();
                if indexes && !t.contains_key(*part) {
                    return Err(OverrideError::NoSuchList {
                        key: key.to_string(),
                        list: parts[..=n].join("."),
                    });
                }
                t.entry(part.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            }
            toml::Value::Array(a) => {
                let i: usize = part.parse().map_err(|_| OverrideError::ListNeedsIndex {
                    key: key.to_string(),
                    here: here.clone(),
                })?;
                let len = a.len();
                let slot = a.get_mut(i).ok_or_else(|| OverrideError::NoSuchEntry {
                    key: key.to_string(),
                    here: here.clone(),
                    len,
                    index: i,
                })?;
                if last {
                    *slot = value;
                    return Ok(());
                }
                slot
            }
            _ => {
                return Err(OverrideError::NotATable {
                    key: key.to_string(),
                    here,
                })
            }
        };
    }
    Ok(())
}

fn parse_value(raw: &str) -> toml::Value {
    match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_nested_and_indexed_keys() {
        let mut v: toml::Value = toml::Value::Table(
            "[solver]\ncfl = 2.0\n[[liquid]]\nradius = 1.0\n"
                .parse()
                .unwrap(),
        );
        apply(&mut v, "solver.cfl=5").unwrap();
        apply(&mut v, "liquid.0.radius=0.5").unwrap();
        apply(&mut v, "name=drop").unwrap();
        assert_eq!(v["solver"]["cfl"].as_integer(), Some(5));
        assert_eq!(v["liquid"][0]["radius"].as_float(), Some(0.5));
        assert_eq!(v["name"].as_str(), Some("drop"));
        assert!(matches!(
            apply(&mut v, "liquid.3.radius=1").unwrap_err(),
            OverrideError::NoSuchEntry {
                len: 1,
                index: 3,
                ..
            }
        ));
        assert!(matches!(
            apply(&mut v, "solver.cfl.x=1").unwrap_err(),
            OverrideError::NotATable { .. }
        ));
        let e = apply(&mut v, "nonsense").unwrap_err();
        assert_eq!(e, OverrideError::NotAnAssignment("nonsense".into()));
        assert!(e.to_string().contains("KEY=VALUE"));
    }
}
