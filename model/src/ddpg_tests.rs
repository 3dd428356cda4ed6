//! DDPG tests. Each can fail: they check values, not that code runs.

use crate::ddpg::{Batch, Columns, Ddpg, DdpgConfig, WeightDecayMode};

mod action_norm;
use crate::{ModelError, Policy};
use tch::{Device, Kind, Tensor};

fn small(cfg: DdpgConfig) -> DdpgConfig {
    DdpgConfig {
        obs_dim: 2,
        act_dim: 2,
        // 128 wide, so that the bf16 variants really run their hidden product in bf16.
        hidden: vec![128, 128],
        ..cfg
    }
}

/// A learner on the CPU.
fn build(cfg: DdpgConfig) -> Ddpg {
    Ddpg::new(cfg, Device::Cpu).unwrap()
}

/// A learner with the default config but for its seed.
fn seeded(seed: u64) -> Ddpg {
    build(DdpgConfig {
        seed,
        ..Default::default()
    })
}

/// `small`, with the settings the convergence tests share: critic lr 1e-3, τ = 0.05, no weight
/// decay, no gradient clipping.
fn learner(cfg: DdpgConfig) -> Ddpg {
    build(small(DdpgConfig {
        critic_lr: 1e-3,
        tau: 0.05,
        weight_decay: 0.0,
        max_grad_norm: None,
        ..cfg
    }))
}

/// `steps` updates on the same batch.
fn train(ddpg: &mut Ddpg, batch: &Batch, steps: usize) {
    for _ in 0..steps {
        ddpg.update(batch).unwrap();
    }
}

/// `n` random transitions with 20-wide observations and 2-wide actions.
fn synthetic(n: usize, seed: u64) -> Batch {
    Batch::synthetic(n, 20, 2, seed, Device::Cpu).unwrap()
}

fn batch(
    obs: &[f32],
    action: &[f32],
    reward: &[f32],
    next_obs: &[f32],
    terminal: &[f32],
    od: usize,
) -> Batch {
    Batch::from_columns(
        Columns {
            obs,
            action,
            reward,
            next_obs,
            terminal,
        },
        od,
        2,
        Device::Cpu,
    )
    .unwrap()
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    let t = t.detach().to_kind(Kind::Float).contiguous().view([-1]);
    Vec::<f32>::try_from(&t).unwrap()
}

/// The online critic's parameters.
fn critic_params(ddpg: &Ddpg) -> Vec<Vec<f32>> {
    ddpg.nets()[1]
        .0
        .params()
        .iter()
        .map(|p| to_vec(p))
        .collect()
}

fn snapshot(ddpg: &Ddpg) -> Vec<Vec<Vec<f32>>> {
    ddpg.nets()
        .iter()
        .flat_map(|(o, t)| {
            [
                o.params().iter().map(|p| to_vec(p)).collect(),
                t.params().iter().map(|p| to_vec(p)).collect(),
            ]
        })
        .collect()
}

fn max_abs_diff(a: &[Vec<Vec<f32>>], b: &[Vec<Vec<f32>>]) -> f32 {
    a.iter()
        .flatten()
        .flatten()
        .zip(b.iter().flatten().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Unit action `i` of 8 directions.
fn dir(i: usize) -> [f32; 2] {
    let th = i as f32 * std::f32::consts::TAU / 8.0;
    [th.cos(), th.sin()]
}

/// Chain: state A → B with reward 0 (not terminal: must bootstrap), B → end with reward 1
/// (terminal), and C → end with reward 0 but terminal (must not bootstrap even though its
/// next state is B). With γ = 0.9: Q(A) = 0.9, Q(B) = 1, Q(C) = 0, whatever the action.
#[test]
fn critic_converges_to_the_known_q_of_a_two_step_chain() {
    chain(crate::Precision::F32);
}

/// The same in bf16 mixed precision: evidence that the cheaper arithmetic still learns values.
#[test]
fn critic_converges_to_the_known_q_of_a_two_step_chain_in_bf16() {
    chain(crate::Precision::Bf16);
}

fn chain(precision: crate::Precision) {
    let mut ddpg = learner(DdpgConfig {
        precision,
        actor_lr: 1e-4,
        gamma: 0.9,
        critic_loss: crate::CriticLoss::Mse,
        ..Default::default()
    });
    let (a, b, c) = ([0.5f32, -0.5], [-0.5f32, 0.5], [0.5f32, 0.5]);
    let (mut obs, mut act, mut rew, mut next, mut term) = (vec![], vec![], vec![], vec![], vec![]);
    for i in 0..24 {
        let (s, r, t) = match i % 3 {
            0 => (a, 0.0, 0.0),
            1 => (b, 1.0, 1.0),
            _ => (c, 0.0, 1.0),
        };
        obs.extend(s);
        act.extend(dir(i % 8));
        rew.push(r);
        next.extend(b);
        term.push(t);
    }
    train(&mut ddpg, &batch(&obs, &act, &rew, &next, &term, 2), 2500);
    let q = ddpg
        .q_value(
            &Tensor::from_slice(&obs).view([-1, 2]),
            &Tensor::from_slice(&act).view([-1, 2]),
        )
        .unwrap();
    let q = to_vec(&q);
    for (i, qi) in q.iter().enumerate() {
        let want = [0.9, 1.0, 0.0][i % 3];
        assert!(
            (qi - want).abs() < 0.05,
            "Q[{i}] = {qi}, want {want} (all: {q:?})"
        );
    }
}

/// One-step bandit: reward = a·d for a fixed direction d, terminal. The actor must turn to d.
#[test]
fn actor_moves_toward_the_better_action() {
    bandit(crate::Precision::F32);
}

#[test]
fn actor_moves_toward_the_better_action_in_bf16() {
    bandit(crate::Precision::Bf16);
}

fn bandit(precision: crate::Precision) {
    let mut ddpg = learner(DdpgConfig {
        precision,
        actor_lr: 1e-3,
        ..Default::default()
    });
    let d = [0.6f32, -0.8];
    let s = Tensor::from_slice(&[0.1f32, 0.2, -0.3, 0.4, 0.0, -0.7]).view([3, 2]);
    let cos = |ddpg: &Ddpg| -> Vec<f32> {
        to_vec(&ddpg.act(&s).unwrap())
            .chunks(2)
            .map(|a| a[0] * d[0] + a[1] * d[1])
            .collect()
    };
    let before = cos(&ddpg);
    let (mut obs, mut act, mut rew) = (vec![], vec![], vec![]);
    for i in 0..64 {
        obs.extend([(i as f32 / 32.0) - 1.0, ((i * 7 % 64) as f32 / 32.0) - 1.0]);
        let a = dir(i % 8);
        act.extend(a);
        rew.push(a[0] * d[0] + a[1] * d[1]);
    }
    train(
        &mut ddpg,
        &batch(&obs, &act, &rew, &obs, &[1.0; 64], 2),
        1500,
    );
    let after = cos(&ddpg);
    for (b, a) in before.iter().zip(&after) {
        assert!(
            *a > 0.95,
            "cos(action, best) = {a} after training (before {b}); all {after:?}"
        );
    }
    assert!(
        before.iter().any(|b| *b < 0.9),
        "the start must not already be optimal: {before:?}"
    );
}

#[test]
fn targets_move_by_exactly_tau_and_fused_matches_tensor_ops() {
    let tau = 0.004;
    let cfg = DdpgConfig {
        tau,
        actor_lr: 1e-2,
        critic_lr: 1e-2,
        ..Default::default()
    };
    let mut fused = build(cfg.clone());
    let mut plain = build(cfg);
    plain.set_fused(false);
    let batch = synthetic(64, 1);
    for step in 0..4 {
        let before = snapshot(&fused);
        let m1 = fused.update(&batch).unwrap();
        let m2 = plain.update(&batch).unwrap();
        let after = snapshot(&fused);
        // before/after = [actor, actor_target, critic, critic_target].
        for net in [0, 2] {
            for (p, (t0, t1)) in after[net]
                .iter()
                .zip(before[net + 1].iter().zip(&after[net + 1]))
            {
                for k in 0..p.len() {
                    let want = t0[k] + tau as f32 * (p[k] - t0[k]);
                    assert!(
                        (t1[k] - want).abs() <= 1e-6 * (1.0 + want.abs()),
                        "net {net} step {step}: target {} want {want}",
                        t1[k]
                    );
                }
            }
            let moved = after[net]
                .iter()
                .flatten()
                .zip(before[net].iter().flatten())
                .any(|(a, b)| a != b);
            assert!(moved, "online net {net} did not change");
        }
        if step == 0 {
            // The critic step sees identical inputs in both; the actor step then sees critics that
            // differ by rounding, which its near-zero gradient elements amplify in Adam's
            // eps regime, so later steps are compared by `mlp::tests` on identical inputs.
            let other = snapshot(&plain);
            for net in [2, 3] {
                let d = max_abs_diff(&after[net..net + 1], &other[net..net + 1]);
                assert!(d < 1e-6, "fused and tensor-op critic steps differ by {d}");
            }
        }
        assert!(
            (m1.critic_grad_norm - m2.critic_grad_norm).abs() < 1e-4 * m1.critic_grad_norm.max(1.0)
        );
        assert!(
            (m1.actor_grad_norm - m2.actor_grad_norm).abs() < 1e-3 * m1.actor_grad_norm.max(1e-3)
        );
    }
}

/// After Adam's first step m = (1 − β1)·g, so ‖m‖ / (1 − β1) is the norm of the gradient that was
/// really applied.
fn applied_norm(ddpg: &Ddpg, net: usize) -> f64 {
    let m = if net == 0 {
        &ddpg.actor_m()
    } else {
        &ddpg.critic_m()
    };
    let sumsq: f64 = m
        .iter()
        .map(|t| t.square().sum(Kind::Double).double_value(&[]))
        .sum();
    sumsq.sqrt() / (1.0 - ddpg.config().adam_beta1)
}

#[test]
fn clipping_caps_the_global_norm() {
    let batch = synthetic(64, 2);
    for fused in [true, false] {
        let capped_at = |max_grad_norm| {
            let mut ddpg = build(DdpgConfig {
                max_grad_norm,
                weight_decay: 0.0,
                ..Default::default()
            });
            ddpg.set_fused(fused);
            ddpg
        };
        let mut free = capped_at(None);
        let m = free.update(&batch).unwrap();
        let applied = applied_norm(&free, 1);
        assert!(
            (applied - m.critic_grad_norm).abs() < 1e-3 * m.critic_grad_norm,
            "unclipped: applied {applied} vs {}",
            m.critic_grad_norm
        );
        let cap = m.critic_grad_norm / 10.0;
        let mut clipped = capped_at(Some(cap));
        let mc = clipped.update(&batch).unwrap();
        assert!(
            (mc.critic_grad_norm - m.critic_grad_norm).abs() < 1e-3 * m.critic_grad_norm,
            "reported norm is before clipping"
        );
        let applied = applied_norm(&clipped, 1);
        assert!(
            (applied - cap).abs() < 1e-3 * cap,
            "clipped: applied {applied}, cap {cap}"
        );
    }
}

#[test]
fn weight_decay_really_acts_in_both_modes() {
    let batch = synthetic(64, 3);
    let lam = 0.5;
    let base = DdpgConfig {
        max_grad_norm: None,
        critic_lr: 1e-2,
        ..Default::default()
    };
    let decaying = |weight_decay, weight_decay_mode| {
        build(DdpgConfig {
            weight_decay,
            weight_decay_mode,
            ..base.clone()
        })
    };
    let mut none = decaying(0.0, base.weight_decay_mode);
    let mut l2 = decaying(lam, WeightDecayMode::L2);
    let mut dec = decaying(lam, WeightDecayMode::Decoupled);
    let w0 = critic_params(&none);
    none.update(&batch).unwrap();
    l2.update(&batch).unwrap();
    dec.update(&batch).unwrap();
    let (m0, m2) = (none.critic_m(), l2.critic_m());
    for (i, w) in w0.iter().enumerate() {
        let (a, b) = (to_vec(&m0[i]), to_vec(&m2[i]));
        for k in 0..w.len() {
            // L2: the gradient gains 2λW on weights (even indices), nothing on biases.
            let want = if i % 2 == 0 {
                (1.0 - 0.9) * 2.0 * lam as f32 * w[k]
            } else {
                0.0
            };
            assert!(
                (b[k] - a[k] - want).abs() < 1e-6,
                "param {i}[{k}]: m diff {} want {want}",
                b[k] - a[k]
            );
        }
    }
    // Decoupled: same Adam moments as no decay, and weights shrunk by (1 − lr·λ) first.
    let (p0, pd) = (critic_params(&none), critic_params(&dec));
    let shrink = (base.critic_lr * lam) as f32;
    for i in (0..w0.len()).step_by(2) {
        for k in 0..w0[i].len() {
            let want = p0[i][k] - shrink * w0[i][k];
            assert!((pd[i][k] - want).abs() < 1e-6, "decoupled param {i}[{k}]");
        }
    }
}

#[test]
fn save_then_load_gives_identical_outputs_and_identical_next_updates() {
    let mut a = seeded(7);
    let (b1, b2) = (synthetic(32, 4), synthetic(32, 5));
    train(&mut a, &b1, 3);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("state.safetensors");
    a.save(&path).unwrap();
    let mut b = Ddpg::load(&path, Device::Cpu).unwrap();
    assert_eq!(b.step(), 3);
    assert_eq!(b.config(), a.config());
    let obs = Tensor::from_slice(
        &(0..200)
            .map(|i| (i as f32 / 100.0) - 1.0)
            .collect::<Vec<_>>(),
    )
    .view([10, 20]);
    assert!(a.act(&obs).unwrap().equal(&b.act(&obs).unwrap()));
    assert_eq!(max_abs_diff(&snapshot(&a), &snapshot(&b)), 0.0);
    for _ in 0..2 {
        let (ma, mb) = (a.update(&b2).unwrap(), b.update(&b2).unwrap());
        assert_eq!(ma, mb, "next updates differ");
    }
    assert_eq!(max_abs_diff(&snapshot(&a), &snapshot(&b)), 0.0);
    // A fresh model with another seed differs, so the comparison above can fail.
    let c = seeded(8);
    assert!(!a.act(&obs).unwrap().equal(&c.act(&obs).unwrap()));
    // A garbage file is a typed error.
    #[allow(clippy::disallowed_methods)] // a test fixture, written directly
    std::fs::write(&path, b"not safetensors").unwrap();
    assert!(matches!(
        Ddpg::load(&path, Device::Cpu),
        Err(ModelError::Weights(_))
    ));
    assert!(matches!(
        Ddpg::load(dir.path().join("missing"), Device::Cpu),
        Err(ModelError::Io(_))
    ));
}

#[test]
fn actor_bytes_round_trip_exactly() {
    let mut ddpg = build(DdpgConfig::default());
    ddpg.update(&synthetic(16, 6)).unwrap();
    let bytes = ddpg.actor_bytes().unwrap();
    let policy = Policy::from_bytes(&bytes, Device::Cpu).unwrap();
    assert_eq!(policy.to_bytes().unwrap(), bytes);
    assert_eq!(policy.step(), 1);
    let obs: Vec<f32> = (0..20 * 5)
        .map(|i| ((i * 37 % 100) as f32 / 50.0) - 1.0)
        .collect();
    let act = |ddpg: &Ddpg| to_vec(&ddpg.act(&Tensor::from_slice(&obs).view([5, 20])).unwrap());
    let want = act(&ddpg);
    assert_eq!(policy.act(&obs).unwrap(), want);
    // Into another learner: its actor then acts identically.
    let mut other = seeded(99);
    assert_ne!(act(&other), want);
    other.set_actor_bytes(&bytes).unwrap();
    assert_eq!(act(&other), want);
    // Corruption and shape mismatches are typed errors.
    assert!(matches!(
        Policy::from_bytes(&bytes[..bytes.len() - 4], Device::Cpu),
        Err(ModelError::Weights(_))
    ));
    let mut small = build(DdpgConfig {
        hidden: vec![8],
        ..Default::default()
    });
    assert!(matches!(
        small.set_actor_bytes(&bytes),
        Err(ModelError::Weights(_))
    ));
}

#[test]
fn each_action_is_normalised_on_its_own() {
    let ddpg = build(DdpgConfig::default());
    let policy = ddpg.policy(Device::Cpu).unwrap();
    let obs: Vec<f32> = (0..20 * 9)
        .map(|i| ((i * 53 % 97) as f32 / 48.0) - 1.0)
        .collect();
    let all = policy.act(&obs).unwrap();
    for (r, row) in all.chunks(2).enumerate() {
        let norm = (row[0] * row[0] + row[1] * row[1]).sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "row {r} has norm {norm}");
        // The same row alone gives the same action: no coupling across the batch.
        let alone = policy.act(&obs[r * 20..(r + 1) * 20]).unwrap();
        assert!((alone[0] - row[0]).abs() < 1e-6 && (alone[1] - row[1]).abs() < 1e-6);
    }
}

#[test]
fn bad_input_is_a_typed_error_and_changes_nothing() {
    let n = 4;
    let obs = vec![0.1f32; n * 20];
    let act = vec![0.6f32; n * 2];
    let rew = vec![-0.06f32; n];
    let term = vec![0f32; n];
    let cols = Columns {
        obs: &obs,
        action: &act,
        reward: &rew,
        next_obs: &obs,
        terminal: &term,
    };
    let from = |cols| Batch::from_columns(cols, 20, 2, Device::Cpu);
    let e = from(Columns {
        obs: &obs[1..],
        ..cols
    })
    .err()
    .unwrap();
    assert!(
        matches!(
            e,
            ModelError::Dimension {
                what: "obs",
                expected: 80,
                got: 79
            }
        ),
        "{e}"
    );
    let mut nan = act.clone();
    nan[3] = f32::NAN;
    let e = from(Columns {
        action: &nan,
        ..cols
    })
    .err()
    .unwrap();
    assert!(
        matches!(
            e,
            ModelError::NonFinite {
                what: "action",
                index: 3,
                ..
            }
        ),
        "{e}"
    );
    let mut inf = rew.clone();
    inf[0] = f32::INFINITY;
    assert!(matches!(
        from(Columns {
            reward: &inf,
            ..cols
        }),
        Err(ModelError::NonFinite { what: "reward", .. })
    ));
    let bad_term = [0.0f32, 0.5, 0.0, 0.0];
    assert!(matches!(
        from(Columns {
            terminal: &bad_term,
            ..cols
        }),
        Err(ModelError::BadTerminal { index: 1, .. })
    ));
    let empty = Columns {
        obs: &[],
        action: &[],
        reward: &[],
        next_obs: &[],
        terminal: &[],
    };
    assert!(matches!(from(empty), Err(ModelError::EmptyBatch)));
    // A valid batch of the wrong width is refused by the learner, and nothing changes.
    let mut ddpg = build(DdpgConfig::default());
    let before = snapshot(&ddpg);
    let wide = Batch::synthetic(8, 21, 2, 0, Device::Cpu).unwrap();
    assert!(matches!(
        ddpg.update(&wide),
        Err(ModelError::Dimension {
            what: "batch obs_dim",
            ..
        })
    ));
    assert_eq!(ddpg.step(), 0);
    assert_eq!(max_abs_diff(&before, &snapshot(&ddpg)), 0.0);
    // Observations for acting are checked too.
    let policy = ddpg.policy(Device::Cpu).unwrap();
    assert!(matches!(
        policy.act(&[0.0; 19]),
        Err(ModelError::Dimension { .. })
    ));
    let mut o = vec![0f32; 20];
    o[5] = f32::NAN;
    assert!(matches!(
        policy.act(&o),
        Err(ModelError::NonFinite { index: 5, .. })
    ));
    assert!(matches!(
        ddpg.act(&Tensor::from_slice(&o).view([1, 20])),
        Err(ModelError::NonFinite { .. })
    ));
    // Bad configs are refused.
    let zero_tau = DdpgConfig {
        tau: 0.0,
        ..Default::default()
    };
    let negative_cap = DdpgConfig {
        max_grad_norm: Some(-1.0),
        ..Default::default()
    };
    for bad in [zero_tau, negative_cap] {
        let err = Ddpg::new(bad, Device::Cpu).err();
        assert!(matches!(err, Some(ModelError::Config(_))), "{err:?}");
    }
}

#[test]
fn config_round_trips_through_toml_style_serde_and_rejects_unknown_keys() {
    let cfg = DdpgConfig::default();
    let json = serde_json::to_string(&cfg).unwrap();
    assert_eq!(serde_json::from_str::<DdpgConfig>(&json).unwrap(), cfg);
    let partial: DdpgConfig =
        serde_json::from_str(r#"{"tau": 0.01, "weight_decay_mode": "decoupled"}"#).unwrap();
    assert_eq!(partial.tau, 0.01);
    assert_eq!(partial.weight_decay_mode, WeightDecayMode::Decoupled);
    assert_eq!(partial.actor_lr, 3e-5);
    assert!(serde_json::from_str::<DdpgConfig>(r#"{"tua": 0.01}"#).is_err());
}

/// The critic loss and its hand-written gradient equal libtorch's Huber and MSE losses and their
/// autograd gradients, with residuals on both sides of δ.
#[test]
fn critic_loss_and_gradient_match_libtorch() {
    for loss in [crate::CriticLoss::Huber, crate::CriticLoss::Mse] {
        let ddpg = build(small(DdpgConfig {
            critic_loss: loss,
            huber_delta: 0.7,
            ..Default::default()
        }));
        let q = Tensor::from_slice(&[0.1f32, -2.0, 3.0, 0.5, -0.2])
            .view([5, 1])
            .set_requires_grad(true);
        let y = Tensor::from_slice(&[0.0f32, 0.0, 0.5, 0.4, 1.5]).view([5, 1]);
        let reference = match loss {
            crate::CriticLoss::Huber => q.huber_loss(&y, tch::Reduction::Mean, 0.7),
            crate::CriticLoss::Mse => q.mse_loss(&y, tch::Reduction::Mean),
        };
        let want = Tensor::run_backward(&[&reference], &[&q], false, false);
        let (value, grad) = ddpg.critic_loss(&q.detach(), &y);
        assert!(
            (value.double_value(&[]) - reference.double_value(&[])).abs() < 1e-6,
            "{loss:?} value"
        );
        let (g, w) = (to_vec(&grad), to_vec(&want[0]));
        for (a, b) in g.iter().zip(&w) {
            assert!((a - b).abs() < 1e-6, "{loss:?}: {g:?} vs autograd {w:?}");
        }
    }
}

/// `auto` is resolved when the learner is built (bf16 exactly on a CPU with AMX-BF16), the
/// resolved value is what the state records, and unknown names are errors.
#[test]
fn auto_precision_resolves_once_and_names_parse() {
    use crate::Precision;
    let want = if crate::cpu_has_amx_bf16() {
        Precision::Bf16
    } else {
        Precision::F32
    };
    assert_eq!(Precision::Auto.resolve(Device::Cpu), want);
    assert_eq!(Precision::F32.resolve(Device::Cpu), Precision::F32);
    assert_eq!(Precision::Bf16.resolve(Device::Cpu), Precision::Bf16);
    assert_eq!(DdpgConfig::default().precision, Precision::Auto);
    let ddpg = build(small(DdpgConfig::default()));
    assert_eq!(ddpg.config().precision, want);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("state.safetensors");
    ddpg.save(&path).unwrap();
    assert_eq!(
        Ddpg::load(&path, Device::Cpu).unwrap().config().precision,
        want
    );
    for (s, p) in [
        ("auto", Precision::Auto),
        ("F32", Precision::F32),
        ("bf16", Precision::Bf16),
    ] {
        assert_eq!(s.parse::<Precision>().unwrap(), p);
    }
    let err = "fp16".parse::<Precision>().unwrap_err();
    assert!(err.contains("auto, f32 or bf16"), "{err}");
}

#[test]
fn the_policy_copy_is_the_broadcast_weights_and_does_not_follow_later_updates() {
    let cfg = DdpgConfig {
        hidden: vec![32, 32],
        ..DdpgConfig::default()
    };
    let mut ddpg = build(cfg);
    let batch = synthetic(32, 3);
    ddpg.update(&batch).unwrap();
    let copy = ddpg.policy(Device::Cpu).unwrap();
    let decoded = Policy::from_bytes(&ddpg.actor_bytes().unwrap(), Device::Cpu).unwrap();
    // The same bytes, so the same actions and the same metadata.
    assert_eq!(copy.to_bytes().unwrap(), ddpg.actor_bytes().unwrap());
    let obs: Vec<f32> = (0..20 * 7)
        .map(|i| ((i * 31 % 61) as f32 / 30.0) - 1.0)
        .collect();
    let before = copy.act(&obs).unwrap();
    assert_eq!(before, decoded.act(&obs).unwrap());
    // A copy, not a view: further updates leave it as it was.
    train(&mut ddpg, &batch, 5);
    assert_eq!(copy.act(&obs).unwrap(), before);
    assert_ne!(ddpg.policy(Device::Cpu).unwrap().act(&obs).unwrap(), before);
}

#[test]
fn keras_init_draws_glorot_weights_and_zero_biases_everywhere() {
    let cfg = DdpgConfig {
        init: crate::Init::Keras,
        ..DdpgConfig::default()
    };
    let keras = build(cfg);
    for (online, target) in keras.nets() {
        assert_eq!(to_vec(online.params()[0]), to_vec(target.params()[0]));
        for (w, b) in &online.layers {
            let (fan_in, fan_out) = (w.size()[0] as f64, w.size()[1] as f64);
            let bound = (6.0 / (fan_in + fan_out)).sqrt();
            let w = to_vec(w);
            let max = w.iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
            let var = w.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / w.len() as f64;
            assert!(
                max <= bound && max > 0.9 * bound,
                "max {max}, bound {bound}"
            );
            // U(±b) has variance b²/3.
            assert!(
                (var / (bound * bound / 3.0) - 1.0).abs() < 0.2,
                "variance {var}"
            );
            assert!(
                to_vec(b).iter().all(|v| *v == 0.0),
                "Keras biases start at zero"
            );
        }
    }
    // Ours: the output layer is U(±out_init), hidden biases are not zero.
    let ours = seeded(0);
    let (actor, _) = &ours.nets()[0];
    let out = to_vec(&actor.layers.last().unwrap().0);
    assert!(out.iter().all(|v| v.abs() <= 3e-3));
    assert!(to_vec(&actor.layers[0].1).iter().any(|v| *v != 0.0));
    let json = serde_json::to_string(&DdpgConfig::default()).unwrap();
    assert!(json.contains(r#""init":"uniform""#), "{json}");
}

#[test]
fn the_learning_rate_schedule_changes_the_rates_from_its_step_on() {
    use crate::LrChange;
    let change = |at, actor_lr, critic_lr| LrChange {
        at,
        actor_lr,
        critic_lr,
    };
    let cfg = |actor_lr, schedule| DdpgConfig {
        hidden: vec![32, 32],
        actor_lr,
        critic_lr: 1e-3,
        lr_schedule: schedule,
        ..DdpgConfig::default()
    };
    // The authors' `none`: the actor to 1e-5 at 310k, the critic unchanged.
    let authors = DdpgConfig {
        actor_lr: 3e-4,
        critic_lr: 5e-5,
        lr_schedule: vec![change(310_000, Some(1e-5), None)],
        ..DdpgConfig::default()
    };
    assert_eq!(authors.learning_rates(0), (3e-4, 5e-5));
    assert_eq!(authors.learning_rates(309_999), (3e-4, 5e-5));
    assert_eq!(authors.learning_rates(310_000), (1e-5, 5e-5));
    let two = DdpgConfig {
        lr_schedule: vec![change(10, None, Some(1.0)), change(20, Some(2.0), None)],
        ..DdpgConfig::default()
    };
    assert_eq!(two.learning_rates(25), (2.0, 1.0));
    // Updates follow: a schedule from step 0 is the constant rate; one from step 3 is the old
    // rate for three updates and the new one after.
    let batch = synthetic(64, 1);
    let run = |c: DdpgConfig, n| {
        let mut d = build(c);
        train(&mut d, &batch, n);
        snapshot(&d)
    };
    let from_zero = run(cfg(3e-3, vec![change(0, Some(1e-2), None)]), 5);
    assert_eq!(max_abs_diff(&from_zero, &run(cfg(1e-2, vec![]), 5)), 0.0);
    let at3 = cfg(3e-3, vec![change(3, Some(1e-2), None)]);
    assert_eq!(
        max_abs_diff(&run(at3.clone(), 3), &run(cfg(3e-3, vec![]), 3)),
        0.0
    );
    assert!(max_abs_diff(&run(at3, 5), &run(cfg(3e-3, vec![]), 5)) > 0.0);
    // Bad schedules are refused, naming the entry.
    for (bad, msg) in [
        (vec![change(5, None, None)], "changes neither"),
        (
            vec![change(5, Some(-1.0), None)],
            "lr_schedule[0].actor_lr must be positive",
        ),
        (
            vec![change(5, Some(1.0), None), change(5, Some(2.0), None)],
            "sorted",
        ),
    ] {
        let e = Ddpg::new(cfg(1e-3, bad), Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(msg), "{e}");
    }
}

#[test]
fn max_grad_norm_off_is_written_and_read_as_off() {
    let off = DdpgConfig {
        max_grad_norm: None,
        ..DdpgConfig::default()
    };
    let json = serde_json::to_string(&off).unwrap();
    assert!(json.contains(r#""max_grad_norm":"off""#), "{json}");
    assert_eq!(serde_json::from_str::<DdpgConfig>(&json).unwrap(), off);
    let on: DdpgConfig = serde_json::from_str(r#"{"max_grad_norm": 2}"#).unwrap();
    assert_eq!(on.max_grad_norm, Some(2.0));
    let e = serde_json::from_str::<DdpgConfig>(r#"{"max_grad_norm": "none"}"#).unwrap_err();
    assert!(e.to_string().contains("\"off\""), "{e}");
}

/// The default path, pinned: a fresh default learner (400-300, seed 0) after three updates on a
/// fixed synthetic batch. A change to the defaults' initialisation, loss, optimiser or schedule
/// moves these sums; the authors' settings (`init`, `lr_schedule`, `max_grad_norm = "off"`, …)
/// must not, unless set. Pinned when those settings were added (issue 31).
#[test]
fn the_default_update_is_pinned() {
    let mut d = build(DdpgConfig {
        precision: crate::Precision::F32,
        ..DdpgConfig::default()
    });
    let batch = synthetic(256, 7);
    let mut losses = Vec::new();
    for _ in 0..3 {
        let m = d.update(&batch).unwrap();
        losses.push(m.critic_loss);
    }
    let sums: Vec<f64> = snapshot(&d)
        .iter()
        .map(|net| net.iter().flatten().map(|v| *v as f64).sum())
        .collect();
    println!("pinned: sums {sums:?} losses {losses:?}");
    let want_sums = [
        -4.361829572208308,
        -4.316900274542775,
        3.0760475032810746,
        3.3525335663916493,
    ];
    for (g, w) in sums.iter().zip(want_sums) {
        assert!((g - w).abs() < 1e-3, "sums {sums:?}, pinned {want_sums:?}");
    }
    assert!(
        (losses[0] - 0.7398794889450073).abs() < 1e-5,
        "losses {losses:?}"
    );
}
