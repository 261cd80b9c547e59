//! The IPIV-DQN loss against the authors' TF2/Keras semantics: every case of
//! `tests/fixtures/ipiv_loss_reference.json` (copied from the project's shared/reference/; it
//! mirrors amirloe/IPIV-DQN src/losses.py::ipiv_dqn_loss in float64; we compare f32 at rtol 1e-5).

use candle_core::{Device, Tensor};
use ipiv::agent::loss::ipiv_loss;
use ipiv::config::{IpivConfig, PiRows};
use serde_json::Value;

fn matrix(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect()
}

fn close(got: f64, want: f64, what: &str) {
    let tol = 1e-5 * want.abs().max(1.0);
    assert!((got - want).abs() <= tol, "{what}: got {got}, want {want}");
}

#[test]
fn loss_matches_every_reference_case_in_both_mask_forms() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ipiv_loss_reference.json"
    ))
    .unwrap();
    let doc: Value = serde_json::from_str(&text).unwrap();
    let cases = doc["cases"].as_array().unwrap();
    assert!(!cases.is_empty());
    for (ci, case) in cases.iter().enumerate() {
        let a = case["A"].as_u64().unwrap() as usize;
        let b = case["B"].as_u64().unwrap() as usize;
        let pred = matrix(&case["y_pred"]);
        let y = matrix(&case["y_true"]);
        let actions: Vec<usize> = case["actions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap() as usize)
            .collect();
        let h = &case["hyper"];
        let p = IpivConfig {
            alpha: h["alpha"].as_f64().unwrap(),
            beta: h["beta"].as_f64().unwrap(),
            lambda: h["lambda"].as_f64().unwrap(),
            soften: h["soften"].as_f64().unwrap(),
            pi_rows: PiRows::All, // the authors' form, which the fixture encodes
            ..IpivConfig::default()
        };
        let col = |off: usize| -> Tensor {
            let v: Vec<f32> = pred
                .iter()
                .flat_map(|r| (0..a).map(move |j| r[off + j] as f32))
                .collect();
            Tensor::from_vec(v, (b, a), &Device::Cpu).unwrap()
        };
        let (upper, lower, v) = (col(0), col(a), col(2 * a));
        let q = ((&v * (&upper - &lower).unwrap()).unwrap() + &lower).unwrap();
        let yt = Tensor::from_vec(
            y.iter().flatten().map(|&x| x as f32).collect::<Vec<_>>(),
            (b, a),
            &Device::Cpu,
        )
        .unwrap();
        let mut m = vec![0f32; b * a];
        for (row, &act) in actions.iter().enumerate() {
            m[row * a + act] = 1.0;
        }
        let mask = Tensor::from_vec(m, (b, a), &Device::Cpu).unwrap();
        let (loss, stats) = ipiv_loss(&upper, &lower, &q, &yt, &mask, &p).unwrap();
        let loss = f64::from(loss.to_scalar::<f32>().unwrap());
        for variant in ["sign_mask_variant", "explicit_mask_variant"] {
            let r = &case[variant];
            close(
                loss,
                r["keras_mean_over_A_times_B"].as_f64().unwrap(),
                &format!("case {ci} {variant} total"),
            );
            for pa in r["per_action"].as_array().unwrap() {
                let k = pa["action"].as_u64().unwrap() as usize;
                let what = format!("case {ci} {variant} action {k}");
                close(
                    f64::from(stats.picp_soft().unwrap()[k]),
                    pa["PICP_soft"].as_f64().unwrap(),
                    &format!("{what} PICP_soft"),
                );
                close(
                    f64::from(stats.picp_hard().unwrap()[k]),
                    pa["PICP_hard"].as_f64().unwrap(),
                    &format!("{what} PICP_hard"),
                );
                close(
                    f64::from(stats.mpiw_capt().unwrap()[k]),
                    pa["MPIW_capt"].as_f64().unwrap(),
                    &format!("{what} MPIW_capt"),
                );
                close(
                    f64::from(stats.pi_loss().unwrap()[k]),
                    pa["pi_loss"].as_f64().unwrap(),
                    &format!("{what} pi_loss"),
                );
            }
        }
    }
}
