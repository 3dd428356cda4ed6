//! The authors' published networks in our formats (`hwr import authors`).
//!
//! The report's authors trained with TensorFlow; their actors and their CAE's encoder are
//! exported unchanged as safetensors (`../shared/authors/`, a copy in `assets/authors/`), with
//! Keras' layouts and names:
//! - an actor: `actor.l{1,2,3}.{kernel,bias}`, kernels `[in, out]` applied as `x · kernel + bias`,
//!   then `tanh` and `a / (‖a‖ + 1e-7)`; metadata `actor_iter` (its update count), `source`
//!   (the checkpoint) and the optimiser's learning rates;
//! - the encoder: `encoder.conv{1,2,3}.{kernel,bias}` (kernels `[3, 3, in, out]`, height-width-in-out,
//!   'same' padding, ReLU, 2×2 max-pool) and `encoder.dense.{kernel,bias}` (`[256, 16]` over the
//!   last feature map flattened in height-width-channel order, tanh).
//!
//! [`import_actor`] gives our actor bytes ([`Policy::from_bytes`]): our MLP stores kernels as
//! `[in, out]` too, so only the names change. [`import_encoder`] gives an encoder-only [`Cae`]:
//! conv kernels permuted to out-in-height-width, and the dense layer's rows reordered from
//! height-width-channel to our channel-height-width flattening (and transposed to `[out, in]`).
//! Its file says `parts = "encoder"`, and decoding with it is an error. [`import_folder`] does a
//! whole folder as the authors shipped it.

use crate::cae::{Cae, LATENT};
use crate::error::{ModelError, Result};
use crate::policy::Policy;
use crate::st;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tch::{Device, Tensor};

/// The actor's layers in the authors' files.
const ACTOR_LAYERS: usize = 3;
/// Their actor's `a / (‖a‖ + 1e-7)` guard; ours is `a / max(‖a‖, ε)`. They differ by 1e-7/‖a‖
/// relative: up to 6e-5 on their networks, whose tanh outputs are as short as 0.002 (trained with
/// the batch-wide normalisation), and nothing a rollout can see.
const AUTHORS_ACTION_EPS: f64 = 1e-7;
/// The encoder's conv layers `(in, out)` channels, as the authors' (and our) CAE has them.
const ENCODER_CONVS: [(i64, i64); 3] = [(1, 4), (4, 8), (8, 16)];
/// The last feature map: 4 × 4 × 16.
const FEATURE_SIDE: i64 = 4;
/// The authors' file names: `<run>.actor.safetensors` and this.
pub const ENCODER_FILE: &str = "cae-encoder.safetensors";
const ACTOR_SUFFIX: &str = ".actor.safetensors";
/// Our file names for imported actors: `<run>.policy.safetensors`.
pub const POLICY_SUFFIX: &str = ".policy.safetensors";

fn weights_err(msg: String) -> ModelError {
    ModelError::Weights(msg)
}

/// Our actor bytes (the format [`Policy::from_bytes`] reads) from an authors' actor file. The
/// observation must be ours: position, goal and the 16-number latent (20 inputs). Missing,
/// extra, mis-shaped or non-finite tensors are errors naming the tensor.
pub fn import_actor(bytes: &[u8]) -> Result<Vec<u8>> {
    let mut d = st::decode(bytes, Device::Cpu)?;
    let mut tensors: Vec<(String, Tensor)> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    for l in 1..=ACTOR_LAYERS {
        let kname = format!("actor.l{l}.kernel");
        let kernel = d
            .tensors
            .remove(&kname)
            .ok_or_else(|| weights_err(format!("missing tensor {kname:?}")))?;
        let shape = kernel.size();
        let [fan_in, fan_out] = shape[..] else {
            return Err(weights_err(format!(
                "tensor {kname:?} has shape {shape:?}, expected [in, out]"
            )));
        };
        match sizes.last() {
            None => sizes.push(fan_in as usize),
            Some(&prev) if prev as i64 == fan_in => {}
            Some(&prev) => {
                return Err(weights_err(format!(
                    "tensor {kname:?} has shape {shape:?}, expected [{prev}, _] (the previous layer's output)"
                )));
            }
        }
        sizes.push(fan_out as usize);
        let bias = d.take(&format!("actor.l{l}.bias"), &[fan_out])?;
        tensors.push((format!("actor.l{}.weight", l - 1), kernel));
        tensors.push((format!("actor.l{}.bias", l - 1), bias));
    }
    if let Some(extra) = d.tensors.keys().next() {
        return Err(weights_err(format!("unexpected tensor {extra:?}")));
    }
    let (obs_dim, act_dim) = (sizes[0], sizes[sizes.len() - 1]);
    if obs_dim != 4 + LATENT || act_dim != 2 {
        return Err(weights_err(format!(
            "the actor maps {obs_dim} inputs to {act_dim} outputs; ours maps {} (position, goal, \
             latent) to 2",
            4 + LATENT
        )));
    }
    let step = match d.metadata.get("actor_iter") {
        None => 0,
        Some(v) => v
            .parse()
            .map_err(|_| weights_err(format!("metadata actor_iter={v:?} does not parse")))?,
    };
    let hidden = &sizes[1..sizes.len() - 1];
    let mut meta = Policy::meta(obs_dim, act_dim, hidden, AUTHORS_ACTION_EPS, step);
    for (k, v) in &d.metadata {
        meta.insert(format!("authors.{k}"), v.clone());
    }
    let refs: Vec<(String, &Tensor)> = tensors.iter().map(|(n, t)| (n.clone(), t)).collect();
    let out = st::encode(&refs, &meta)?;
    // The result must load as any actor file does (finite weights, consistent shapes).
    Policy::from_bytes(&out, Device::Cpu)?;
    Ok(out)
}

/// An encoder-only [`Cae`] from the authors' encoder file. Missing, extra or mis-shaped tensors
/// are errors naming the tensor.
pub fn import_encoder(bytes: &[u8], device: Device) -> Result<Cae> {
    let mut d = st::decode(bytes, Device::Cpu)?;
    let source = d
        .metadata
        .get("source")
        .map(|s| format!("the authors' {s}"))
        .unwrap_or_else(|| "the authors' encoder".to_string());
    let mut ours: BTreeMap<String, Tensor> = BTreeMap::new();
    for (i, &(c_in, c_out)) in ENCODER_CONVS.iter().enumerate() {
        let k = d.take(
            &format!("encoder.conv{}.kernel", i + 1),
            &[3, 3, c_in, c_out],
        )?;
        let b = d.take(&format!("encoder.conv{}.bias", i + 1), &[c_out])?;
        // [kh, kw, in, out] → [out, in, kh, kw]; both frameworks cross-correlate.
        ours.insert(format!("enc_conv{i}.weight"), k.permute([3, 2, 0, 1]));
        ours.insert(format!("enc_conv{i}.bias"), b);
    }
    let c = ENCODER_CONVS[2].1;
    let flat = FEATURE_SIDE * FEATURE_SIDE * c;
    let k = d.take("encoder.dense.kernel", &[flat, LATENT as i64])?;
    let b = d.take("encoder.dense.bias", &[LATENT as i64])?;
    // Rows (h, w, c) → columns (c, h, w) of our [out, in] weight.
    let w = k
        .reshape([FEATURE_SIDE, FEATURE_SIDE, c, LATENT as i64])
        .permute([3, 2, 0, 1])
        .reshape([LATENT as i64, flat]);
    ours.insert("enc_linear.weight".into(), w);
    ours.insert("enc_linear.bias".into(), b);
    if let Some(extra) = d.tensors.keys().next() {
        return Err(weights_err(format!("unexpected tensor {extra:?}")));
    }
    for (name, t) in &ours {
        if !bool::try_from(t.isfinite().all())? {
            return Err(weights_err(format!(
                "tensor {name:?} holds NaN or infinity"
            )));
        }
    }
    let cae = Cae::encoder_only(&source, device);
    tch::no_grad(|| -> Result<()> {
        for (name, mut var) in cae.encoder_variables() {
            let t = ours
                .remove(&name)
                .expect("the importer fills every encoder tensor");
            var.f_copy_(&t.to_device(device))?;
        }
        Ok(())
    })?;
    Ok(cae)
}

/// What [`import_folder`] wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Imported {
    /// The run's name (`medium-ct`, …) or `cae-encoder`.
    pub name: String,
    pub from: PathBuf,
    pub to: PathBuf,
    /// What it is: `policy` or `encoder`.
    pub kind: &'static str,
    /// The authors' checkpoint it came from (their `source` metadata), where given.
    pub source: Option<String>,
    /// The actor's update count (their `actor_iter`), for policies.
    pub step: Option<u64>,
}

/// Imports every `<run>.actor.safetensors` and the `cae-encoder.safetensors` of `from` into
/// `out` (`<run>.policy.safetensors`, `cae-encoder.safetensors`; `LICENCE.txt` is copied along,
/// as the authors' MIT licence asks). Everything is read and converted before anything is
/// written, so a bad file changes nothing; a folder with neither kind of file is an error.
pub fn import_folder(from: &Path, out: &Path) -> Result<Vec<Imported>> {
    let read = |p: &Path| std::fs::read(p).map_err(durable::io("reading", p));
    let entries = std::fs::read_dir(from).map_err(durable::io("reading the folder", from))?;
    let mut names: Vec<String> = Vec::new();
    for e in entries {
        let e = e.map_err(durable::io("reading the folder", from))?;
        names.push(e.file_name().to_string_lossy().into_owned());
    }
    names.sort();
    let mut staged: Vec<(Imported, Vec<u8>)> = Vec::new();
    let in_file = |what: String, path: &Path, e: ModelError| {
        weights_err(format!("{what} {}: {e}", path.display()))
    };
    for name in &names {
        let path = from.join(name);
        if let Some(run) = name.strip_suffix(ACTOR_SUFFIX) {
            let bytes =
                import_actor(&read(&path)?).map_err(|e| in_file("the actor".into(), &path, e))?;
            let d = st::decode(&bytes, Device::Cpu)?;
            let step = d.meta("step")?.parse().ok();
            let source = d.metadata.get("authors.source").cloned();
            staged.push((
                Imported {
                    name: run.to_string(),
                    from: path,
                    to: out.join(format!("{run}{POLICY_SUFFIX}")),
                    kind: "policy",
                    source,
                    step,
                },
                bytes,
            ));
        } else if name == ENCODER_FILE {
            let cae = import_encoder(&read(&path)?, Device::Cpu)
                .map_err(|e| in_file("the encoder".into(), &path, e))?;
            staged.push((
                Imported {
                    name: "cae-encoder".into(),
                    from: path,
                    to: out.join(ENCODER_FILE),
                    kind: "encoder",
                    source: cae.source().map(str::to_string),
                    step: None,
                },
                cae.to_bytes()?,
            ));
        }
    }
    if staged.is_empty() {
        return Err(weights_err(format!(
            "{} holds no *{ACTOR_SUFFIX} and no {ENCODER_FILE}: not a folder of the authors' networks",
            from.display()
        )));
    }
    let licence = from.join("LICENCE.txt");
    let licence = licence.exists().then(|| read(&licence)).transpose()?;
    std::fs::create_dir_all(out).map_err(durable::io("creating", out))?;
    for (imported, bytes) in &staged {
        durable::write_atomic(&imported.to, bytes).map_err(durable::io("writing", &imported.to))?;
    }
    if let Some(text) = licence {
        let to = out.join("LICENCE.txt");
        durable::write_atomic(&to, &text).map_err(durable::io("writing", &to))?;
    }
    Ok(staged.into_iter().map(|(i, _)| i).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small actor file in the authors' layout: `sizes` per layer, weights from `seed`.
    fn authors_actor(sizes: &[i64]) -> Vec<u8> {
        tch::manual_seed(3);
        let mut t: Vec<(String, Tensor)> = Vec::new();
        for (l, w) in sizes.windows(2).enumerate() {
            t.push((
                format!("actor.l{}.kernel", l + 1),
                Tensor::randn([w[0], w[1]], tch::kind::FLOAT_CPU),
            ));
            t.push((
                format!("actor.l{}.bias", l + 1),
                Tensor::randn([w[1]], tch::kind::FLOAT_CPU),
            ));
        }
        let refs: Vec<(String, &Tensor)> = t.iter().map(|(n, t)| (n.clone(), t)).collect();
        let meta = BTreeMap::from([("actor_iter".to_string(), "1234".to_string())]);
        st::encode(&refs, &meta).unwrap()
    }

    #[test]
    fn an_actor_imports_with_its_step_and_computes_as_keras_does() {
        let bytes = authors_actor(&[20, 8, 6, 2]);
        let p = Policy::from_bytes(&import_actor(&bytes).unwrap(), Device::Cpu).unwrap();
        assert_eq!((p.step(), p.hidden()), (1234, &[8usize, 6][..]));
        // By hand: x · K + b, ReLU, …, tanh, a / ‖a‖.
        let d = st::decode(&bytes, Device::Cpu).unwrap();
        let x = Tensor::randn([5, 20], tch::kind::FLOAT_CPU);
        let mut h = x.shallow_clone();
        for l in 1..=3 {
            h = h.matmul(&d.tensors[&format!("actor.l{l}.kernel")])
                + &d.tensors[&format!("actor.l{l}.bias")];
            h = if l < 3 { h.relu() } else { h.tanh() };
        }
        let want = &h / (h.norm_scalaropt_dim(2, [1], true) + 1e-7);
        let got = p.act_tensor(&x).unwrap();
        assert!(f64::try_from((got - want).abs().max()).unwrap() < 1e-6);
    }

    #[test]
    fn bad_actor_files_are_errors_naming_the_tensor() {
        let err = |b: &[u8]| import_actor(b).err().unwrap().to_string();
        // Wrong observation size, broken chain, missing and extra tensors.
        assert!(err(&authors_actor(&[19, 8, 6, 2])).contains("19 inputs"));
        let mut d = st::decode(&authors_actor(&[20, 8, 6, 2]), Device::Cpu).unwrap();
        let encode = |d: &st::Decoded| {
            let refs: Vec<(String, &Tensor)> =
                d.tensors.iter().map(|(n, t)| (n.clone(), t)).collect();
            st::encode(&refs, &d.metadata).unwrap()
        };
        let l2 = d.tensors.remove("actor.l2.kernel").unwrap();
        assert!(err(&encode(&d)).contains("missing tensor \"actor.l2.kernel\""));
        d.tensors.insert(
            "actor.l2.kernel".into(),
            Tensor::zeros([7, 6], tch::kind::FLOAT_CPU),
        );
        assert!(err(&encode(&d)).contains("\"actor.l2.kernel\" has shape [7, 6]"));
        d.tensors.insert("actor.l2.kernel".into(), l2);
        d.tensors.insert(
            "actor.l2.bias".into(),
            Tensor::zeros([5], tch::kind::FLOAT_CPU),
        );
        assert!(err(&encode(&d)).contains("\"actor.l2.bias\" has shape [5]"));
        d.tensors.insert(
            "actor.l2.bias".into(),
            Tensor::zeros([6], tch::kind::FLOAT_CPU),
        );
        d.tensors.insert(
            "critic.l1.kernel".into(),
            Tensor::zeros([1], tch::kind::FLOAT_CPU),
        );
        assert!(err(&encode(&d)).contains("unexpected tensor \"critic.l1.kernel\""));
        d.tensors.remove("critic.l1.kernel");
        d.tensors
            .insert("actor.l1.bias".into(), Tensor::from_slice(&[f32::NAN; 8]));
        assert!(err(&encode(&d)).contains("NaN"));
        assert!(import_actor(b"not safetensors").is_err());
    }

    #[test]
    fn an_encoder_file_with_a_wrong_or_missing_tensor_is_an_error() {
        let mut t: BTreeMap<String, Tensor> = BTreeMap::new();
        for (i, &(a, b)) in ENCODER_CONVS.iter().enumerate() {
            t.insert(
                format!("encoder.conv{}.kernel", i + 1),
                Tensor::zeros([3, 3, a, b], tch::kind::FLOAT_CPU),
            );
            t.insert(
                format!("encoder.conv{}.bias", i + 1),
                Tensor::zeros([b], tch::kind::FLOAT_CPU),
            );
        }
        t.insert(
            "encoder.dense.kernel".into(),
            Tensor::zeros([256, 16], tch::kind::FLOAT_CPU),
        );
        t.insert(
            "encoder.dense.bias".into(),
            Tensor::zeros([16], tch::kind::FLOAT_CPU),
        );
        let encode = |t: &BTreeMap<String, Tensor>| {
            let refs: Vec<(String, &Tensor)> = t.iter().map(|(n, t)| (n.clone(), t)).collect();
            st::encode(&refs, &BTreeMap::new()).unwrap()
        };
        let cae = import_encoder(&encode(&t), Device::Cpu).unwrap();
        assert!(!cae.has_decoder());
        t.insert(
            "encoder.dense.kernel".into(),
            Tensor::zeros([16, 256], tch::kind::FLOAT_CPU),
        );
        let e = import_encoder(&encode(&t), Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("\"encoder.dense.kernel\" has shape [16, 256]"),
            "{e}"
        );
        t.remove("encoder.dense.kernel");
        let e = import_encoder(&encode(&t), Device::Cpu)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("missing tensor \"encoder.dense.kernel\""), "{e}");
    }
}
