//! Campaigns: a TOML file (`campaigns/*.toml`) listing runs, run one after another as local
//! clusters by `hwr campaign run`, with their committed results and the generated report.
//!
//! # Layout
//! - this module: [`CampaignFile`] (the file's schema), [`Campaign::load`] (runs expanded over
//!   their seeds, each with its effective [`ExperimentConfig`]), [`runs_root`] (where run folders
//!   live: `$HWR_RUNS`, else `~/.cache/hwr/runs`), the per-run locks that let several
//!   `hwr campaign run` processes share one campaign's runs.
//! - [`runner`]: `hwr campaign run`'s loop over the runs, each a local cluster.
//! - [`status`]: what state each run is in (done, running, stopped, not started) with ETAs.
//! - [`results`]: what `results/<campaign>/<run>/` holds and how it is exported from a run
//!   folder (summary, curve, config, final policy weights; never checkpoints or logs).
//! - [`report`]: `docs/results.md` from `results/`, with the report's published figures beside,
//!   one module per section (tables, figures, the discussion, the CAE, imitation, the authors'
//!   networks).
//! - [`stats`]: mean and Student-t 95% interval over seeds.
//! - [`reevaluate`]: `hwr campaign reevaluate`: every shipped policy of a campaign's results
//!   evaluated again after the world changed, its summary's rows replaced (the old ones kept).
//!
//! A campaign file:
//! ```toml
//! description = "why these runs"
//! # applied to every run's config before the run's own `set` (deep merge of TOML tables)
//! [set.learner]
//! checkpoint_every = 20000
//! [set.replay]
//! checkpoint_every = "5m"
//!
//! [[runs]]
//! name = "medium-ct"
//! config = "configs/medium-ct-short.toml"   # relative to the working directory
//! seeds = [0, 1, 2]                          # three runs: medium-ct-seed0, -seed1, -seed2
//! total_updates = 200000
//! set = { actor = { strategy = "ct" } }
//! ```
//! A run's config gets, in this order: the base file, the campaign's `set`, the run's `set`,
//! `total_updates`, the seed (`seed` for the actors and `ddpg.seed` for the networks; the
//! workspace buffers and the test episodes keep theirs, so seeds are evaluated alike), its name,
//! `runs_dir = <runs root>/<campaign>`, and `replay.checkpoint_dir = <run folder>/replay` unless
//! the file sets one.
//!
//! **Checkpoint intervals bound what a stop loses:** a campaign run needs a learner
//! `checkpoint_every` and a replay `checkpoint_every`; [`Campaign::load`] refuses runs without.

pub mod heartbeat;
pub mod reevaluate;
pub mod report;
pub mod results;
pub mod runner;
pub mod stats;
pub mod status;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use system::ExperimentConfig;

/// The environment variable that overrides where run folders live.
pub const RUNS_ENV: &str = "HWR_RUNS";

/// Why a campaign was refused.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    #[error("reading {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}, run {run:?}: {message}")]
    Run {
        path: PathBuf,
        run: String,
        message: String,
    },
    #[error(transparent)]
    Io(#[from] system::files::IoError),
    #[error(transparent)]
    Write(#[from] system::files::WriteError),
    #[error("{0}")]
    Other(String),
}

/// The schema of `campaigns/*.toml`.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    /// The campaign's name [default: the file's stem]: its run folders are
    /// `<runs root>/<name>/<run>` and its results `results/<name>/<run>`.
    pub name: Option<String>,
    /// What the campaign is for (shown in the report).
    #[serde(default)]
    pub description: String,
    /// Set in every run's config before the run's own `set`.
    #[serde(default)]
    pub set: toml::Table,
    pub runs: Vec<RunEntry>,
}

/// One entry of `[[runs]]`: one run, or one per seed.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RunEntry {
    pub name: String,
    /// The base experiment file, relative to the working directory.
    pub config: PathBuf,
    /// The run's seed (actors' `seed` and `ddpg.seed`).
    pub seed: Option<u64>,
    /// One run per seed, named `<name>-seed<s>`.
    pub seeds: Option<Vec<u64>>,
    /// Override `learner.total_updates`.
    pub total_updates: Option<u64>,
    /// Values set in this run's config (deep merge of TOML tables).
    #[serde(default)]
    pub set: toml::Table,
}

/// One run of a campaign, ready to start.
#[derive(Clone, Debug)]
pub struct PlannedRun {
    pub name: String,
    /// The base experiment file.
    pub base_config: PathBuf,
    pub seed: Option<u64>,
    /// The entry's name (the same for every seed of an entry).
    pub group: String,
    /// The effective config (`runs_dir` and `name` already point at the run folder).
    pub config: ExperimentConfig,
}

impl PlannedRun {
    pub fn dir(&self) -> PathBuf {
        self.config.run_dir()
    }
}

/// A loaded campaign.
#[derive(Clone, Debug)]
pub struct Campaign {
    pub name: String,
    pub file: PathBuf,
    pub description: String,
    /// `<runs root>/<name>`.
    pub dir: PathBuf,
    pub runs: Vec<PlannedRun>,
}

/// Where run folders live: `$HWR_RUNS`, else `$XDG_CACHE_HOME/hwr/runs`, else
/// `~/.cache/hwr/runs` — outside the checkout, which may be replaced while a campaign runs.
pub fn runs_root() -> Result<PathBuf, CampaignError> {
    if let Some(d) = std::env::var_os(RUNS_ENV).filter(|d| !d.is_empty()) {
        return Ok(PathBuf::from(d));
    }
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME").filter(|d| !d.is_empty()) {
        return Ok(PathBuf::from(d).join("hwr").join("runs"));
    }
    match std::env::var_os("HOME").filter(|d| !d.is_empty()) {
        Some(h) => Ok(PathBuf::from(h).join(".cache").join("hwr").join("runs")),
        None => Err(CampaignError::Other(format!(
            "neither ${RUNS_ENV} nor $HOME is set; set {RUNS_ENV} to the folder for run folders"
        ))),
    }
}

/// Merges `over` into `base`: tables merge key by key, everything else is replaced.
pub fn deep_merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => deep_merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

fn valid_name(n: &str) -> bool {
    !n.is_empty()
        && !n.starts_with('.')
        && n.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
}

impl Campaign {
    /// Reads a campaign file, with run folders under `runs_root`.
    pub fn load(path: &Path, runs_root: &Path) -> Result<Campaign, CampaignError> {
        let text = std::fs::read_to_string(path).map_err(|source| CampaignError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text, path, runs_root)
    }

    /// Parses campaign TOML; `path` names it in errors (and gives the default name).
    pub fn from_toml(text: &str, path: &Path, runs_root: &Path) -> Result<Campaign, CampaignError> {
        let invalid = |message: String| CampaignError::Invalid {
            path: path.to_path_buf(),
            message,
        };
        let file: CampaignFile = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        let name = match &file.name {
            Some(n) => n.clone(),
            None => path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
        };
        if !valid_name(&name) {
            return Err(invalid(format!(
                "campaign name {name:?} must be non-empty and use only letters, digits, '-', '_' and '.'"
            )));
        }
        if file.runs.is_empty() {
            return Err(invalid("no [[runs]]".into()));
        }
        let dir = runs_root.join(&name);
        let mut runs = Vec::new();
        for entry in &file.runs {
            let run_err = |message: String| CampaignError::Run {
                path: path.to_path_buf(),
                run: entry.name.clone(),
                message,
            };
            let seeds: Vec<Option<u64>> = match (&entry.seed, &entry.seeds) {
                (Some(_), Some(_)) => return Err(run_err("give seed or seeds, not both".into())),
                (_, Some(s)) if s.is_empty() => return Err(run_err("seeds is empty".into())),
                (_, Some(s)) => s.iter().map(|&s| Some(s)).collect(),
                (s, None) => vec![*s],
            };
            let base_text = std::fs::read_to_string(&entry.config).map_err(|e| {
                run_err(format!(
                    "reading the config {}: {e}",
                    entry.config.display()
                ))
            })?;
            let base: toml::Table = toml::from_str(&base_text)
                .map_err(|e| run_err(format!("{}: {e}", entry.config.display())))?;
            for seed in seeds {
                let run_name = match (&entry.seeds, seed) {
                    (Some(_), Some(s)) => format!("{}-seed{s}", entry.name),
                    _ => entry.name.clone(),
                };
                let run_err = |message: String| CampaignError::Run {
                    path: path.to_path_buf(),
                    run: run_name.clone(),
                    message,
                };
                if !valid_name(&run_name) {
                    return Err(run_err(
                        "a run name must use only letters, digits, '-', '_' and '.'".into(),
                    ));
                }
                if runs.iter().any(|r: &PlannedRun| r.name == run_name) {
                    return Err(run_err("two runs have this name".into()));
                }
                let mut t = base.clone();
                deep_merge(&mut t, &file.set);
                deep_merge(&mut t, &entry.set);
                // Where the run lives, set before parsing (the replay's checkpoint_every is
                // validated against its checkpoint_dir).
                let run_dir = dir.join(&run_name);
                let path_value = |p: &Path| toml::Value::String(p.display().to_string());
                t.insert("name".into(), toml::Value::String(run_name.clone()));
                t.insert("runs_dir".into(), path_value(&dir));
                let replay = t
                    .entry("replay")
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                if let toml::Value::Table(replay) = replay
                    && !replay.contains_key("checkpoint_dir")
                {
                    replay.insert("checkpoint_dir".into(), path_value(&run_dir.join("replay")));
                }
                let text = toml::to_string(&t).map_err(|e| run_err(e.to_string()))?;
                let mut cfg = ExperimentConfig::from_toml(&text, &entry.config)
                    .map_err(|e| run_err(format!("the merged config: {e}")))?;
                if let Some(n) = entry.total_updates {
                    cfg.learner.total_updates = n;
                }
                if let Some(s) = seed {
                    cfg.seed = s;
                    cfg.ddpg.seed = s;
                }
                cfg.validate().map_err(run_err)?;
                if cfg.learner.checkpoint_every == 0 || cfg.replay.checkpoint_every.is_none() {
                    return Err(run_err(
                        "a campaign run needs learner.checkpoint_every > 0 and replay.checkpoint_every \
                         (e.g. set them in the campaign's [set]), so that a stop loses little"
                            .into(),
                    ));
                }
                runs.push(PlannedRun {
                    name: run_name,
                    base_config: entry.config.clone(),
                    seed,
                    group: entry.name.clone(),
                    config: cfg,
                });
            }
        }
        Ok(Campaign {
            name,
            file: path.to_path_buf(),
            description: file.description.trim().to_string(),
            dir,
            runs,
        })
    }

    /// Every campaign file (`*.toml`) in `dir`, in the order of `hwr campaign report`'s
    /// sections: the report's own campaign (`report.toml`) first, then the others by name (the
    /// file's stem).
    /// A file that does not load is an error naming it; a folder without any is one too.
    pub fn discover(dir: &Path, runs_root: &Path) -> Result<Vec<Campaign>, CampaignError> {
        let read_err = |source| CampaignError::Read {
            path: dir.to_path_buf(),
            source,
        };
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(read_err)?
            .map(|e| e.map(|e| e.path()))
            .collect::<Result<_, _>>()
            .map_err(read_err)?;
        files.retain(|f| f.extension().is_some_and(|x| x == "toml") && f.is_file());
        // By stem, so the order is the campaigns' names' (`fidelity` before `fidelity-ct`, which
        // the whole file names would put the other way round: '-' sorts before '.').
        files.sort_by_key(|f| {
            let stem = f.file_stem().map(|s| s.to_os_string()).unwrap_or_default();
            (stem != "report", stem)
        });
        if files.is_empty() {
            return Err(CampaignError::Invalid {
                path: dir.to_path_buf(),
                message: "no campaign files (*.toml) here".into(),
            });
        }
        files.iter().map(|f| Campaign::load(f, runs_root)).collect()
    }

    /// The run called `name`.
    pub fn run(&self, name: &str) -> Option<&PlannedRun> {
        self.runs.iter().find(|r| r.name == name)
    }

    /// The runs `only` names, in the order given (each once), or with `only` empty every run
    /// in the file's order (`hwr campaign run --only`). A name that is not a run is an error
    /// that lists the runs.
    pub fn chosen(&self, only: &[String]) -> Result<Vec<&PlannedRun>, CampaignError> {
        if only.is_empty() {
            return Ok(self.runs.iter().collect());
        }
        let mut out: Vec<&PlannedRun> = Vec::new();
        for name in only {
            let Some(run) = self.run(name) else {
                return Err(CampaignError::Run {
                    path: self.file.clone(),
                    run: name.clone(),
                    message: format!(
                        "no such run (runs: {})",
                        self.runs
                            .iter()
                            .map(|r| r.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                });
            };
            if !out.iter().any(|r| r.name == run.name) {
                out.push(run);
            }
        }
        Ok(out)
    }

    /// The lock of one run (which process is running it): `.locks/<run>.lock`.
    pub fn run_lock_path(&self, run: &str) -> PathBuf {
        self.dir.join(".locks").join(format!("{run}.lock"))
    }

    /// The whole-campaign lock that binaries before per-run locks took (`campaign.lock`, naming
    /// the run they were on). Still honoured for the run it names.
    fn legacy_lock_path(&self) -> PathBuf {
        self.dir.join("campaign.lock")
    }

    /// Per-run bookkeeping of the campaign (attempts and their wall time).
    pub fn attempts_path(&self, run: &str) -> PathBuf {
        self.dir.join(".attempts").join(format!("{run}.json"))
    }
}

/// A lock file's content: the process holding it and its run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Lock {
    pub pid: u32,
    pub run: Option<String>,
}

/// Whether process `pid` is alive (and not a zombie).
pub fn process_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state != "Z" && state != "X"),
        Err(_) => false,
    }
}

fn read_lock(path: &Path) -> Option<Lock> {
    system::files::read_json(path)
}

/// The live process running `run`, if any: its run lock's holder, or a live legacy
/// whole-campaign lock that names it.
pub fn run_holder(c: &Campaign, run: &str) -> Option<u32> {
    let own = read_lock(&c.run_lock_path(run)).filter(|l| process_alive(l.pid));
    let legacy = || {
        read_lock(&c.legacy_lock_path())
            .filter(|l| l.run.as_deref() == Some(run) && process_alive(l.pid))
    };
    own.or_else(legacy).map(|l| l.pid)
}

/// This process's hold on one run; dropping it releases the run.
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

impl Drop for RunLock {
    fn drop(&mut self) {
        if read_lock(&self.path).is_some_and(|l| l.pid == std::process::id()) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Takes the lock of `run` for this process, so that several `hwr campaign run` processes of
/// one campaign (one per core) share out its runs. `Ok(None)`: another live process holds it.
///
/// The lock is a complete file hard-linked into place, which fails if the lock exists: two
/// processes never both take a run, and nobody reads a half-written lock. A lock whose process
/// is dead (or that does not parse) is stale and is removed, if it still names that process
/// just before removal.
pub fn lock_run(c: &Campaign, run: &str) -> Result<Option<RunLock>, CampaignError> {
    let me = std::process::id();
    let path = c.run_lock_path(run);
    if run_holder(c, run).is_some_and(|p| p != me) {
        return Ok(None);
    }
    let dir = c.dir.join(".locks");
    std::fs::create_dir_all(&dir).map_err(system::files::io("creating", &dir))?;
    let lock = Lock {
        pid: me,
        run: Some(run.to_string()),
    };
    for _ in 0..3 {
        let tmp = dir.join(format!(".{run}.{me}.tmp"));
        system::files::write_json(&tmp, &lock)?;
        let linked = std::fs::hard_link(&tmp, &path);
        let _ = std::fs::remove_file(&tmp);
        match linked {
            Ok(()) => return Ok(Some(RunLock { path })),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                let held = read_lock(&path);
                match &held {
                    Some(l) if l.pid == me => return Ok(Some(RunLock { path })),
                    Some(l) if process_alive(l.pid) => return Ok(None),
                    _ => {
                        if read_lock(&path) == held {
                            let _ = std::fs::remove_file(&path);
                        }
                    }
                }
            }
            Err(source) => {
                return Err(system::files::io("creating the run lock", &path)(source).into());
            }
        }
    }
    Err(CampaignError::Other(format!(
        "could not take the lock {} (it kept changing hands)",
        path.display()
    )))
}

/// The attempts at one run: each start of its cluster, with its wall time.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Attempts {
    pub attempts: Vec<Attempt>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// Seconds since the Unix epoch.
    pub started_unix_s: u64,
    /// Wall seconds so far (updated while it runs, final when it ended).
    pub wall_s: f64,
    pub resumed_from_step: Option<u64>,
    /// How it ended ("completed", "stopped", "failed: …"); none while running or if killed.
    pub ending: Option<String>,
}

impl Attempts {
    pub fn read(path: &Path) -> Attempts {
        system::files::read_json(path).unwrap_or_default()
    }

    /// Wall seconds over every attempt.
    pub fn wall_s(&self) -> f64 {
        self.attempts.iter().map(|a| a.wall_s).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discovery_puts_the_reports_campaign_first_then_the_others_by_name() {
        crate::in_checkout();
        let root = tempfile::tempdir().unwrap();
        let found = Campaign::discover(Path::new("campaigns"), root.path()).unwrap();
        let names: Vec<&str> = found.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names.first(), Some(&"report"), "{names:?}");
        assert!(names[1..].is_sorted(), "{names:?}");
        let on_disk = std::fs::read_dir("campaigns")
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "toml")
            })
            .count();
        assert_eq!(found.len(), on_disk, "every campaign file is found");

        // A folder without campaign files, and one with a broken file, are errors that say so.
        let empty = tempfile::tempdir().unwrap();
        let e = Campaign::discover(empty.path(), root.path()).unwrap_err();
        assert!(e.to_string().contains("no campaign files"), "{e}");
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        std::fs::write(empty.path().join("broken.toml"), "runs = 3\n").unwrap();
        let e = Campaign::discover(empty.path(), root.path()).unwrap_err();
        assert!(e.to_string().contains("broken.toml"), "{e}");
        let e = Campaign::discover(&empty.path().join("nowhere"), root.path()).unwrap_err();
        assert!(e.to_string().contains("nowhere"), "{e}");
    }

    #[test]
    fn only_runs_in_the_order_given_each_once_and_unknown_names_are_refused() {
        crate::in_checkout();
        let root = tempfile::tempdir().unwrap();
        let c = Campaign::load(Path::new("campaigns/report.toml"), root.path()).unwrap();
        let names = |only: &[&str]| -> Vec<String> {
            let only: Vec<String> = only.iter().map(|s| s.to_string()).collect();
            c.chosen(&only)
                .unwrap()
                .iter()
                .map(|r| r.name.clone())
                .collect()
        };
        assert_eq!(
            names(&["medium-ct", "empty-none", "medium-ct"]),
            ["medium-ct", "empty-none"]
        );
        let all = names(&[]);
        assert_eq!(all.len(), c.runs.len());
        assert_eq!(all[0], c.runs[0].name, "the file's order");
        let e = c
            .chosen(&["medium-ct".into(), "medium-cat".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("\"medium-cat\"") && e.contains("no such run") && e.contains("empty-sl"),
            "{e}"
        );
    }

    #[test]
    fn the_heartbeat_records_the_attempts_wall_time() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("attempts.json");
        let attempts = Attempts {
            attempts: vec![Attempt {
                started_unix_s: 0,
                wall_s: 0.0,
                resumed_from_step: None,
                ending: None,
            }],
        };
        let started = std::time::Instant::now() - std::time::Duration::from_secs(5);
        let beat = heartbeat::Heartbeat::start(
            path.clone(),
            attempts,
            started,
            std::time::Duration::from_millis(50),
        );
        std::thread::sleep(std::time::Duration::from_millis(400));
        drop(beat);
        let back: Attempts = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert!(
            back.attempts[0].wall_s >= 5.0,
            "{:?}",
            back.attempts[0].wall_s
        );
    }

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        std::fs::write(&p, text).unwrap();
        p
    }

    const BASE: &str =
        "name = \"base\"\n[actor]\nstrategy = \"ct\"\n[learner]\ntotal_updates = 1000\n";
    const SET: &str =
        "[set.learner]\ncheckpoint_every = 100\n[set.replay]\ncheckpoint_every = \"1m\"\n";

    #[test]
    fn runs_expand_over_seeds_with_their_overrides() {
        let dir = tempfile::tempdir().unwrap();
        let base = write(dir.path(), "base.toml", BASE);
        let text = format!(
            "{SET}\n[[runs]]\nname = \"a\"\nconfig = \"{b}\"\nseeds = [0, 1]\ntotal_updates = 500\n\
             set = {{ actor = {{ strategy = \"rp\" }} }}\n\n[[runs]]\nname = \"b\"\nconfig = \"{b}\"\nseed = 9\n",
            b = base.display()
        );
        let c =
            Campaign::from_toml(&text, Path::new("campaigns/q.toml"), Path::new("/runs")).unwrap();
        assert_eq!(c.name, "q");
        let names: Vec<&str> = c.runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["a-seed0", "a-seed1", "b"]);
        let a1 = &c.runs[1].config;
        assert_eq!(a1.actor.strategy.name(), "rp");
        assert_eq!((a1.seed, a1.ddpg.seed), (1, 1));
        assert_eq!(a1.learner.total_updates, 500);
        assert_eq!(a1.learner.checkpoint_every, 100);
        assert_eq!(c.runs[1].dir(), Path::new("/runs/q/a-seed1"));
        assert_eq!(
            a1.replay.checkpoint_dir.as_deref(),
            Some(Path::new("/runs/q/a-seed1/replay"))
        );
        let b = &c.runs[2].config;
        assert_eq!(b.actor.strategy.name(), "ct");
        assert_eq!((b.seed, b.learner.total_updates), (9, 1000));
    }

    #[test]
    fn bad_campaigns_are_refused_naming_what_is_wrong() {
        let dir = tempfile::tempdir().unwrap();
        let base = write(dir.path(), "base.toml", BASE);
        let b = base.display();
        let cases = [
            (SET.to_string(), "runs"),
            (
                format!("{SET}[[runs]]\nname = \"a\"\nconfig = \"nope.toml\""),
                "nope.toml",
            ),
            (
                format!("{SET}[[runs]]\nname = \"a\"\nconfig = \"{b}\"\nseed = 1\nseeds = [2]"),
                "seed or seeds",
            ),
            (
                format!(
                    "{SET}[[runs]]\nname = \"a\"\nconfig = \"{b}\"\n[[runs]]\nname = \"a\"\nconfig = \"{b}\""
                ),
                "two runs",
            ),
            (
                format!("{SET}[[runs]]\nname = \"a b\"\nconfig = \"{b}\""),
                "run name",
            ),
            (
                format!(
                    "{SET}[[runs]]\nname = \"a\"\nconfig = \"{b}\"\nset = {{ actor = {{ strategy = \"bogus\" }} }}"
                ),
                "bogus",
            ),
            (
                format!("[[runs]]\nname = \"a\"\nconfig = \"{b}\""),
                "checkpoint_every",
            ),
            (
                format!("{SET}[[runs]]\nname = \"a\"\nconfig = \"{b}\"\ntypo = 1"),
                "typo",
            ),
        ];
        for (text, needle) in cases {
            let err = Campaign::from_toml(&text, Path::new("c.toml"), Path::new("/r"))
                .expect_err(&text)
                .to_string();
            assert!(err.contains(needle), "{text:?} gave {err:?}");
        }
    }

    #[test]
    fn deep_merge_merges_tables_and_replaces_values() {
        let mut a: toml::Table = toml::from_str("[x]\na = 1\nb = 2\n[y]\nc = 3").unwrap();
        let b: toml::Table = toml::from_str("[x]\nb = 5\n[z]\nd = 4").unwrap();
        deep_merge(&mut a, &b);
        let want: toml::Table =
            toml::from_str("[x]\na = 1\nb = 5\n[y]\nc = 3\n[z]\nd = 4").unwrap();
        assert_eq!(a, want);
    }

    #[test]
    fn a_dead_process_does_not_hold_the_lock() {
        assert!(process_alive(std::process::id()));
        assert!(!process_alive(u32::MAX - 1));
    }
}

#[cfg(test)]
mod lock_tests {
    use super::*;

    fn campaign(dir: &Path) -> Campaign {
        let base = dir.join("base.toml");
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        std::fs::write(
            &base,
            "name = \"base\"\n[learner]\ntotal_updates = 10\ncheckpoint_every = 5\n\
             [replay]\ncheckpoint_every = \"1m\"\n",
        )
        .unwrap();
        let text = format!(
            "[[runs]]\nname = \"a\"\nconfig = \"{b}\"\n\n[[runs]]\nname = \"b\"\nconfig = \"{b}\"\n",
            b = base.display()
        );
        Campaign::from_toml(&text, Path::new("campaigns/q.toml"), &dir.join("runs")).unwrap()
    }

    fn place(c: &Campaign, run: &str, content: &str) {
        let p = c.run_lock_path(run);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        #[allow(clippy::disallowed_methods)] // another process's lock, written as it would
        std::fs::write(&p, content).unwrap();
    }

    #[test]
    fn a_run_lock_excludes_other_live_processes_and_is_released_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let c = campaign(dir.path());
        let held = lock_run(&c, "a").unwrap().expect("a free run is taken");
        assert_eq!(run_holder(&c, "a"), Some(std::process::id()));
        assert_eq!(run_holder(&c, "b"), None);
        drop(held);
        assert!(
            !c.run_lock_path("a").exists(),
            "dropping the lock removes it"
        );
        assert_eq!(run_holder(&c, "a"), None);

        // Another live process holds b: skipped, and its lock is left as it was.
        let mut other = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let theirs = format!("{{\"pid\":{},\"run\":\"b\"}}", other.id());
        place(&c, "b", &theirs);
        assert!(lock_run(&c, "b").unwrap().is_none());
        assert_eq!(run_holder(&c, "b"), Some(other.id()));
        assert_eq!(
            std::fs::read_to_string(c.run_lock_path("b")).unwrap(),
            theirs
        );

        // Once it is dead, its lock is stale and taken over.
        other.kill().unwrap();
        other.wait().unwrap();
        assert_eq!(run_holder(&c, "b"), None);
        let mine = lock_run(&c, "b")
            .unwrap()
            .expect("a dead holder's lock is taken over");
        assert_eq!(run_holder(&c, "b"), Some(std::process::id()));
        drop(mine);

        // A lock that does not parse is stale too.
        place(&c, "a", "not json");
        assert!(lock_run(&c, "a").unwrap().is_some());
    }

    #[test]
    fn a_live_legacy_campaign_lock_holds_only_the_run_it_names() {
        let dir = tempfile::tempdir().unwrap();
        let c = campaign(dir.path());
        std::fs::create_dir_all(&c.dir).unwrap();
        let mut old = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        #[allow(clippy::disallowed_methods)] // an older binary's lock, written as it did
        std::fs::write(
            c.legacy_lock_path(),
            format!("{{\"pid\":{},\"run\":\"a\"}}", old.id()),
        )
        .unwrap();
        assert_eq!(run_holder(&c, "a"), Some(old.id()));
        assert!(lock_run(&c, "a").unwrap().is_none());
        assert!(lock_run(&c, "b").unwrap().is_some());
        old.kill().unwrap();
        old.wait().unwrap();
        assert!(lock_run(&c, "a").unwrap().is_some());
    }
}
