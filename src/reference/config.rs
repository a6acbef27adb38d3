//! The configuration reference: every scenario key with its type, unit, default, allowed
//! values and description, from [`msr_shared::keys`] and the configuration types.

use super::{cell, generated_note};
use msr_shared::Scenario;
use msr_shared::keys::{self, Key};
use serde_json::Value;

/// The table a key belongs to (`plant`, `controller.safety`, `states.<name>`, ...).
fn table(k: &Key) -> &str {
    k.path.rsplit_once('.').map_or("", |(t, _)| t)
}

/// The key's type, from its schema node.
fn type_name(node: Option<&Value>) -> String {
    let Some(n) = node else {
        return String::new();
    };
    let n = match n.get("anyOf").and_then(Value::as_array) {
        Some(b) => {
            let branches: Vec<&Value> = b
                .iter()
                .filter(|b| b.get("type") != Some(&Value::from("null")))
                .collect();
            if branches.len() > 1 {
                let names: Vec<String> = branches.iter().map(|b| type_name(Some(b))).collect();
                return names.join(" or ");
            }
            branches.first().copied().unwrap_or(n)
        }
        None => n,
    };
    let ty = match n.get("type") {
        Some(Value::Array(t)) => t
            .iter()
            .filter_map(Value::as_str)
            .find(|t| *t != "null")
            .unwrap_or("")
            .to_string(),
        Some(Value::String(t)) => t.clone(),
        _ if n.get("enum").is_some() || n.get("oneOf").is_some() => "string".into(),
        _ => String::new(),
    };
    if ty == "array" {
        let len = n.get("maxItems").and_then(Value::as_u64);
        let item = type_name(n.get("items"));
        return match len {
            Some(l) => format!("{l} × {item}"),
            None => format!("array of {item}"),
        };
    }
    ty
}

/// The default at `path` in the default scenario, as TOML.
fn default_of(defaults: &toml::Table, path: &str) -> String {
    if path.contains('<') || path.contains("[]") {
        return String::new();
    }
    let mut v: Option<&toml::Value> = None;
    let mut t = defaults;
    for seg in path.split('.') {
        v = t.get(seg);
        match v {
            Some(toml::Value::Table(next)) => t = next,
            Some(_) => {}
            None => return "(none)".into(),
        }
    }
    match v {
        Some(toml::Value::String(s)) if s.len() > 40 => "(see `msr-hil scenarios`)".into(),
        Some(v) => format!("`{v}`"),
        None => "(none)".into(),
    }
}

/// The doc comment of a key (its description in the types' schema).
fn doc(node: Option<&Value>) -> String {
    node.and_then(|n| n.get("description"))
        .and_then(Value::as_str)
        .unwrap_or("")
        .to_string()
}

/// The page.
pub fn page() -> String {
    let schema = msr_shared::schema::types_schema();
    let defaults = toml::Table::try_from(Scenario::default()).unwrap_or_default();
    let mut out = generated_note();
    out.push_str(
        "# Scenario keys\n\n\
         Every key of a scenario file, table by table. Every key has a default (the `paper` \
         scenario's, shown here), so a file names only what it changes; an unknown key, or a \
         value outside what is allowed, is refused when the scenario is loaded, naming the key \
         and what it allows. The same declaration gives the JSON Schema \
         ([`scenario.schema.json`](scenario.schema.json), `msr-hil scenarios --schema`). \
         The fault tables' own parameters are in the [fault catalogue](fault-catalogue.md).\n",
    );
    let mut current = None;
    for k in keys::ALL {
        let t = table(k);
        if current != Some(t) {
            current = Some(t);
            let title = match t {
                "" => "Top level".to_string(),
                "faults[]" => "`[[faults]]`".to_string(),
                t => format!("`[{t}]`"),
            };
            out.push_str(&format!(
                "\n## {title}\n\n| key | type | unit | default | allowed | what |\n| --- | --- | --- | --- | --- | --- |\n"
            ));
        }
        let node = msr_shared::schema::node(&schema, k.path);
        let leaf = k.path.rsplit('.').next().unwrap_or(k.path);
        out.push_str(&format!(
            "| `{leaf}` | {} | {} | {} | {} | {} |\n",
            cell(&type_name(node)),
            cell(k.unit),
            cell(&default_of(&defaults, k.path)),
            cell(&k.allowed_text()),
            cell(&doc(node)),
        ));
    }
    out
}
