//! What a [`Table`]'s schema says of its keys: which keys it has (the
//! resolver refuses any other, [`KeyTree`]), their docs, defaults and
//! examples ([`TableDoc`]), rendered as the shipped `fdi.toml`
//! ([`render_toml`]) and README's key table ([`render_markdown`]).
//!
//! The schema is the struct's own (`schemars` reads its doc comments and
//! serde attributes); the defaults are its `Default`, serialised; the order
//! of the keys is the struct's. So a key, its doc and its default are each
//! written once, in the struct, and the files are generated from it.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::de::{Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::Value;

use super::Table;

/// The keys a table accepts, with the sub-tables' own keys.
#[derive(Debug, Clone, Default)]
pub struct KeyTree {
    /// Key → its sub-table's keys (for a key that is a table itself).
    /// `None` for a table whose keys are free (a map).
    keys: Option<BTreeMap<String, Option<KeyTree>>>,
}

/// The object schema `s` stands for: through `$ref`, and the non-null
/// branch of an `anyOf` / `oneOf` (an `Option<Struct>`).
fn resolve<'a>(s: &'a Value, defs: &'a Value) -> &'a Value {
    if let Some(r) = s.get("$ref").and_then(Value::as_str)
        && let Some(name) = r.strip_prefix("#/$defs/")
        && let Some(d) = defs.get(name)
    {
        return resolve(d, defs);
    }
    for branch in ["anyOf", "oneOf"] {
        if let Some(options) = s.get(branch).and_then(Value::as_array)
            && let Some(o) =
                options.iter().find(|o| o.get("type").and_then(Value::as_str) != Some("null"))
        {
            return resolve(o, defs);
        }
    }
    s
}

fn is_table(s: &Value) -> bool {
    s.get("properties").is_some()
}

impl KeyTree {
    fn from_schema(s: &Value, defs: &Value) -> Self {
        let s = resolve(s, defs);
        let Some(props) = s.get("properties").and_then(Value::as_object) else {
            return Self { keys: None };
        };
        let keys = props
            .iter()
            .map(|(k, v)| {
                let v = resolve(v, defs);
                (k.clone(), is_table(v).then(|| Self::from_schema(v, defs)))
            })
            .collect();
        Self { keys: Some(keys) }
    }

    /// The keys of `T`.
    pub fn of<T: Table>() -> Self {
        let schema = schemars::schema_for!(T);
        let root = schema.as_value();
        let defs = root.get("$defs").cloned().unwrap_or(Value::Null);
        Self::from_schema(root, &defs)
    }

    /// Checks `value` (the table `name` of one file): every key known,
    /// recursively. The error is serde's sentence: ``[name]: unknown field
    /// `x`, expected one of `a`, `b` ``.
    pub fn check(&self, value: &toml::Value, name: &str) -> Result<(), String> {
        let (Some(keys), Some(t)) = (&self.keys, value.as_table()) else {
            return Ok(());
        };
        for (k, v) in t {
            match keys.get(k) {
                None => {
                    let known: Vec<String> = keys.keys().map(|k| format!("`{k}`")).collect();
                    return Err(format!(
                        "[{name}]: unknown field `{k}`, expected one of {}",
                        known.join(", ")
                    ));
                }
                Some(Some(sub)) => sub.check(v, &format!("{name}.{k}"))?,
                Some(None) => {}
            }
        }
        Ok(())
    }
}

/// One key of a table, as its schema and default say.
#[derive(Debug, Clone)]
pub struct KeyDoc {
    /// The key.
    pub name: String,
    /// Its doc comment, on one line.
    pub doc: String,
    /// Its default; `None` for a key without one.
    pub default: Option<toml::Value>,
    /// An example value (`#[schemars(example = …)]`), for a key without a default.
    pub example: Option<toml::Value>,
    /// Its own keys, for a key that is a sub-table (`[link.realtime]`).
    pub sub: Option<TableDoc>,
}

/// A table's keys in the struct's order, with its doc.
#[derive(Debug, Clone)]
pub struct TableDoc {
    /// `link`, or `link.realtime` for a sub-table.
    pub name: String,
    /// The struct's doc comment.
    pub doc: String,
    /// Its keys.
    pub keys: Vec<KeyDoc>,
}

/// Keys of a serialised value in the order they were written (serde_json's
/// map sorts them; this keeps the struct's order).
#[derive(Debug, Default)]
struct Ordered(Vec<(String, Ordered)>);

impl<'de> serde::Deserialize<'de> for Ordered {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Ordered;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("any value")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Ordered, A::Error> {
                let mut out = Vec::new();
                while let Some((k, v)) = m.next_entry::<String, Ordered>()? {
                    out.push((k, v));
                }
                Ok(Ordered(out))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut s: A) -> Result<Ordered, A::Error> {
                while s.next_element::<serde::de::IgnoredAny>()?.is_some() {}
                Ok(Ordered::default())
            }
            fn visit_bool<E>(self, _: bool) -> Result<Ordered, E> {
                Ok(Ordered::default())
            }
            fn visit_i64<E>(self, _: i64) -> Result<Ordered, E> {
                Ok(Ordered::default())
            }
            fn visit_u64<E>(self, _: u64) -> Result<Ordered, E> {
                Ok(Ordered::default())
            }
            fn visit_f64<E>(self, _: f64) -> Result<Ordered, E> {
                Ok(Ordered::default())
            }
            fn visit_str<E>(self, _: &str) -> Result<Ordered, E> {
                Ok(Ordered::default())
            }
            fn visit_unit<E>(self) -> Result<Ordered, E> {
                Ok(Ordered::default())
            }
            fn visit_none<E>(self) -> Result<Ordered, E> {
                Ok(Ordered::default())
            }
            fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Ordered, D::Error> {
                d.deserialize_any(V)
            }
        }
        d.deserialize_any(V)
    }
}

fn json_to_toml(v: &Value) -> Option<toml::Value> {
    toml::Value::try_from(v).ok()
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

impl TableDoc {
    /// The docs of `T`.
    pub fn of<T: Table>() -> Self {
        let schema = schemars::schema_for!(T);
        let root = schema.as_value();
        let defs = root.get("$defs").cloned().unwrap_or(Value::Null);
        let json = serde_json::to_string(&T::default()).unwrap_or_default();
        let order: Ordered = serde_json::from_str(&json).unwrap_or_default();
        let defaults = toml::Value::try_from(T::default()).ok();
        Self::build(T::NAME, root, &defs, &order, defaults.as_ref().and_then(toml::Value::as_table))
    }

    fn build(
        name: &str,
        s: &Value,
        defs: &Value,
        order: &Ordered,
        defaults: Option<&toml::Table>,
    ) -> Self {
        let s = resolve(s, defs);
        let doc = s.get("description").and_then(Value::as_str).map(one_line).unwrap_or_default();
        let props = s.get("properties").and_then(Value::as_object);
        let mut names: Vec<String> = order.0.iter().map(|(k, _)| k.clone()).collect();
        if let Some(p) = props {
            let mut rest: Vec<String> = p.keys().filter(|k| !names.contains(k)).cloned().collect();
            rest.sort();
            names.extend(rest);
            names.retain(|k| p.contains_key(k));
        }
        let keys = names
            .into_iter()
            .map(|k| {
                let raw = props.and_then(|p| p.get(&k)).unwrap_or(&Value::Null);
                let ks = resolve(raw, defs);
                let sub_order = order.0.iter().find(|(n, _)| *n == k).map(|(_, o)| o);
                let default = defaults.and_then(|d| d.get(&k)).cloned();
                let sub = is_table(ks).then(|| {
                    let d = default.as_ref().and_then(toml::Value::as_table);
                    Self::build(
                        &format!("{name}.{k}"),
                        ks,
                        defs,
                        sub_order.unwrap_or(&Ordered::default()),
                        d,
                    )
                });
                // a field's own doc, else its type's (a sub-table's struct)
                let doc = raw
                    .get("description")
                    .or_else(|| ks.get("description"))
                    .and_then(Value::as_str)
                    .map(one_line)
                    .unwrap_or_default();
                let example = raw
                    .get("examples")
                    .and_then(Value::as_array)
                    .and_then(|e| e.first())
                    .and_then(json_to_toml);
                // a sub-table's intro: the field's doc where it has one
                let sub = sub.map(|mut t| {
                    if !doc.is_empty() {
                        t.doc = doc.clone();
                    }
                    t
                });
                KeyDoc { name: k, doc, default, example, sub }
            })
            .collect();
        Self { name: name.to_owned(), doc, keys }
    }

    /// Every key, sub-tables' keys included (dotted below this table).
    pub fn flat(&self) -> Vec<(String, &KeyDoc)> {
        let mut out = Vec::new();
        for k in &self.keys {
            match &k.sub {
                Some(sub) => {
                    for (n, d) in sub.flat() {
                        out.push((format!("{}.{n}", k.name), d));
                    }
                }
                None => out.push((k.name.clone(), k)),
            }
        }
        out
    }
}

/// A doc without its "By default, …" sentence: the default is shown beside it.
pub fn doc_without_default(doc: &str) -> String {
    let mut out = doc.to_owned();
    while let Some(i) = out.find("By default") {
        let end = out[i..].find(". ").map_or(out.len(), |e| i + e + 1);
        out.replace_range(i..end, "");
    }
    one_line(&out).trim_end_matches('.').to_owned()
}

/// The number a doc's "By default, N" states, if it states one.
pub fn stated_default(doc: &str) -> Option<f64> {
    let i = doc.find("By default, ")? + "By default, ".len();
    let rest = &doc[i..];
    let end = rest
        .find(|c: char| !(c.is_ascii_digit() || matches!(c, '.' | '-' | 'e')))
        .unwrap_or(rest.len());
    rest[..end].trim_end_matches('.').parse().ok()
}

/// A value as the shipped file and `fdi config` write it: `1.0`, `1e-6`,
/// `"text"`, `[1.0, 2.0]`.
pub fn show(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(f) if f.fract() == 0.0 && f.abs() < 1e15 => format!("{f:.1}"),
        // 1e-6, not 0.000001: the way such values are written by hand
        toml::Value::Float(f) if *f != 0.0 && f.abs() < 1e-3 => format!("{f:e}"),
        other => other.to_string(),
    }
}

/// `text` with its first letter upper case (a table's intro taken from a
/// field's doc).
fn sentence(text: &str) -> String {
    let mut c = text.chars();
    c.next().map_or_else(String::new, |f| f.to_uppercase().chain(c).collect())
}

fn comment_block(out: &mut String, text: &str) {
    let mut line = String::from("#");
    for word in text.split_whitespace() {
        if line.len() + 1 + word.len() > 76 {
            let _ = writeln!(out, "{line}");
            line = String::from("#");
        }
        line.push(' ');
        line.push_str(word);
    }
    if line.len() > 1 {
        let _ = writeln!(out, "{line}");
    }
}

fn render_table_toml(out: &mut String, t: &TableDoc) {
    if !t.doc.is_empty() {
        comment_block(out, &sentence(&t.doc));
    }
    let _ = writeln!(out, "# [{}]", t.name);
    let mut subs = Vec::new();
    for k in &t.keys {
        if let Some(sub) = &k.sub {
            subs.push(sub);
            continue;
        }
        let (value, note) = match (&k.default, &k.example) {
            (Some(d), _) => (show(d), String::new()),
            (None, Some(e)) => (show(e), "(default: none) ".to_owned()),
            (None, None) => ("\"\"".to_owned(), "(default: none) ".to_owned()),
        };
        let assignment = format!("# {} = {value}", k.name);
        // the comments in one column, or three spaces after a long value
        let pad = 34usize.saturating_sub(assignment.chars().count()).max(3);
        let _ =
            writeln!(out, "{assignment}{}# {note}{}", " ".repeat(pad), doc_without_default(&k.doc));
    }
    for sub in subs {
        let _ = writeln!(out);
        render_table_toml(out, sub);
    }
}

/// The shipped `fdi.toml`: `header`, then every table with each key
/// commented out at its default and its doc beside it.
pub fn render_toml(header: &str, tables: &[TableDoc]) -> String {
    let mut out = String::from(header);
    for t in tables {
        let _ = writeln!(out);
        let _ = writeln!(out, "# {}", "-".repeat(75));
        render_table_toml(&mut out, t);
    }
    out
}

/// README's key table: one row per key, `[table] key`, its default, and its doc.
pub fn render_markdown(tables: &[TableDoc]) -> String {
    let mut out = String::from("| key | default | what |\n|---|---|---|\n");
    let cell = |s: &str| s.replace('|', "\\|");
    for t in tables {
        for (key, k) in t.flat() {
            let (table, key) = match key.rsplit_once('.') {
                Some((sub, key)) => (format!("{}.{sub}", t.name), key.to_owned()),
                None => (t.name.clone(), key),
            };
            let default = k.default.as_ref().map_or_else(|| "none".to_owned(), show);
            let _ = writeln!(
                out,
                "| `[{table}]` `{key}` | `{}` | {} |",
                cell(&default),
                cell(&doc_without_default(&k.doc))
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::{Deserialize, Serialize};

    /// Inner settings.
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
    #[serde(default)]
    struct Inner {
        /// The gate (σ). By default, 6.
        #[serde(rename = "gate_innovation")]
        innovation: f64,
    }

    impl Default for Inner {
        fn default() -> Self {
            Self { innovation: 6.0 }
        }
    }

    /// Wishes.
    #[derive(
        Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema,
    )]
    #[serde(default, deny_unknown_fields)]
    struct Sub {
        /// CPU.
        #[schemars(example = 1)]
        cpu: Option<usize>,
    }

    /// The test table.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
    #[serde(default)]
    struct T {
        /// λ. By default, 0.9999.
        lambda: f64,
        #[serde(flatten)]
        inner: Inner,
        /// The port.
        #[schemars(example = "/dev/ttyUSB0")]
        port: Option<String>,
        realtime: Sub,
    }

    impl Default for T {
        fn default() -> Self {
            Self { lambda: 0.9999, inner: Inner::default(), port: None, realtime: Sub::default() }
        }
    }

    impl Table for T {
        const NAME: &'static str = "t";
    }

    #[test]
    fn keys_keep_the_structs_order_and_flattened_keys_join_the_table() {
        let sut = TableDoc::of::<T>();
        let names: Vec<_> = sut.keys.iter().map(|k| k.name.as_str()).collect();
        assert_eq!(names, ["lambda", "gate_innovation", "port", "realtime"]);
        assert_eq!(sut.keys[0].default, Some(toml::Value::Float(0.9999)));
        assert_eq!(sut.keys[1].default, Some(toml::Value::Float(6.0)));
        assert_eq!(sut.keys[2].default, None);
        assert_eq!(sut.keys[2].example, Some(toml::Value::String("/dev/ttyUSB0".into())));
        let sub = sut.keys[3].sub.as_ref().unwrap();
        assert_eq!(sub.name, "t.realtime");
        assert_eq!(sub.keys[0].name, "cpu");
        assert_eq!(sut.doc, "The test table.");
    }

    #[test]
    fn an_unknown_key_is_named_with_the_known_ones_also_in_a_sub_table() {
        let sut = KeyTree::of::<T>();
        let ok: toml::Value = toml::from_str("lambda = 0.9\ngate_innovation = 3.0").unwrap();
        sut.check(&ok, "t").unwrap();
        let bad: toml::Value = toml::from_str("lamda = 0.9").unwrap();
        let e = sut.check(&bad, "t").unwrap_err();
        assert!(e.contains("[t]: unknown field `lamda`") && e.contains("`lambda`"), "{e}");
        let bad: toml::Value = toml::from_str("[realtime]\ncpus = 1").unwrap();
        let e = sut.check(&bad, "t").unwrap_err();
        assert!(e.contains("[t.realtime]: unknown field `cpus`"), "{e}");
    }

    #[test]
    fn the_rendered_file_uncomments_into_the_defaults() {
        let text = render_toml("# header\n", &[TableDoc::of::<T>()]);
        assert!(text.contains("# lambda = 0.9999"), "{text}");
        assert!(text.contains("λ"), "{text}");
        assert!(!text.contains("By default"), "{text}");
        assert!(text.contains("(default: none) The port"), "{text}");
        let uncommented: String = text
            .lines()
            .filter_map(|l| l.strip_prefix("# "))
            .filter(|l| l.starts_with('[') || l.contains(" = "))
            .map(|l| l.split("  #").next().unwrap_or(l).to_owned() + "\n")
            .collect();
        let root: toml::Table = toml::from_str(&uncommented).unwrap();
        let t: T = root["t"].clone().try_into().unwrap();
        assert_eq!(t.lambda, 0.9999);
        assert_eq!(t.realtime.cpu, Some(1));
    }

    #[test]
    fn the_markdown_has_a_row_per_key_sub_tables_included() {
        let md = render_markdown(&[TableDoc::of::<T>()]);
        assert!(md.contains("| `[t]` `lambda` | `0.9999` | λ |"), "{md}");
        assert!(md.contains("| `[t]` `port` | `none` | The port |"), "{md}");
        assert!(md.contains("| `[t.realtime]` `cpu` | `none` | CPU |"), "{md}");
    }

    #[test]
    fn a_stated_default_is_read_from_the_doc() {
        assert_eq!(stated_default("λ. By default, 0.9999."), Some(0.9999));
        assert_eq!(stated_default("h (σ). By default, 15. 0: off"), Some(15.0));
        assert_eq!(stated_default("No number."), None);
        assert_eq!(
            doc_without_default("h (σ). By default, 15. 0 turns it off."),
            "h (σ). 0 turns it off"
        );
    }
}
