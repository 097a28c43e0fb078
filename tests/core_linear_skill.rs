//! The linear classifiers of the gesture-wise skill model against scikit-learn (fixtures from
//! scripts/fixtures/make_skill_fixtures.py): shrinkage LDA (`solver="lsqr"`), the one-vs-rest
//! squared-hinge linear SVM (`LinearSVC`), and the mean-imputing standardisation.

// Indices walk the fixture's rows and the model's matrices side by side.
#![allow(clippy::needless_range_loop)]

use serde_json::Value;
use surgemark::core::lda::{ShrinkageLda, Standardizer};
use surgemark::core::linalg::Matrix;
use surgemark::core::svm::LinearSvc;

fn fixture() -> Value {
    let path = format!(
        "{}/tests/fixtures/core/linear_skill_reference.json",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(path).expect("fixture")).expect("JSON")
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .expect("rows")
        .iter()
        .map(|r| {
            r.as_array()
                .expect("row")
                .iter()
                .map(|x| x.as_f64().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}

fn vec_f(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("f64"))
        .collect()
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol * (1.0 + b.abs()),
        "{what}: {a} vs scikit-learn {b}"
    );
}

struct Case {
    x: Matrix,
    z: Matrix,
    y: Vec<usize>,
    n_classes: usize,
    probe: Vec<Vec<f64>>,
    v: Value,
}

fn cases() -> Vec<Case> {
    fixture()["cases"]
        .as_array()
        .expect("cases")
        .iter()
        .map(|c| Case {
            x: Matrix::from_rows(&rows(&c["x"])).expect("x"),
            z: Matrix::from_rows(&rows(&c["z"])).expect("z"),
            y: c["y"]
                .as_array()
                .expect("y")
                .iter()
                .map(|v| v.as_u64().expect("label") as usize)
                .collect(),
            n_classes: c["n_classes"].as_u64().expect("n") as usize,
            probe: rows(&c["probe_z"]),
            v: c.clone(),
        })
        .collect()
}

#[test]
fn standardizer_matches_simple_imputer_then_standard_scaler() {
    for c in cases() {
        let s = Standardizer::fit(&c.x);
        let z = s.transform_rows(&c.x);
        for i in 0..z.rows() {
            for j in 0..z.cols() {
                close(z.get(i, j), c.z.get(i, j), 1e-12, "z");
            }
        }
    }
}

#[test]
fn shrinkage_lda_matches_scikit_learn() {
    for c in cases() {
        for r in c.v["lda"].as_array().expect("lda") {
            let a = r["shrinkage"].as_f64().expect("a");
            let m = ShrinkageLda::new(a)
                .fit(&c.z, &c.y, c.n_classes)
                .expect("fit");
            let coef = rows(&r["coef"]);
            let icpt = vec_f(&r["intercept"]);
            let pred = vec_f(&r["predict"]);
            if c.n_classes == 2 {
                // scikit-learn keeps one row for two classes: class 1 less class 0.
                for j in 0..m.n_features() {
                    close(
                        m.coef.get(1, j) - m.coef.get(0, j),
                        coef[0][j],
                        1e-9,
                        "coef",
                    );
                }
                close(m.intercept[1] - m.intercept[0], icpt[0], 1e-9, "intercept");
                let dec = vec_f(&r["decision"]);
                for (p, want) in c.probe.iter().zip(dec) {
                    let d = m.decision_function(p).expect("δ");
                    close(d[1] - d[0], want, 1e-9, "decision");
                }
            } else {
                for k in 0..c.n_classes {
                    for j in 0..m.n_features() {
                        close(m.coef.get(k, j), coef[k][j], 1e-9, "coef");
                    }
                    close(m.intercept[k], icpt[k], 1e-9, "intercept");
                }
                for (p, want) in c.probe.iter().zip(rows(&r["decision"])) {
                    let d = m.decision_function(p).expect("δ");
                    for k in 0..c.n_classes {
                        close(d[k], want[k], 1e-9, "decision");
                    }
                }
            }
            for (p, want) in c.probe.iter().zip(pred) {
                assert_eq!(m.predict(p).expect("predict"), want as usize, "α {a}");
            }
        }
    }
}

#[test]
fn linear_svc_matches_scikit_learn() {
    for c in cases() {
        for r in c.v["svm"].as_array().expect("svm") {
            let cc = r["c"].as_f64().expect("C");
            let m = LinearSvc::new(cc)
                .fit(&c.z, &c.y, c.n_classes)
                .expect("fit");
            assert!(m.converged.iter().all(|&v| v), "C {cc}");
            let coef = rows(&r["coef"]);
            let icpt = vec_f(&r["intercept"]);
            // Two classes: scikit-learn's one row is the class-1 classifier.
            let ks: Vec<usize> = if c.n_classes == 2 {
                vec![1]
            } else {
                (0..c.n_classes).collect()
            };
            for (row, &k) in ks.iter().enumerate() {
                for j in 0..m.n_features() {
                    close(m.coef.get(k, j), coef[row][j], 1e-5, "coef");
                }
                close(m.intercept[k], icpt[row], 1e-5, "intercept");
            }
            for (p, want) in c.probe.iter().zip(vec_f(&r["predict"])) {
                assert_eq!(m.predict(p).expect("predict"), want as usize, "C {cc}");
            }
        }
    }
}
