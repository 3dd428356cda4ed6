//! tch links and runs: a real tensor operation against its known result, in the test binary and
//! through the `hwr` binary itself (which must start without LD_LIBRARY_PATH).

#[test]
fn matmul_matches_known_result() {
    let a = tch::Tensor::from_slice(&[1f32, 2., 3., 4.]).reshape([2, 2]);
    let b = tch::Tensor::from_slice(&[5f32, 6., 7., 8.]).reshape([2, 2]);
    let got = Vec::<f32>::try_from(&a.matmul(&b).reshape([-1])).unwrap();
    assert_eq!(got, vec![19., 22., 43., 50.]);
    // A gradient, too: d/dx sum(x^2) = 2x.
    let x = tch::Tensor::from_slice(&[1f32, -2., 3.]).set_requires_grad(true);
    (&x * &x).sum(tch::Kind::Float).backward();
    assert_eq!(Vec::<f32>::try_from(&x.grad()).unwrap(), vec![2., -4., 6.]);
}

#[test]
fn hwr_binary_runs_without_ld_library_path() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hwr"))
        .args(["doctor", "--json"])
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("spawn hwr");
    assert!(
        out.status.success(),
        "hwr doctor failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(
        v["matmul_check"],
        serde_json::json!([19.0, 22.0, 43.0, 50.0])
    );
}
