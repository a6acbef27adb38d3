//! The controller against the 15 single-step vectors of docs/model.md §7
//! (`shared/vectors/controller_vectors.json` in this repository, or `$MSR_VECTORS_DIR`): every intermediate
//! of one step and the states after the update.
//!
//! Tolerance, 1e-9 relative, with an honest scale per quantity:
//! * a scalar is compared with its own magnitude, |a − b| ≤ 1e-9·|b|;
//! * a vector or matrix (xr, J, M̄ᵢ, F, τ, …) is one object: its entries are compared with
//!   the largest entry of the reference object (norm-wise relative error). A small entry
//!   of J⁻ᵀAJ⁻¹ carries the absolute round-off of the large ones, so an entry-wise
//!   relative test would only measure cancellation;
//! * each Yr column is a separate 2-vector (it multiplies its own parameter; the columns
//!   span ~1e-7 … 1e-1), so the scale is the column's largest entry;
//! * the states after the update are `before + T·rate`; what the step computes is the
//!   increment, so |a − b| ≤ 1e-9·|b − before| + 2ε·|b| (the last term is the rounding of
//!   the final sum, e.g. θ̂r ~ 1e6 plus an increment of 1e-3).
//!
//! A wrong sign or a missing term gives errors of order one; the largest ratio found is
//! printed per field.

use controller::law::{AdaptiveIntermediates, AdaptiveLaw, Measurement};
use msr_shared::config::{ControllerConfig, Gains};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::PathBuf;

const RTOL: f64 = 1e-9;

fn vectors_path() -> PathBuf {
    let dir = std::env::var_os("MSR_VECTORS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/vectors"));
    dir.join("controller_vectors.json")
}

fn load() -> Value {
    let p = vectors_path();
    let text = std::fs::read_to_string(&p)
        .unwrap_or_else(|e| panic!("cannot read {}: {e} (set MSR_VECTORS_DIR)", p.display()));
    serde_json::from_str(&text).expect("vectors parse")
}

fn num(v: &Value) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("expected a number, got {v}"))
}

fn arr<const N: usize>(v: &Value) -> [f64; N] {
    let a = v
        .as_array()
        .unwrap_or_else(|| panic!("expected array, got {v}"));
    assert_eq!(a.len(), N, "array length of {v}");
    std::array::from_fn(|i| num(&a[i]))
}

fn mat(v: &Value) -> [[f64; 2]; 2] {
    let a = v.as_array().expect("matrix");
    assert_eq!(a.len(), 2);
    [arr(&a[0]), arr(&a[1])]
}

/// The controller configuration of `meta` (gains from `meta.gains`, null θ̂r defaults =
/// 0.5·true, 0, 20·true).
fn config(meta: &Value) -> ControllerConfig {
    let g = &meta["gains"];
    let gains = Gains {
        k1: num(&g["k1"]),
        k2: num(&g["k2"]),
        k3: arr(&g["k3"]),
        alpha1: num(&g["alpha1"]),
        alpha2: num(&g["alpha2"]),
        alpha3: num(&g["alpha3"]),
        alpha: arr(&g["alpha"]),
        gamma: num(&g["Gamma"]),
        gamma_r: arr(&g["Gamma_r"]),
    };
    let d = &meta["controller_defaults"];
    let thr_true: [f64; 10] = arr(&meta["theta_r_true"]);
    let or = |v: &Value, default: [f64; 10]| if v.is_null() { default } else { arr(v) };
    let cfg = ControllerConfig {
        gains,
        xmd: num(&d["xmd"]),
        xrd2: num(&d["xrd2"]),
        x0: num(&d["x0"]),
        l1: num(&d["l1"]),
        l2: num(&d["l2"]),
        theta_dk0: num(&d["thdk0"]),
        theta_dk_bounds: [num(&d["thdk_lo"]), num(&d["thdk_hi"])],
        theta_dk_layer: num(&d["thdk_w"]),
        theta_r0: or(&d["thr0"], thr_true.map(|t| 0.5 * t)),
        theta_r_lo: or(&d["thr_lo"], [0.0; 10]),
        theta_r_hi: or(&d["thr_hi"], thr_true.map(|t| 20.0 * t)),
        ef0: num(&d["ef0"]),
        use_projection_derivative: d["use_projection_derivative"].as_bool().expect("bool"),
        adapt: d["adapt"].as_bool().expect("bool"),
        ..ControllerConfig::default()
    };
    // The controller must not need to know the plant: l1, l2 and x0 agree with it.
    assert_eq!(cfg.l1, num(&meta["plant"]["l1"]));
    assert_eq!(cfg.x0, num(&meta["plant"]["x0"]));
    cfg
}

/// Collects comparison results of all cases and fields.
#[derive(Default)]
struct Checker {
    failures: Vec<String>,
    worst: BTreeMap<&'static str, f64>,
    compared: usize,
}

impl Checker {
    fn one(&mut self, case: &str, field: &'static str, idx: &str, got: f64, want: f64, tol: f64) {
        self.compared += 1;
        let err = (got - want).abs();
        let ratio = if tol > 0.0 {
            err / tol
        } else if err == 0.0 {
            0.0
        } else {
            f64::INFINITY
        };
        let w = self.worst.entry(field).or_insert(0.0);
        *w = w.max(ratio);
        if err.is_nan() || err > tol {
            self.failures.push(format!(
                "{case}: {field}{idx}: got {got:e}, want {want:e}, |diff| {err:e} > tol {tol:e}"
            ));
        }
    }

    fn scalar(&mut self, case: &str, field: &'static str, got: f64, want: &Value) {
        let w = num(want);
        self.one(case, field, "", got, w, RTOL * w.abs());
    }

    /// One object compared norm-wise: scale = largest reference entry.
    fn block(&mut self, case: &str, field: &'static str, got: &[f64], want: &[f64]) {
        assert_eq!(got.len(), want.len());
        let scale = want.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            self.one(case, field, &format!("[{i}]"), *g, *w, RTOL * scale);
        }
    }

    fn vec2(&mut self, case: &str, field: &'static str, got: [f64; 2], want: &Value) {
        self.block(case, field, &got, &arr::<2>(want));
    }

    fn mat2(&mut self, case: &str, field: &'static str, got: &[[f64; 2]; 2], want: &Value) {
        let w = mat(want);
        self.block(case, field, got.as_flattened(), w.as_flattened());
    }

    /// A state after the update: the increment is what is checked.
    fn after(
        &mut self,
        case: &str,
        field: &'static str,
        idx: &str,
        got: f64,
        want: f64,
        before: f64,
    ) {
        let tol = RTOL * (want - before).abs() + 2.0 * f64::EPSILON * want.abs();
        self.one(case, field, idx, got, want, tol);
    }
}

fn check_case(ck: &mut Checker, cfg: &ControllerConfig, case: &Value) -> AdaptiveIntermediates {
    let label = case["label"].as_str().expect("label").to_string();
    let inp = &case["inputs"];
    let t = num(&inp["T"]);
    let mut law = AdaptiveLaw::new(cfg, t);
    let thr0: [f64; 10] = arr(&inp["thr_hat"]);
    let (ef0, thdk0) = (num(&inp["ef"]), num(&inp["thdk_hat"]));
    law.set_state(ef0, thdk0, thr0);
    let m = Measurement {
        q: arr(&inp["q"]),
        qdot: arr(&inp["qdot"]),
        xm: num(&inp["xm"]),
        xmdot: num(&inp["xmdot"]),
    };
    let it = law.compute(&m);
    let c = label.as_str();

    let d = &case["desired"];
    let known_desired = [
        "em", "em_d", "Yd", "eta", "ef_d", "mu", "P", "P_mu", "P_th", "xrd1", "xrd1_d", "a0", "b",
    ];
    for k in d.as_object().expect("desired").keys() {
        assert!(
            known_desired.contains(&k.as_str()),
            "{c}: unchecked field desired.{k}"
        );
    }
    ck.scalar(c, "em", it.em, &d["em"]);
    ck.scalar(c, "em_d", it.em_d, &d["em_d"]);
    ck.scalar(c, "Yd", it.yd, &d["Yd"]);
    ck.scalar(c, "eta", it.eta_m, &d["eta"]);
    ck.scalar(c, "ef_d", it.ef_d, &d["ef_d"]);
    ck.scalar(c, "mu", it.mu, &d["mu"]);
    ck.scalar(c, "P", it.p, &d["P"]);
    ck.scalar(c, "P_mu", it.p_mu, &d["P_mu"]);
    ck.scalar(c, "P_th", it.p_theta, &d["P_th"]);
    ck.scalar(c, "xrd1", it.xrd1, &d["xrd1"]);
    ck.scalar(c, "xrd1_d", it.xrd1_d, &d["xrd1_d"]);
    ck.scalar(c, "a0", it.a0, &d["a0"]);
    ck.scalar(c, "b", it.b, &d["b"]);

    let r = &case["robot"];
    let known_robot = [
        "xr", "xrdot", "J", "er", "er_dot", "rr", "Lambda", "delta", "Mbar", "Cbar", "v_ref",
        "a_ref0",
    ];
    for k in r.as_object().expect("robot").keys() {
        assert!(
            known_robot.contains(&k.as_str()),
            "{c}: unchecked field robot.{k}"
        );
    }
    ck.vec2(c, "xr", it.xr, &r["xr"]);
    ck.vec2(c, "xrdot", it.xrdot, &r["xrdot"]);
    ck.mat2(c, "J", &it.j, &r["J"]);
    ck.vec2(c, "er", it.er, &r["er"]);
    ck.vec2(c, "er_dot", it.er_dot, &r["er_dot"]);
    ck.vec2(c, "rr", it.rr, &r["rr"]);
    // Λ is a flag: exact.
    ck.one(c, "Lambda", "", it.lambda, num(&r["Lambda"]), 0.0);
    ck.scalar(c, "delta", it.delta, &r["delta"]);
    let (mbar, cbar) = (&r["Mbar"], &r["Cbar"]);
    assert_eq!(
        (mbar.as_array().map(Vec::len), cbar.as_array().map(Vec::len)),
        (Some(3), Some(3))
    );
    for (i, name) in ["Mbar[1]", "Mbar[s]", "Mbar[2]"].into_iter().enumerate() {
        ck.mat2(c, name, &it.mbar[i], &mbar[i]);
    }
    for (i, name) in ["Cbar[1]", "Cbar[s]", "Cbar[2]"].into_iter().enumerate() {
        ck.mat2(c, name, &it.cbar[i], &cbar[i]);
    }
    ck.vec2(c, "v_ref", it.v_ref, &r["v_ref"]);
    ck.vec2(c, "a_ref0", it.a_ref0, &r["a_ref0"]);

    let yr = case["Yr"].as_array().expect("Yr");
    assert_eq!(yr.len(), 2, "{c}: Yr rows");
    let yr_want: [[f64; 10]; 2] = [arr(&yr[0]), arr(&yr[1])];
    const YR_COL: [&str; 10] = [
        "Yr[:,1]", "Yr[:,2]", "Yr[:,3]", "Yr[:,4]", "Yr[:,5]", "Yr[:,6]", "Yr[:,7]", "Yr[:,8]",
        "Yr[:,9]", "Yr[:,10]",
    ];
    for col in 0..10 {
        ck.block(
            c,
            YR_COL[col],
            &[it.yr[0][col], it.yr[1][col]],
            &[yr_want[0][col], yr_want[1][col]],
        );
    }
    ck.vec2(c, "F", it.f, &case["F"]);
    ck.vec2(c, "tau", it.tau, &case["tau"]);

    // Step 7.
    law.update(&it);
    let a = &case["after_update"];
    ck.after(c, "after.ef", "", law.ef(), num(&a["ef"]), ef0);
    ck.after(
        c,
        "after.thdk_hat",
        "",
        law.theta_dk(),
        num(&a["thdk_hat"]),
        thdk0,
    );
    let thr_want: [f64; 10] = arr(&a["thr_hat"]);
    for i in 0..10 {
        ck.after(
            c,
            "after.thr_hat",
            &format!("[{i}]"),
            law.theta_r()[i],
            thr_want[i],
            thr0[i],
        );
    }
    it
}

#[test]
fn all_controller_vectors_match() {
    let v = load();
    let cfg = config(&v["meta"]);
    let cases = v["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 15, "docs/model.md §7 promises 15 cases");
    let mut ck = Checker::default();
    let mut in_layer = 0;
    let mut contact = 0;
    for case in cases {
        let it = check_case(&mut ck, &cfg, case);
        in_layer += usize::from(it.p_theta != 0.0);
        contact += usize::from(it.lambda == 1.0);
    }
    eprintln!(
        "compared {} values; worst |diff|/tol per field:",
        ck.compared
    );
    for (field, w) in &ck.worst {
        eprintln!("  {field:16} {w:.3e}");
    }
    assert!(
        ck.failures.is_empty(),
        "{} mismatches:\n{}",
        ck.failures.len(),
        ck.failures.join("\n")
    );
    // The vectors exercise both projection layers and contact.
    assert_eq!(in_layer, 2);
    assert!(contact >= 6);
}

/// The check itself can fail: a perturbed state must be caught.
#[test]
fn a_wrong_state_is_detected() {
    let v = load();
    let cfg = config(&v["meta"]);
    let mut case = v["cases"][7].clone();
    let ef = num(&case["inputs"]["ef"]);
    case["inputs"]["ef"] = Value::from(ef + 1e-6 * ef.abs().max(1e-3));
    let mut ck = Checker::default();
    check_case(&mut ck, &cfg, &case);
    assert!(!ck.failures.is_empty());
}
