//! YAML configs: typed structs with the paper's defaults, `--set a.b=c` overrides applied to the YAML tree
//! before typing, and errors that name the key path and the expected form.
//!
//! Every config struct derives `Deserialize` with `#[serde(deny_unknown_fields, default)]`, so a file only
//! holds what differs from the defaults, a misspelt key is refused, and a missing key takes the default.
use crate::error::{Error, Result};
use serde::de::DeserializeOwned;
use serde_yaml::Value;
use std::path::Path;

/// A config that can check value ranges after parsing. `validate` reports the key path of the first
/// out-of-range value (e.g. `ssl.mask_ratio: 1.5 is outside [0, 1)`).
pub trait Validate {
    fn validate(&self) -> Result<()>;
}

/// Parse `KEY=VALUE` (VALUE in YAML syntax) into a path and a value.
pub fn parse_override(s: &str) -> Result<(Vec<String>, Value)> {
    let (k, v) = s.split_once('=').ok_or_else(|| Error::config(s, "an override must look like key.path=value"))?;
    let path: Vec<String> = k.trim().split('.').map(|p| p.to_string()).collect();
    if path.iter().any(|p| p.is_empty()) {
        return Err(Error::config(k, "empty component in override key"));
    }
    let value: Value = serde_yaml::from_str(v).map_err(|e| Error::config(k, format!("value {v:?} is not valid YAML: {e}")))?;
    Ok((path, value))
}

/// Set `path` in a YAML mapping tree, creating intermediate mappings as needed.
pub fn apply_override(root: &mut Value, path: &[String], value: Value) -> Result<()> {
    apply_override_over(root, &Value::Null, path, value)
}

/// [`apply_override`] where a missing (or null) intermediate key is filled from the same path of
/// `defaults` (the config's defaults as a tree) before descending, so `--set data.dataroot=…` on a
/// file that does not mention `data` starts from the default `data` (tag included) rather than an
/// empty mapping. Keys the file gives are never touched: a file means what it says.
pub fn apply_override_over(root: &mut Value, defaults: &Value, path: &[String], value: Value) -> Result<()> {
    let mut cur = root;
    let mut def = Some(defaults);
    for (i, key) in path.iter().enumerate() {
        if cur.is_null() {
            *cur = match def {
                Some(d @ Value::Mapping(_)) => d.clone(),
                _ => Value::Mapping(Default::default()),
            };
        }
        let map =
            cur.as_mapping_mut().ok_or_else(|| Error::config(path[..i].join("."), "is not a mapping, cannot set a sub-key"))?;
        let k = Value::String(key.clone());
        if i + 1 == path.len() {
            map.insert(k, value);
            return Ok(());
        }
        def = def.and_then(|d| d.get(&k));
        if !map.contains_key(&k) {
            map.insert(k.clone(), Value::Null);
        }
        cur = map.get_mut(&k).expect("inserted above");
    }
    Ok(())
}

/// Type a YAML tree, reporting the failing key path (e.g. `model.enc_depths[2]: invalid type ...`).
pub fn from_value<T: DeserializeOwned>(value: Value, origin: &str) -> Result<T> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let key = if path == "." { origin.to_string() } else { format!("{origin}: {path}") };
        Error::config(key, e.into_inner().to_string())
    })
}

/// Load a config: YAML file (or defaults when `path` is None) + overrides, typed and validated. An
/// override that reaches below a key the file leaves out starts from that key's default (see
/// [`apply_override_over`]).
pub fn load<T: DeserializeOwned + serde::Serialize + Default + Validate>(path: Option<&Path>, overrides: &[String]) -> Result<T> {
    let (mut tree, origin) = match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).map_err(|e| Error::config(p.display().to_string(), format!("cannot read: {e}")))?;
            let v: Value =
                serde_yaml::from_str(&text).map_err(|e| Error::config(p.display().to_string(), format!("invalid YAML: {e}")))?;
            (v, p.display().to_string())
        }
        None => (Value::Mapping(Default::default()), "<defaults>".to_string()),
    };
    if tree.is_null() {
        tree = Value::Mapping(Default::default());
    }
    let defaults = serde_yaml::to_value(T::default()).map_err(|e| Error::config("<defaults>", e.to_string()))?;
    for o in overrides {
        let (path, value) = parse_override(o)?;
        apply_override_over(&mut tree, &defaults, &path, value)?;
    }
    let cfg: T = from_value(tree, &origin)?;
    cfg.validate()?;
    Ok(cfg)
}

/// Range checks with the key path in the message.
pub fn check_range(key: &str, v: f64, lo: f64, hi: f64, lo_incl: bool, hi_incl: bool) -> Result<()> {
    let ok_lo = if lo_incl { v >= lo } else { v > lo };
    let ok_hi = if hi_incl { v <= hi } else { v < hi };
    if ok_lo && ok_hi && v.is_finite() {
        Ok(())
    } else {
        let l = if lo_incl { '[' } else { '(' };
        let h = if hi_incl { ']' } else { ')' };
        Err(Error::config(key, format!("{v} is outside {l}{lo}, {hi}{h}")))
    }
}

pub fn check_positive(key: &str, v: f64) -> Result<()> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(Error::config(key, format!("{v} must be a positive number")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, Default)]
    #[serde(deny_unknown_fields, default)]
    struct Inner {
        ratio: f64,
        depths: Vec<u32>,
    }
    #[derive(Debug, Deserialize, Default)]
    #[serde(deny_unknown_fields, default)]
    struct Outer {
        inner: Inner,
        name: String,
    }
    impl Validate for Outer {
        fn validate(&self) -> Result<()> {
            check_range("inner.ratio", self.inner.ratio, 0.0, 1.0, true, false)
        }
    }

    fn load_str(yaml: &str, ov: &[&str]) -> Result<Outer> {
        let mut v: Value = serde_yaml::from_str(yaml).unwrap();
        for o in ov {
            let (p, val) = parse_override(o)?;
            apply_override(&mut v, &p, val)?;
        }
        let c: Outer = from_value(v, "test.yaml")?;
        c.validate()?;
        Ok(c)
    }

    #[test]
    fn overrides_apply_and_errors_name_keys() {
        let c = load_str("inner: {ratio: 0.5}", &["inner.depths=[1,2]", "name=x"]).unwrap();
        assert_eq!(c.inner.depths, vec![1, 2]);
        assert_eq!(c.name, "x");
        let e = load_str("inner: {ratio: 0.5, bogus: 1}", &[]).unwrap_err().to_string();
        assert!(e.contains("inner") && e.contains("bogus"), "{e}");
        let e = load_str("inner: {depths: [1, x]}", &[]).unwrap_err().to_string();
        assert!(e.contains("inner.depths[1]"), "{e}");
        let e = load_str("{}", &["inner.ratio=1.5"]).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().contains("inner.ratio") && e.to_string().contains("1.5"), "{e}");
        assert!(parse_override("novalue").is_err());
    }

    /// An override below a key the file leaves out starts from that key's default; keys the file
    /// gives are kept as written (no default is merged into them). Expected trees written by hand.
    #[test]
    fn overrides_below_missing_keys_start_from_the_defaults() {
        let y = |s: &str| -> Value { serde_yaml::from_str(s).unwrap() };
        let defaults = y("{data: {type: nuscenes, dataroot: d, sweeps: 1}, loader: {batch_size: 16, workers: 0}}");
        let set = |tree: &mut Value, key: &str, v: &str| {
            let path: Vec<String> = key.split('.').map(String::from).collect();
            apply_override_over(tree, &defaults, &path, y(v)).unwrap();
        };
        let mut tree = y("{ssl: {method: dos}}");
        set(&mut tree, "data.dataroot", "/x");
        assert_eq!(tree, y("{ssl: {method: dos}, data: {type: nuscenes, dataroot: /x, sweeps: 1}}"));
        let mut tree = y("{loader: {workers: 2}, data: {type: waymo, root: r}}");
        set(&mut tree, "loader.prefetch", "3");
        set(&mut tree, "data.every", "5");
        assert_eq!(tree, y("{loader: {workers: 2, prefetch: 3}, data: {type: waymo, root: r, every: 5}}"));
        // No default below the path: an empty mapping, as before.
        let mut tree = y("{}");
        set(&mut tree, "other.key", "1");
        assert_eq!(tree, y("{other: {key: 1}}"));
    }
}
