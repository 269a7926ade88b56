//! `--set KEY=VALUE` (on `rpb train`, and every grid point of `rpb sweep`): any config key
//! given on the command line, applied to the TOML text before it is parsed, so that it is
//! checked like the file's own keys and recorded in the resolved config.
//!
//! KEY is a dotted path (`loss.alpha_col`, `data.reference.min_separation`); VALUE is a TOML
//! value (`1000`, `1.3`, `[1.0, 2.0]`, `"rpb"`, `true`), and a bare word is taken as a
//! string (`controller.variant=bpb`). The file's formatting is kept; the key is replaced
//! where it stands or added to its table.

/// One `--set` override.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Set {
    pub key: String,
    pub value: String,
}

impl Set {
    /// Parses `KEY=VALUE`.
    pub fn parse(arg: &str) -> Result<Set, String> {
        let (key, value) = arg
            .split_once('=')
            .ok_or_else(|| format!("{arg:?}: expected KEY=VALUE, e.g. loss.alpha_col=1000"))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(|p| p.trim().is_empty()) {
            return Err(format!(
                "{arg:?}: {key:?} is not a dotted key such as loss.alpha_col"
            ));
        }
        if key.contains('[') {
            return Err(format!(
                "{arg:?}: entries of arrays of tables (e.g. loss.obstacles[0]) cannot be set; edit the config"
            ));
        }
        Ok(Set {
            key: key.to_string(),
            value: value.trim().to_string(),
        })
    }

    /// The argument as given (`KEY=VALUE`).
    pub fn arg(&self) -> String {
        format!("{}={}", self.key, self.value)
    }
}

/// `text` with every override applied (in order; a later one wins).
pub(crate) fn apply(text: &str, sets: &[Set]) -> Result<String, String> {
    if sets.is_empty() {
        return Ok(text.to_string());
    }
    let mut doc: toml_edit::DocumentMut = text.parse().map_err(|e: toml_edit::TomlError| {
        format!("the config is not valid TOML: {}", e.message())
    })?;
    for set in sets {
        let value: toml_edit::Value = match set.value.parse::<toml_edit::Value>() {
            Ok(v) => v,
            // A bare word: a string.
            Err(_) => toml_edit::Value::from(set.value.as_str()),
        };
        let parts: Vec<&str> = set.key.split('.').map(str::trim).collect();
        let (last, tables) = parts.split_last().expect("a key has a part");
        // Tables written inline (`params = { m = 1.0 }`) are tables too.
        let mut table: &mut dyn toml_edit::TableLike = doc.as_table_mut();
        for (i, part) in tables.iter().enumerate() {
            if table.get(part).is_none() {
                table.insert(part, toml_edit::Item::Table(toml_edit::Table::new()));
            }
            table = match table
                .get_mut(part)
                .and_then(toml_edit::Item::as_table_like_mut)
            {
                Some(t) => t,
                None => {
                    return Err(format!(
                        "--set {}: {} is not a table",
                        set.arg(),
                        parts[..=i].join(".")
                    ));
                }
            };
        }
        table.insert(last, toml_edit::Item::Value(value));
    }
    Ok(doc.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_replace_or_add_keys_and_keep_the_rest() {
        let text = "# mine\n[loss]\nq = 1.0 # weight\n\n[data]\nhorizon = 10\n";
        let sets = [
            Set::parse("loss.alpha_col=1000").unwrap(),
            Set::parse("data.horizon=20").unwrap(),
            Set::parse("controller.variant=bpb").unwrap(),
            Set::parse("data.reference.x=[-1.0, 1.0]").unwrap(),
        ];
        let out = apply(text, &sets).unwrap();
        let v: toml::Table = out.parse().unwrap();
        assert_eq!(v["loss"]["alpha_col"].as_integer(), Some(1000));
        assert_eq!(v["loss"]["q"].as_float(), Some(1.0));
        assert_eq!(v["data"]["horizon"].as_integer(), Some(20));
        assert_eq!(v["controller"]["variant"].as_str(), Some("bpb"));
        assert_eq!(v["data"]["reference"]["x"].as_array().unwrap().len(), 2);
        assert!(out.starts_with("# mine\n[loss]\nq = 1.0 # weight"), "{out}");
    }

    #[test]
    fn bad_overrides_are_explained() {
        assert!(
            Set::parse("loss.alpha_col")
                .unwrap_err()
                .contains("KEY=VALUE")
        );
        assert!(Set::parse("=3").unwrap_err().contains("dotted key"));
        assert!(Set::parse("loss..q=3").unwrap_err().contains("dotted key"));
        assert!(
            Set::parse("loss.obstacles[0].center=[0,0]")
                .unwrap_err()
                .contains("arrays of tables")
        );
        // A key of a table written inline.
        let out = apply(
            "[plant]\nparams = { m = 1.0, k = 2.0 }\n",
            &[Set::parse("plant.params.m=1.5").unwrap()],
        )
        .unwrap();
        let v: toml::Table = out.parse().unwrap();
        assert_eq!(v["plant"]["params"]["m"].as_float(), Some(1.5));
        assert_eq!(v["plant"]["params"]["k"].as_float(), Some(2.0));
        let err = apply("[loss]\nq = 1.0\n", &[Set::parse("loss.q.x=1").unwrap()]).unwrap_err();
        assert!(err.contains("loss.q is not a table"), "{err}");
    }
}
