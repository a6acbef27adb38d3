//! The JSON Schema of a scenario file (`msr-hil scenarios --schema`), so that an editor
//! (taplo, Even Better TOML) validates and completes scenario files as users write them:
//! every table and key optional where it has a default, unknown keys refused, each key's
//! range, unit and default, and the `[[faults]]` tables of the catalogue.
//!
//! The types and descriptions come from the configuration types (their doc comments, via
//! `schemars`), the ranges and units from [`crate::keys`], the one declaration validation
//! reads, and the fault tables from the catalogue.

use crate::Scenario;
use crate::faults::{CATALOGUE, ParamValue};
use crate::keys::{self, Allowed, Key};
use schemars::generate::SchemaSettings;
use serde_json::{Map, Value, json};

/// The schema's `$id`-less title.
pub const TITLE: &str = "msr-hil scenario";

/// The schema of the configuration types alone: their types, defaults and doc comments,
/// without the ranges and units of [`crate::keys`].
pub fn types_schema() -> Value {
    SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .for_deserialize()
        .into_generator()
        .into_root_schema_for::<Scenario>()
        .to_value()
}

/// The JSON Schema (draft 2020-12) of a scenario TOML file.
pub fn scenario_schema() -> Value {
    let mut schema = types_schema();
    for key in keys::ALL {
        if let Some(node) = node_mut(&mut schema, key.path) {
            apply(node, key);
        }
    }
    if let Some(node) = schema
        .get_mut("properties")
        .and_then(|p| p.get_mut("controller"))
    {
        or_foreign_controller(node);
    }
    if let Some(o) = schema.as_object_mut() {
        o.insert("title".into(), TITLE.into());
        o.insert(
            "description".into(),
            "A scenario of the msr-hil bench: every key has a default (the `paper` scenario), so a file names only what it changes. `msr-hil scenarios --schema` prints this schema.".into(),
        );
    }
    schema
}

/// The `[controller]` table is ours or that of a controller of the user's (`msr-hil run
/// --controller`, which passes it through): a table whose `law` is not one of ours, with
/// any keys. Ours stays the first branch (what [`node`] looks into).
fn or_foreign_controller(node: &mut Value) {
    let mut ours = node.take();
    let (description, default) = match ours.as_object_mut() {
        Some(o) => (o.remove("description"), o.remove("default")),
        None => (None, None),
    };
    let laws: Vec<Value> = crate::config::LawKind::ALL
        .iter()
        .map(|l| l.name().into())
        .collect();
    let foreign = json!({
        "type": "object",
        "description": "The table of a controller of your own (`msr-hil run --controller CMD`): its law's name (not one of ours) and any keys of its own, passed through to it in the run's scenario file; the bench reads the set points, link lengths and limits of ours where they are given.",
        "required": ["law"],
        "properties": {"law": {"type": "string", "not": {"enum": laws}}},
    });
    let mut o = Map::new();
    if let Some(d) = description {
        o.insert("description".into(), d);
    }
    if let Some(d) = default {
        o.insert("default".into(), d);
    }
    o.insert("anyOf".into(), json!([ours, foreign]));
    *node = Value::Object(o);
}

/// The schema node of the key at `path` (`a.b.c`, `states.<name>.q`, `faults[].start`).
fn node_mut<'a>(schema: &'a mut Value, path: &str) -> Option<&'a mut Value> {
    let mut node = schema;
    for seg in path.split('.') {
        node = match seg {
            "<name>" => node.get_mut("additionalProperties")?,
            "faults[]" => node
                .get_mut("properties")?
                .get_mut("faults")?
                .get_mut("items")?,
            _ => non_null(node).get_mut("properties")?.get_mut(seg)?,
        };
    }
    Some(node)
}

/// The schema node of the key at `path` (see [`node_mut`]).
pub fn node<'a>(schema: &'a Value, path: &str) -> Option<&'a Value> {
    let mut node = schema;
    for seg in path.split('.') {
        node = match seg {
            "<name>" => node.get("additionalProperties")?,
            "faults[]" => node.get("properties")?.get("faults")?.get("items")?,
            _ => {
                let n = match node.get("anyOf").and_then(Value::as_array) {
                    Some(b) => b
                        .iter()
                        .find(|b| b.get("type") != Some(&Value::from("null")))?,
                    None => node,
                };
                n.get("properties")?.get(seg)?
            }
        };
    }
    Some(node)
}

/// The non-null branch of an `Option`'s schema (`anyOf: [X, {type: null}]`), else `node`.
fn non_null(node: &mut Value) -> &mut Value {
    let has_any_of = node.get("anyOf").is_some_and(Value::is_array);
    if !has_any_of {
        return node;
    }
    let branches = node["anyOf"].as_array_mut().expect("checked");
    let i = branches
        .iter()
        .position(|b| b.get("type") != Some(&Value::from("null")))
        .unwrap_or(0);
    &mut branches[i]
}

/// Puts `key`'s range, unit and allowed values on its schema node (each element's, for
/// an array).
fn apply(node: &mut Value, key: &Key) {
    let mut note = Vec::new();
    if !key.unit.is_empty() {
        note.push(format!("unit: {}", key.unit));
    }
    let allowed = key.allowed_text();
    if !allowed.is_empty() {
        note.push(format!("allowed: {allowed}"));
    }
    if let Some(o) = node.as_object_mut()
        && !note.is_empty()
    {
        let d = o.get("description").and_then(Value::as_str).unwrap_or("");
        let sep = if d.is_empty() { "" } else { " " };
        o.insert(
            "description".into(),
            format!("{d}{sep}({})", note.join("; ")).into(),
        );
    }
    let target = non_null(node);
    let elements = target.get("items").is_some();
    if let Allowed::PositiveEach(hi) = key.allowed
        && elements
    {
        let each: Vec<Value> = hi
            .iter()
            .map(|h| json!({"type": "number", "exclusiveMinimum": 0.0, "maximum": h}))
            .collect();
        target["prefixItems"] = Value::Array(each);
        return;
    }
    let leaf = if elements {
        target.get_mut("items").expect("checked")
    } else {
        target
    };
    let Some(o) = leaf.as_object_mut() else {
        return;
    };
    match key.allowed {
        Allowed::Range(lo, hi) => {
            o.insert("minimum".into(), lo.into());
            o.insert("maximum".into(), hi.into());
        }
        Allowed::Positive(hi) => {
            o.insert("exclusiveMinimum".into(), 0.0.into());
            o.insert("maximum".into(), hi.into());
        }
        Allowed::Int(lo, hi) | Allowed::IntSaid(lo, hi, _) => {
            o.insert("minimum".into(), lo.into());
            o.insert("maximum".into(), hi.into());
        }
        Allowed::Rule { min: Some(m), .. } => {
            o.insert("minimum".into(), m.into());
        }
        Allowed::PositiveEach(_) | Allowed::Rule { min: None, .. } | Allowed::Any => {}
    }
}

/// The schema of one fault parameter with its range.
fn param_schema(p: &crate::faults::Param, default: Option<f64>) -> Value {
    let mut s = match p.value {
        ParamValue::Number => json!({"type": "number", "minimum": p.lo, "maximum": p.hi}),
        ParamValue::Joint { min } => {
            json!({"type": "integer", "minimum": min, "maximum": p.hi})
        }
        ParamValue::Rail => json!({"enum": ["high", "low"]}),
    };
    if let Some(d) = default {
        let d = match p.value {
            ParamValue::Number => json!(d),
            ParamValue::Joint { .. } => json!(d as i64),
            ParamValue::Rail => json!(if d != 0.0 { "high" } else { "low" }),
        };
        s["default"] = d;
    }
    s
}

/// The schema of the `[[faults]]` array: each table's `kind` from the catalogue, the
/// common keys of [`crate::keys`], and the parameters of its kind with their ranges and
/// defaults.
pub fn faults_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
    let common: Vec<&Key> = keys::ALL
        .iter()
        .filter(|k| k.path.starts_with("faults[]."))
        .collect();
    let leaf = |k: &Key| k.path.trim_start_matches("faults[].").to_string();
    let mut props = Map::new();
    for k in &common {
        let s = match leaf(k).as_str() {
            "kind" => json!({
                "enum": CATALOGUE.iter().map(|e| e.name).collect::<Vec<_>>(),
                "description": "The fault kind (the catalogue: `msr-hil fault --help`)."
            }),
            "name" => json!({"type": "string", "minLength": 1, "maxLength": 48,
                "description": "A name for the events (default: the kind)."}),
            "start" => json!({
                "description": "When it starts: a plant time in s, \"first-contact\", or \"contact-force\" (with force_n).",
                "anyOf": [
                    {"type": "number", "minimum": 0.0, "maximum": 86400.0},
                    {"enum": ["first-contact", "contact-force"]}
                ]
            }),
            "force_n" => json!({"type": "number",
                "description": "With start = \"contact-force\": the contact force that starts it."}),
            "delay_s" => json!({"type": "number", "description": "After the start condition."}),
            "duration_s" => {
                json!({"type": "number", "description": "How long it lasts (absent: to the end of the run)."})
            }
            _ => json!({}),
        };
        // Its range and unit are put on by [`scenario_schema`], as for every key.
        props.insert(leaf(k), s);
    }
    let mut branches = Vec::new();
    for e in &CATALOGUE {
        let mut names: Vec<Value> = common.iter().map(|k| leaf(k).into()).collect();
        let mut own = Map::new();
        own.insert("kind".into(), json!({"const": e.name}));
        for (p, d) in e.params {
            names.push(p.key.into());
            own.insert(p.key.into(), param_schema(p, Some(*d)));
            props
                .entry(p.key.to_string())
                .or_insert_with(|| param_schema(p, None));
        }
        branches.push(json!({
            "if": {"properties": {"kind": {"const": e.name}}, "required": ["kind"]},
            "then": {"properties": own, "propertyNames": {"enum": names}}
        }));
    }
    let schema = json!({
        "type": "array",
        "description": "Scripted faults, one [[faults]] table each (see the fault catalogue).",
        "items": {
            "type": "object",
            "required": ["kind"],
            "properties": props,
            "additionalProperties": false,
            "allOf": branches
        }
    });
    let Value::Object(o) = schema else {
        unreachable!("a JSON object literal is an object")
    };
    o.into()
}
