//! The shipped viewer layouts (`docs/layouts/`) name only what a recording holds: every
//! topic and field path of the Foxglove layout and every curve of the PlotJuggler layout
//! exists in the `run.mcap` of a real lockstep run and reads a finite number there, so a
//! renamed field cannot silently blank a panel. The checker itself is shown to catch a
//! wrong field, a wrong index, a wrong topic and a panel missing from the layout.
//!
//! The recording is read with the `mcap` crate and the field paths are resolved against
//! the `ros2msg` schema text each channel carries in the file (and decoded from the CDR
//! of its last message), not against the bench's own codecs.

use crate::common;

use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const FOXGLOVE: &str = "docs/layouts/msr-hil.foxglove.json";
const PLOTJUGGLER: &str = "docs/layouts/msr-hil.plotjuggler.xml";

/// One field of a `ros2msg` schema: its element type and fixed array length.
#[derive(Debug, Clone)]
struct Field {
    ty: String,
    len: Option<usize>,
}

/// What a channel of the recording holds.
#[derive(Debug, Default)]
struct Channel {
    /// `ros2msg` fields in schema order (empty for the JSON channel).
    fields: Vec<(String, Field)>,
    /// The last message's payload.
    last: Vec<u8>,
    messages: u64,
    /// JSON channels: every key seen in any message.
    json_keys: BTreeSet<String>,
    json: bool,
}

/// The channels of a recorded `run.mcap`, by topic.
struct Recording(BTreeMap<String, Channel>);

fn parse_ros2msg(text: &str) -> Vec<(String, Field)> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (ty, name) = l
                .split_once(' ')
                .unwrap_or_else(|| panic!("schema line {l:?}"));
            let (ty, len) = match ty.split_once('[') {
                Some((t, n)) => (t, Some(n.trim_end_matches(']').parse().unwrap())),
                None => (ty, None),
            };
            (
                name.trim().to_string(),
                Field {
                    ty: ty.to_string(),
                    len,
                },
            )
        })
        .collect()
}

fn read_recording(path: &Path) -> Recording {
    let bytes = std::fs::read(path).unwrap();
    let mut channels: BTreeMap<String, Channel> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let ch = channels.entry(m.channel.topic.clone()).or_insert_with(|| {
            let schema = m
                .channel
                .schema
                .as_ref()
                .expect("every channel has a schema");
            let json = m.channel.message_encoding == "json";
            Channel {
                fields: if schema.encoding == "ros2msg" {
                    parse_ros2msg(std::str::from_utf8(&schema.data).unwrap())
                } else {
                    Vec::new()
                },
                json,
                ..Channel::default()
            }
        });
        ch.messages += 1;
        if ch.json {
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            ch.json_keys.extend(v.as_object().unwrap().keys().cloned());
        } else {
            ch.last = m.data.into_owned();
        }
    }
    Recording(channels)
}

fn size_of(ty: &str) -> usize {
    match ty {
        "bool" | "int8" | "uint8" | "byte" | "char" => 1,
        "int16" | "uint16" => 2,
        "int32" | "uint32" | "float32" => 4,
        "int64" | "uint64" | "float64" => 8,
        t => panic!("type {t} is not a primitive"),
    }
}

/// The value of `field[index]` in a CDR payload (little-endian, after the 4-byte
/// encapsulation header, each primitive aligned to its size).
fn cdr_value(fields: &[(String, Field)], payload: &[u8], name: &str, index: usize) -> f64 {
    let mut pos = 0usize;
    for (n, f) in fields {
        let s = size_of(&f.ty);
        pos = pos.div_ceil(s) * s;
        if n == name {
            let at = 4 + pos + index * s;
            let b = &payload[at..at + s];
            return match f.ty.as_str() {
                "float64" => f64::from_le_bytes(b.try_into().unwrap()),
                "float32" => f32::from_le_bytes(b.try_into().unwrap()) as f64,
                "int64" => i64::from_le_bytes(b.try_into().unwrap()) as f64,
                "uint64" => u64::from_le_bytes(b.try_into().unwrap()) as f64,
                "int32" => i32::from_le_bytes(b.try_into().unwrap()) as f64,
                "uint32" => u32::from_le_bytes(b.try_into().unwrap()) as f64,
                "int16" => i16::from_le_bytes(b.try_into().unwrap()) as f64,
                "uint16" => u16::from_le_bytes(b.try_into().unwrap()) as f64,
                _ => b[0] as f64,
            };
        }
        pos += s * f.len.unwrap_or(1);
    }
    unreachable!("{name} was resolved before")
}

impl Recording {
    /// Resolves `field` (`name` or `name[i]`, one level: the schemas are flat) on
    /// `topic`: `Ok(value)` of the last message (NaN for a JSON field), or what is wrong.
    fn resolve(&self, topic: &str, field: &str) -> Result<f64, String> {
        let ch = self
            .0
            .get(topic)
            .ok_or_else(|| format!("topic {topic} is not in the recording"))?;
        if ch.messages == 0 {
            return Err(format!("topic {topic} has no message"));
        }
        if ch.json {
            return if ch.json_keys.contains(field) {
                Ok(f64::NAN)
            } else {
                Err(format!(
                    "no message of {topic} has a key {field:?} (keys: {:?})",
                    ch.json_keys
                ))
            };
        }
        let (name, index) = match field.split_once('[') {
            Some((n, i)) => {
                let i = i
                    .strip_suffix(']')
                    .and_then(|i| i.parse::<usize>().ok())
                    .ok_or_else(|| format!("{topic}: {field:?} is not name[index]"))?;
                (n, Some(i))
            }
            None => (field, None),
        };
        let f = ch
            .fields
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, f)| f)
            .ok_or_else(|| format!("{topic} has no field {name:?}"))?;
        match (f.len, index) {
            (None, None) => {}
            (Some(n), Some(i)) if i < n => {}
            (Some(n), Some(i)) => {
                return Err(format!(
                    "{topic}.{name} has {n} elements: [{i}] is out of range"
                ));
            }
            (Some(n), None) => {
                return Err(format!("{topic}.{name} is an array of {n}: give an index"));
            }
            (None, Some(_)) => return Err(format!("{topic}.{name} is not an array")),
        }
        let v = cdr_value(&ch.fields, &ch.last, name, index.unwrap_or(0));
        if v.is_finite() {
            Ok(v)
        } else {
            Err(format!("{topic}.{field} reads {v} in the last message"))
        }
    }

    /// A Foxglove message path `/topic.field` (or `/topic.field[i]`): the topic is the
    /// longest recorded topic the path starts with, followed by `.`.
    fn resolve_foxglove(&self, path: &str) -> Result<f64, String> {
        self.split_topic(path, '.')
            .and_then(|(topic, field)| self.resolve(topic, field))
            .map_err(|e| format!("{path}: {e}"))
    }

    /// A PlotJuggler series `/topic/field` (or `/topic/field[i]`).
    fn resolve_plotjuggler(&self, series: &str) -> Result<f64, String> {
        self.split_topic(series, '/')
            .and_then(|(topic, field)| self.resolve(topic, field))
            .map_err(|e| format!("{series}: {e}"))
    }

    fn split_topic<'a>(&self, path: &'a str, sep: char) -> Result<(&'a str, &'a str), String> {
        self.0
            .keys()
            .filter(|t| path.len() > t.len() + 1 && path.starts_with(t.as_str()))
            .filter(|t| path[t.len()..].starts_with(sep))
            .max_by_key(|t| t.len())
            .map(|t| (&path[..t.len()], &path[t.len() + 1..]))
            .ok_or_else(|| {
                format!(
                    "names no recorded topic (recorded: {:?})",
                    self.0.keys().collect::<Vec<_>>()
                )
            })
    }
}

/// Every message path of a Foxglove layout, with the panel that names it; and every
/// problem of its structure (a panel the layout shows that has no config, a config no
/// layout shows, a panel type this check does not know).
fn foxglove_paths(layout: &Value) -> (Vec<(String, String)>, Vec<String>) {
    let configs = layout["configById"].as_object().expect("configById");
    let mut problems = Vec::new();
    let mut shown = BTreeSet::new();
    fn walk(node: &Value, configs: &serde_json::Map<String, Value>, shown: &mut BTreeSet<String>) {
        match node {
            Value::String(id) => {
                shown.insert(id.clone());
                if let Some(tabs) = configs.get(id).and_then(|c| c["tabs"].as_array()) {
                    for t in tabs {
                        walk(&t["layout"], configs, shown);
                    }
                }
            }
            Value::Object(split) => {
                walk(&split["first"], configs, shown);
                walk(&split["second"], configs, shown);
            }
            other => panic!("not a mosaic node: {other}"),
        }
    }
    walk(&layout["layout"], configs, &mut shown);
    for id in &shown {
        if !configs.contains_key(id) {
            problems.push(format!("panel {id} is in the layout but has no config"));
        }
    }
    let mut paths = Vec::new();
    for (id, cfg) in configs {
        if !shown.contains(id) {
            problems.push(format!(
                "panel {id} has a config but no place in the layout"
            ));
        }
        match id.split('!').next().unwrap() {
            "Plot" | "StateTransitions" => {
                let ps = cfg["paths"].as_array().cloned().unwrap_or_default();
                if ps.is_empty() {
                    problems.push(format!("panel {id} plots nothing"));
                }
                for p in ps {
                    paths.push((id.clone(), p["value"].as_str().unwrap().to_string()));
                }
            }
            "RawMessages" | "Table" => {
                paths.push((id.clone(), cfg["topicPath"].as_str().unwrap().to_string()));
            }
            "Tab" => {}
            other => problems.push(format!(
                "panel {id}: type {other} is not checked here (add it to tests/it/docs/layouts.rs)"
            )),
        }
    }
    (paths, problems)
}

/// Every problem of a Foxglove layout against a recording.
fn check_foxglove(layout: &Value, rec: &Recording) -> Vec<String> {
    let (paths, mut problems) = foxglove_paths(layout);
    for (panel, path) in paths {
        // A whole topic (Raw Messages, Table) or a field path.
        let found = match rec.0.get(&path) {
            Some(ch) if ch.messages > 0 => Ok(0.0),
            Some(_) => Err(format!("{path}: topic has no message")),
            None => rec.resolve_foxglove(&path),
        };
        if let Err(e) = found {
            problems.push(format!("{panel}: {e}"));
        }
    }
    problems
}

fn xml_unescape(s: &str) -> String {
    s.replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&")
}

/// The value of attribute `name` in the tag text `tag`.
fn attribute(tag: &str, name: &str) -> Option<String> {
    let key = format!(" {name}=\"");
    let at = tag.find(&key)? + key.len();
    let end = tag[at..].find('"')? + at;
    Some(xml_unescape(&tag[at..end]))
}

/// Every `<curve>` series of a PlotJuggler layout (`name`, or `curve_x`/`curve_y` of an
/// XY curve), and the number of `<plot>` areas and those without a curve.
fn plotjuggler_series(xml: &str) -> (Vec<String>, usize, usize) {
    let mut series = Vec::new();
    let (mut plots, mut empty) = (0, 0);
    for plot in xml.split("<plot ").skip(1) {
        plots += 1;
        let body = &plot[..plot.find("</plot>").unwrap_or(plot.len())];
        let curves: Vec<&str> = body
            .split("<curve ")
            .skip(1)
            .map(|c| &c[..c.find('>').unwrap()])
            .collect();
        if curves.is_empty() {
            empty += 1;
        }
        for c in curves {
            let tag = format!(" {c}");
            match (attribute(&tag, "curve_x"), attribute(&tag, "curve_y")) {
                (Some(x), Some(y)) => series.extend([x, y]),
                _ => series.push(attribute(&tag, "name").expect("a curve has a name")),
            }
        }
    }
    (series, plots, empty)
}

/// Every problem of a PlotJuggler layout against a recording.
fn check_plotjuggler(xml: &str, rec: &Recording) -> Vec<String> {
    let (series, plots, empty) = plotjuggler_series(xml);
    let mut problems = Vec::new();
    if plots == 0 {
        problems.push("the layout has no plot".to_string());
    }
    if empty > 0 {
        problems.push(format!("{empty} plot(s) without a curve"));
    }
    for s in series {
        if let Err(e) = rec.resolve_plotjuggler(&s) {
            problems.push(e);
        }
    }
    problems
}

fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

#[test]
fn every_path_of_the_layouts_is_in_a_recorded_run() {
    let _beside = crate::common::beside_others();
    let dir = common::temp_dir("layouts");
    let out = dir.join("run");
    let o = common::run_bench(&out, &["--mode", "lockstep", "--duration", "1"]);
    assert!(
        o.status.success(),
        "bench failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let rec = read_recording(&out.join("run.mcap"));

    let fox: Value =
        serde_json::from_str(&std::fs::read_to_string(repo_file(FOXGLOVE)).unwrap()).unwrap();
    let (paths, _) = foxglove_paths(&fox);
    let problems = check_foxglove(&fox, &rec);
    assert!(problems.is_empty(), "{FOXGLOVE}:\n{}", problems.join("\n"));
    // What the layout shows (the paper's figures, status, overruns and events).
    let named: BTreeSet<&str> = paths.iter().map(|(_, p)| p.as_str()).collect();
    for want in [
        "/msr/controller.er[0]",
        "/msr/controller.er[1]",
        "/msr/controller.em",
        "/msr/controller.tau_computed[0]",
        "/msr/controller.tau_applied[1]",
        "/msr/controller.xrd1",
        "/msr/plant.xr[0]",
        "/msr/plant.xm",
        "/msr/plant.contact_force",
        "/msr/controller.theta_dk",
        "/msr/plant.theta_dk",
        "/msr/controller.theta_r[9]",
        "/msr/controller.status",
        "/msr/controller.overruns",
        "/msr/events",
    ] {
        assert!(named.contains(want), "{FOXGLOVE} does not show {want}");
    }
    // The true θdk the Fig. 9 panel plots is the scenario's ks/KI, as the summary has it.
    let truth = rec.resolve("/msr/plant", "theta_dk").unwrap();
    let summary_truth = common::summary(&out)["theta_dk_true"].as_f64().unwrap();
    assert_eq!(truth, summary_truth, "recorded true θdk");

    let pj = std::fs::read_to_string(repo_file(PLOTJUGGLER)).unwrap();
    let problems = check_plotjuggler(&pj, &rec);
    assert!(
        problems.is_empty(),
        "{PLOTJUGGLER}:\n{}",
        problems.join("\n")
    );
    let (series, plots, _) = plotjuggler_series(&pj);
    // The same numeric plots as the Foxglove layout.
    let fox_numeric: BTreeSet<String> = paths
        .iter()
        .filter(|(id, p)| id.starts_with("Plot!") && !p.starts_with("/msr/events"))
        .map(|(_, p)| p.replacen("/msr/controller.", "/msr/controller/", 1))
        .map(|p| p.replacen("/msr/plant.", "/msr/plant/", 1))
        .collect();
    let pj_set: BTreeSet<String> = series.into_iter().collect();
    let missing: Vec<&String> = fox_numeric.difference(&pj_set).collect();
    assert!(missing.is_empty(), "{PLOTJUGGLER} lacks {missing:?}");
    println!(
        "{} Foxglove paths in {} panels and {} PlotJuggler series in {plots} plots resolve in {}",
        paths.len(),
        fox["configById"].as_object().unwrap().len(),
        pj_set.len(),
        out.join("run.mcap").display()
    );

    // The checker catches what it is there for: each of these breaks one panel.
    let broken = |from: &str, to: &str| {
        let text = serde_json::to_string(&fox).unwrap().replacen(from, to, 1);
        assert_ne!(
            text,
            serde_json::to_string(&fox).unwrap(),
            "{from} not in the layout"
        );
        check_foxglove(&serde_json::from_str(&text).unwrap(), &rec)
    };
    for (from, to, says) in [
        (
            "/msr/controller.em\"",
            "/msr/controller.e_m\"",
            "has no field \"e_m\"",
        ),
        ("tau_applied[1]", "tau_applied[2]", "[2] is out of range"),
        ("/msr/plant.xm\"", "/msr/plant.xm[0]\"", "is not an array"),
        (
            "/msr/controller.er[0]",
            "/msr/controller.er",
            "give an index",
        ),
        (
            "/msr/plant.contact_force",
            "/msr/truth.contact_force",
            "names no recorded topic",
        ),
        (
            "/msr/events.kind",
            "/msr/events.kinds",
            "has a key \"kinds\"",
        ),
        (
            "\"layout\":\"Tab!",
            "\"layout\":\"Plot!msrem\",\"x\":\"Tab!",
            "no place in the layout",
        ),
    ] {
        let p = broken(from, to);
        assert!(
            p.iter().any(|e| e.contains(says)),
            "{from} -> {to}: expected a problem saying {says:?}, got {p:?}"
        );
    }
    for (from, to, says) in [
        (
            "/msr/controller/em\"",
            "/msr/controller/e_m\"",
            "has no field \"e_m\"",
        ),
        (
            "/msr/plant/xr[0]",
            "/msr/plant/xr[5]",
            "[5] is out of range",
        ),
        (
            "/msr/plant/xm\"",
            "/msr/plant.xm\"",
            "names no recorded topic",
        ),
    ] {
        let text = pj.replacen(from, to, 1);
        assert_ne!(text, pj, "{from} not in the layout");
        let p = check_plotjuggler(&text, &rec);
        assert!(
            p.iter().any(|e| e.contains(says)),
            "{from} -> {to}: expected a problem saying {says:?}, got {p:?}"
        );
    }
}

/// The live stream (`msr-hil live`, `run --live`) advertises every topic the Foxglove
/// layout names, with the schema `run.mcap` records, so the layout works on both.
#[test]
fn the_live_stream_advertises_the_topics_of_the_foxglove_layout() {
    let _beside = crate::common::beside_others();
    let fox: Value =
        serde_json::from_str(&std::fs::read_to_string(repo_file(FOXGLOVE)).unwrap()).unwrap();
    let (paths, _) = foxglove_paths(&fox);
    let adv = msr_hil::live::foxglove::advertise();
    let channels = adv["channels"].as_array().unwrap();
    let advertised: BTreeMap<&str, &Value> = channels
        .iter()
        .map(|c| (c["topic"].as_str().unwrap(), c))
        .collect();
    for (panel, path) in &paths {
        let topic = advertised
            .keys()
            .filter(|t| path == *t || path.starts_with(&format!("{t}.")))
            .max_by_key(|t| t.len());
        assert!(topic.is_some(), "{panel}: {path} is not on the live stream");
    }
    // The live schemas are the recorded ones (the field paths resolve the same way).
    let text = |c: &Value| c["schema"].as_str().unwrap().to_string();
    use msr_hil::mcap_io::schemas::CdrMessage;
    assert_eq!(
        text(advertised["/msr/plant"]),
        msr_shared::wire::PlantTruth::schema()
    );
    assert_eq!(
        text(advertised["/msr/controller"]),
        msr_shared::wire::ControllerTelemetry::schema()
    );
}
