//! The unit-length normalisation of the actor's output in the update: its hand-written backward
//! against autograd, per row and over the batch (defect 1), and each half of the batch-wide one.

use super::{Batch, Ddpg, DdpgConfig, batch, build, dir, small, snapshot, to_vec};
use crate::ddpg::ActionNorm;
use crate::ddpg::config::NormOver;
use tch::{Device, Kind, Tensor};

/// The hand-written backward of the unit-length normalisation equals autograd's, including a
/// clamped row (‖tanh z‖ < ε). At exactly z = 0 autograd's sqrt gives NaN; ours stays finite.
#[test]
fn unit_action_backward_matches_autograd() {
    use crate::act::UnitActions;
    tch::manual_seed(3);
    let z = Tensor::randn([6, 2], (Kind::Float, Device::Cpu)) * 2.0;
    let _ = z.get(2).fill_(3e-7);
    let z = z.set_requires_grad(true);
    let da = Tensor::randn([6, 2], (Kind::Float, Device::Cpu));
    let unit = UnitActions::new(&z, 1e-6, NormOver::Row);
    let want = Tensor::run_backward(&[(&unit.a * &da).sum(Kind::Float)], &[&z], false, false);
    let got = unit.backward(&da);
    let (got, want) = (to_vec(&got), to_vec(&want[0]));
    for (g, w) in got.iter().zip(&want) {
        assert!(
            (g - w).abs() <= 1e-5 * w.abs().max(1.0),
            "{got:?} vs autograd {want:?}"
        );
    }
    assert!(
        got[4].abs() > 1e4,
        "the clamped row is scaled by 1/ε: {got:?}"
    );
    let zero = UnitActions::new(
        &Tensor::zeros([1, 2], (Kind::Float, Device::Cpu)),
        1e-6,
        NormOver::Row,
    );
    let g = to_vec(&zero.backward(&Tensor::ones([1, 2], (Kind::Float, Device::Cpu))));
    assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
}

/// The authors' batch-wide normalisation (`ActionNorm::Batch`, defect 1 kept for experiments):
/// one norm for the whole batch, so the rows of a batch of n are about 1/√n long and together
/// have norm 1, and its hand-written backward equals autograd's.
#[test]
fn batch_wide_action_norm_divides_by_one_norm_and_its_backward_matches_autograd() {
    use crate::act::UnitActions;
    tch::manual_seed(4);
    let z = (Tensor::randn([16, 2], (Kind::Float, Device::Cpu)) * 2.0).set_requires_grad(true);
    let da = Tensor::randn([16, 2], (Kind::Float, Device::Cpu));
    let unit = UnitActions::new(&z, 1e-6, NormOver::Batch);
    let total = unit.a.square().sum(Kind::Float).double_value(&[]);
    assert!(
        (total - 1.0).abs() < 1e-5,
        "the batch has norm 1, got {total}"
    );
    let rows = to_vec(
        &unit
            .a
            .square()
            .sum_dim_intlist(&[1i64][..], false, Kind::Float),
    );
    assert!(
        rows.iter().all(|&r| r < 1.0),
        "every row is shorter than a unit step: {rows:?}"
    );
    let want = Tensor::run_backward(&[(&unit.a * &da).sum(Kind::Float)], &[&z], false, false);
    let (got, want) = (to_vec(&unit.backward(&da)), to_vec(&want[0]));
    for (g, w) in got.iter().zip(&want) {
        assert!(
            (g - w).abs() <= 1e-5 * w.abs().max(1.0),
            "{got:?} vs autograd {want:?}"
        );
    }
}

/// `action_norm = "batch"` changes the updates but never acting: `act` gives unit rows.
#[test]
fn batch_wide_action_norm_changes_training_not_acting() {
    let cfg = |action_norm| {
        small(DdpgConfig {
            action_norm,
            ..Default::default()
        })
    };
    let (mut row, mut batch) = (build(cfg(ActionNorm::Row)), build(cfg(ActionNorm::Batch)));
    let obs = Tensor::randn([8, 2], (Kind::Float, Device::Cpu));
    let norms = |d: &Ddpg| {
        to_vec(
            &d.act(&obs)
                .unwrap()
                .square()
                .sum_dim_intlist(&[1i64][..], false, Kind::Float),
        )
    };
    assert!(
        norms(&batch).iter().all(|n| (n - 1.0).abs() < 1e-5),
        "{:?}",
        norms(&batch)
    );
    assert_eq!(
        to_vec(&row.act(&obs).unwrap()),
        to_vec(&batch.act(&obs).unwrap())
    );
    let b = Batch::synthetic(64, 2, 2, 7, Device::Cpu).unwrap();
    for _ in 0..5 {
        row.update(&b).unwrap();
        batch.update(&b).unwrap();
    }
    assert_ne!(
        to_vec(&row.act(&obs).unwrap()),
        to_vec(&batch.act(&obs).unwrap()),
        "the two normalisations train differently"
    );
}

/// The halves of defect 1: `batch-target` normalises over the batch in the target pass only and
/// `batch-policy` in the policy pass only. The critic's step reads only the target pass, so after
/// one update `batch-target`'s critic is `batch`'s and `batch-policy`'s is `row`'s; on a batch of
/// terminal transitions the target pass is unused, so the actors follow the policy pass:
/// `batch-target`'s is `row`'s and `batch-policy`'s is `batch`'s. The names parse.
#[test]
fn each_half_of_the_batch_wide_norm_acts_in_its_own_pass_only() {
    let modes = [
        ActionNorm::Row,
        ActionNorm::Batch,
        ActionNorm::BatchTarget,
        ActionNorm::BatchPolicy,
    ];
    let after_one_update = |b: &Batch| -> Vec<Vec<Vec<Vec<f32>>>> {
        modes
            .iter()
            .map(|&action_norm| {
                let mut d = build(small(DdpgConfig {
                    action_norm,
                    ..Default::default()
                }));
                d.update(b).unwrap();
                snapshot(&d)
            })
            .collect()
    };
    let n = 64;
    let obs: Vec<f32> = (0..n * 2)
        .map(|i| ((i * 37 % 101) as f32) / 50.0 - 1.0)
        .collect();
    let action: Vec<f32> = (0..n).flat_map(dir).collect();
    let reward: Vec<f32> = (0..n).map(|i| (i % 3) as f32 - 1.0).collect();
    let all_terminal = batch(&obs, &action, &reward, &obs, &vec![1.0; n], 2);
    let [row, whole, target, policy] = <[_; 4]>::try_from(after_one_update(
        &Batch::synthetic(64, 2, 2, 7, Device::Cpu).unwrap(),
    ))
    .unwrap();
    // snapshot: online actor, target actor, online critic, target critic.
    assert_eq!(target[2], whole[2]);
    assert_eq!(policy[2], row[2]);
    assert_ne!(
        row[2], whole[2],
        "the target pass changes the critic's step"
    );
    let [row, whole, target, policy] = <[_; 4]>::try_from(after_one_update(&all_terminal)).unwrap();
    assert_eq!(target[0], row[0]);
    assert_eq!(policy[0], whole[0]);
    assert_ne!(row[0], whole[0], "the policy pass changes the actor's step");
    for (name, mode) in [
        ("row", ActionNorm::Row),
        ("batch", ActionNorm::Batch),
        ("batch-target", ActionNorm::BatchTarget),
        ("batch-policy", ActionNorm::BatchPolicy),
    ] {
        let cfg: DdpgConfig =
            serde_json::from_str(&format!(r#"{{"action_norm": "{name}"}}"#)).unwrap();
        assert_eq!(cfg.action_norm, mode);
    }
    assert!(serde_json::from_str::<DdpgConfig>(r#"{"action_norm": "target"}"#).is_err());
}
