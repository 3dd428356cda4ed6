//! The two systems `hwr bench system` measures, each started for real and stopped after the
//! window: the local cluster ([`cluster_window`], its processes under this one's supervisor) and
//! `hwr train`'s in-process system ([`in_process_window`]).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, OnceLock};

use anyhow::{Context, bail};
use tokio::sync::watch;

use super::{
    Sample, Window, WindowSpec, measure, process_cpu_s, role_group, thread_group, threads_cpu_s,
};
use system::ExperimentConfig;
use system::cluster::{Observer, Seen, UpOptions};

/// The local cluster of `cfg` (its run folder in `cfg.runs_dir`), supervised by this process and
/// watched through the cluster's own polls; CPU per role process.
pub fn cluster_window(cfg: &ExperimentConfig, spec: &WindowSpec) -> anyhow::Result<Window> {
    // The cluster reads the config file itself; give it the bench's effective config.
    std::fs::create_dir_all(&cfg.runs_dir)
        .with_context(|| format!("creating {}", cfg.runs_dir.display()))?;
    let cfg_path = cfg.runs_dir.join(format!("{}.toml", cfg.name));
    system::files::write_bytes(&cfg_path, cfg.to_toml().as_bytes())?;
    let up = UpOptions {
        progress_bar: false,
        ..UpOptions::new(cfg_path)
    };
    let (stop_tx, stop) = watch::channel(false);
    let seen = Arc::new(Mutex::new(Seen::default()));
    let observer = Observer {
        stop,
        seen: seen.clone(),
    };
    let runner = std::thread::spawn(move || system::cluster::up(up, Some(observer)));
    let table = cfg.learner.table.clone();
    let me = std::process::id();
    let result = measure(spec, || {
        if runner.is_finished() {
            return Err("the cluster ended before the measurement did (see its logs)".into());
        }
        let s = seen.lock().unwrap_or_else(|e| e.into_inner());
        let (Some(status), false) = (&s.status, s.tables.is_empty()) else {
            return Ok(None);
        };
        let mut cpu_s: BTreeMap<String, f64> = BTreeMap::new();
        for (role, pid) in &s.pids {
            if let Some(t) = process_cpu_s(*pid) {
                *cpu_s.entry(role_group(role)).or_insert(0.0) += t;
            }
        }
        if let Some(t) = process_cpu_s(me) {
            cpu_s.insert("supervisor+bench".into(), t);
        }
        Ok(Some(Sample::from_tables(
            status.learner_step,
            &s.tables,
            &table,
            cpu_s,
        )))
    });
    let _ = stop_tx.send(true);
    match runner.join() {
        Ok(Ok(_)) => {}
        Ok(Err(e)) if result.is_err() => return Err(e.context("the cluster failed")),
        Ok(Err(e)) => {
            tracing::warn!(error = %e, "the cluster ended with an error after the measurement")
        }
        Err(_) => bail!("the cluster thread panicked"),
    }
    Ok(result?)
}

/// `hwr train`'s system in this process; CPU per thread group.
pub fn in_process_window(cfg: &ExperimentConfig, spec: &WindowSpec) -> anyhow::Result<Window> {
    let encoder = cfg.load_encoder()?;
    let (stop_tx, stop) = watch::channel(false);
    let handles = Arc::new(OnceLock::new());
    let opts = system::system::TrainOptions {
        stop: Some(stop),
        handles: Some(handles.clone()),
        ..Default::default()
    };
    let rt = system::runtime()?;
    let run_cfg = cfg.clone();
    let runner = rt.spawn(async move { system::system::train(&run_cfg, encoder, opts).await });
    let table = cfg.learner.table.clone();
    let me = std::process::id();
    let result = measure(spec, || {
        if runner.is_finished() {
            return Err("the in-process system ended before the measurement did".into());
        }
        let Some(h) = handles.get() else {
            return Ok(None);
        };
        let mut cpu_s: BTreeMap<String, f64> = BTreeMap::new();
        for (name, t) in threads_cpu_s(me) {
            *cpu_s.entry(thread_group(&name).into()).or_insert(0.0) += t;
        }
        let tables = h.replay.info();
        Ok(Some(Sample::from_tables(
            h.learner.progress().learner_step,
            &tables,
            &table,
            cpu_s,
        )))
    });
    let _ = stop_tx.send(true);
    match rt.block_on(runner) {
        Ok(Ok(_)) | Ok(Err(system::system::SystemError::Stopped)) => {}
        Ok(Err(e)) if result.is_err() => {
            return Err(anyhow::Error::new(e).context("the system failed"));
        }
        Ok(Err(e)) => {
            tracing::warn!(error = %e, "the system ended with an error after the measurement")
        }
        Err(e) => bail!("the system task failed: {e}"),
    }
    Ok(result?)
}
