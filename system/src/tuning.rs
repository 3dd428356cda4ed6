//! What each role of a run uses: libtorch threads, OpenMP environment, precision. One place,
//! read by `hwr cluster up` (each role's environment), `hwr doctor` (prints it) and
//! `hwr bench system` (its learner bench runs with the learner's settings). The figures behind
//! every choice are in ARCHITECTURE.md, "Defaults and their evidence".
//!
//! - **learner**: `learner.threads` (`auto` = 1 on the CPU, see [`learner::Threads`]); the
//!   process gets `OMP_NUM_THREADS` = that count, so libgomp starts no larger team than is used.
//! - **actors, evaluator**: one thread each (N processes must not oversubscribe two cores; their
//!   forwards are small), `OMP_NUM_THREADS=1`.
//! - **replay-server**: no libtorch work; its tokio runtime has one worker per CPU.
//!
//! A user's own `OMP_NUM_THREADS` (or other OpenMP variable) in the environment is left alone:
//! the children inherit it and nothing here overrides it.

use serde::Serialize;

use crate::config::ExperimentConfig;

/// The name of the in-process learner's update thread (`hwr bench system` counts its CPU by
/// thread name; the actors' is `actor::runtime::CORE_THREAD_NAME`).
pub const LEARNER_UPDATE_THREAD: &str = learner::train::UPDATE_THREAD_NAME;

/// One role's settings.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RolePlan {
    pub role: &'static str,
    /// libtorch intra-op threads (`None`: libtorch's default, or no libtorch work).
    pub threads: Option<i32>,
    /// What the role's process gets in its environment (beyond what it inherits).
    pub env: Vec<(String, String)>,
    /// The matrix-product precision of its work: the learner's resolved `ddpg.precision`;
    /// actors and the evaluator always run inference in f32.
    pub precision: Option<&'static str>,
    pub why: &'static str,
}

/// The OpenMP variables a user may have set; if any is set, the user's choice stands.
const OMP_VARS: [&str; 1] = ["OMP_NUM_THREADS"];

fn user_set_omp() -> bool {
    OMP_VARS.iter().any(|v| std::env::var_os(v).is_some())
}

/// The environment that gives a process `threads` OpenMP threads, unless the user chose.
fn omp_env(threads: Option<i32>) -> Vec<(String, String)> {
    match threads {
        Some(n) if !user_set_omp() => vec![("OMP_NUM_THREADS".into(), n.to_string())],
        _ => Vec::new(),
    }
}

/// The learner's device (an unparsable name counts as the CPU here; the learner itself refuses
/// it with a clear error).
fn learner_device(cfg: &ExperimentConfig) -> tch::Device {
    model::parse_device(&cfg.learner.device).unwrap_or(tch::Device::Cpu)
}

/// The learner role's settings.
pub fn learner(cfg: &ExperimentConfig) -> RolePlan {
    let device = learner_device(cfg);
    let threads = cfg.learner.threads.resolve(device);
    RolePlan {
        role: "learner",
        threads,
        env: omp_env(threads),
        precision: Some(cfg.ddpg.precision.resolve(device).name()),
        why: "learner.threads (auto = 1 on the CPU: fastest in the whole system, see ARCHITECTURE.md)",
    }
}

/// Settings of an actor process (`role` = "actor") or of the evaluator.
pub fn inference(role: &'static str) -> RolePlan {
    RolePlan {
        role,
        threads: Some(1),
        env: omp_env(Some(1)),
        precision: Some("f32"),
        why: "one thread per process: N processes share the cores, their forwards are small",
    }
}

/// Every role of `cfg`, in start order.
pub fn plans(cfg: &ExperimentConfig) -> Vec<RolePlan> {
    vec![
        RolePlan {
            role: "replay-server",
            threads: None,
            env: Vec::new(),
            precision: None,
            why: "no libtorch work; tokio has one worker per CPU",
        },
        learner(cfg),
        inference("actor"),
        inference("evaluator"),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_gives_the_learner_one_thread_and_a_fixed_count_stands() {
        let mut cfg = ExperimentConfig::default();
        let l = learner(&cfg);
        assert_eq!(l.threads, Some(1));
        if !user_set_omp() {
            assert_eq!(
                l.env,
                vec![("OMP_NUM_THREADS".to_string(), "1".to_string())]
            );
        }
        cfg.learner.threads = learner::Threads::Fixed(2);
        assert_eq!(learner(&cfg).threads, Some(2));
        let roles: Vec<&str> = plans(&cfg).iter().map(|p| p.role).collect();
        assert_eq!(roles, ["replay-server", "learner", "actor", "evaluator"]);
    }
}
