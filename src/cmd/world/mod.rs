//! The world's and relabeling's commands: `hwr workspaces stats`, `hwr episodes`, `hwr relabel`,
//! `hwr render`, and the `hwr bench env` / `hwr bench relabel` measurements, one file each.
//!
//! Seeding: one `--seed S` gives everything. The workspace buffer's seeds derive from S
//! ([`env::WorkspaceBuffer::generate`]); the episodes draw from ChaCha8(S) on stream 1, relabeling
//! from ChaCha8(S) on stream 2 (`env::measure::stream`). The counting and timing live in
//! `env::measure`; these files parse flags, write files and print. `hwr workspaces stats` draws
//! test episodes as the evaluator does ([`env::TestLevel::episodes`] with evaluation seed S) on the bases of the same seeds.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use env::Episode;

mod bench;
mod episodes;
mod relabel;
mod render;
mod stats;

pub use bench::{BenchEnvArgs, BenchRelabelArgs, bench_env, bench_relabel};
pub use episodes::{EpisodesArgs, episodes};
pub use relabel::{RelabelArgs, relabel_cmd};
pub use render::{RenderArgs, render};
pub use stats::{WorkspacesArgs, workspaces};

/// Where `hwr episodes` and `hwr relabel` draw their workspaces and write their episodes.
#[derive(clap::Args, Debug, Clone)]
pub struct EpisodeOut {
    /// Workspaces in the buffer the episodes draw from.
    #[arg(long, default_value = "100", value_parser = positive)]
    pub workspaces: usize,
    /// Output file: episode JSONL, one episode per line (docs/episode-jsonl.md); relabeled
    /// lines carry "strategy" and "relabeled_from".
    #[arg(long)]
    pub out: PathBuf,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

impl EpisodeOut {
    /// Creates `--out`, after refusing a missing folder or a directory (before any work).
    fn create(&self) -> anyhow::Result<JsonlWriter> {
        check_out_path(&self.out)?;
        let file =
            File::create(&self.out).with_context(|| format!("creating {}", self.out.display()))?;
        Ok(JsonlWriter {
            out: BufWriter::new(file),
            lines: 0,
        })
    }
}

/// Episodes written one per line.
struct JsonlWriter {
    out: BufWriter<File>,
    lines: usize,
}

impl JsonlWriter {
    /// Writes `ep` as the next line; returns its line number (0-based).
    fn write(&mut self, ep: &Episode) -> anyhow::Result<u64> {
        serde_json::to_writer(&mut self.out, ep)?;
        self.out.write_all(b"\n")?;
        self.lines += 1;
        Ok(self.lines as u64 - 1)
    }

    /// Flushes; returns the lines written.
    fn finish(mut self) -> anyhow::Result<usize> {
        self.out.flush()?;
        Ok(self.lines)
    }
}

/// A count that must be at least 1.
fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

pub(crate) fn check_out_path(path: &Path) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        bail!("output directory {} does not exist", dir.display());
    }
    if path.is_dir() {
        bail!("{} is a directory", path.display());
    }
    Ok(())
}

fn read_lines(path: &Path) -> anyhow::Result<Vec<String>> {
    let f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    BufReader::new(f)
        .lines()
        .collect::<Result<_, _>>()
        .with_context(|| format!("reading {}", path.display()))
}

fn parse_line(lines: &[String], i: usize, path: &Path) -> anyhow::Result<Episode> {
    serde_json::from_str(&lines[i])
        .with_context(|| format!("{} line {i} is not an episode", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use env::{Level, Policy};

    fn relabel_args(strategy: &str, out: PathBuf) -> RelabelArgs {
        RelabelArgs {
            strategy: strategy.parse().unwrap(),
            level: Level::Medium,
            policy: Policy::Random,
            count: 300,
            seed: 3,
            zigzag_threshold: std::f64::consts::FRAC_PI_2,
            goal_retries: env::relabel::GOAL_RETRIES,
            output: EpisodeOut {
                workspaces: 20,
                out,
                json: true,
            },
        }
    }

    fn read(path: &Path) -> Vec<Episode> {
        read_lines(path)
            .unwrap()
            .iter()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    #[test]
    fn relabel_writes_each_original_then_its_relabeled_copy() {
        let dir = tempfile::tempdir().unwrap();
        for strategy in [
            "ct",
            "rp+zigzag-filter",
            "sl",
            "none",
            "rp+block",
            "bend+block",
        ] {
            let out = dir.path().join(format!("{strategy}.jsonl"));
            relabel_cmd(relabel_args(strategy, out.clone())).unwrap();
            let eps = read(&out);
            let originals = eps.iter().filter(|e| e.strategy.is_none()).count();
            assert_eq!(originals, 300, "{strategy}");
            let mut relabeled = 0;
            for (i, e) in eps.iter().enumerate() {
                e.validate().unwrap();
                match e.relabeled_from {
                    Some(j) => {
                        relabeled += 1;
                        assert_eq!(j as usize, i - 1, "a relabeled line follows its original");
                        assert!(!eps[i - 1].is_success() && eps[i - 1].strategy.is_none());
                        assert_eq!(e.strategy.unwrap().to_string(), strategy);
                        assert!(e.is_success());
                    }
                    None => assert!(e.strategy.is_none()),
                }
            }
            if strategy == "none" {
                assert_eq!(relabeled, 0);
            } else {
                assert!(relabeled > 50, "{strategy}: {relabeled}");
            }
        }
        // her-future has no episodes to write: a clear error, and no file.
        let her = dir.path().join("her.jsonl");
        let err = relabel_cmd(relabel_args("her-future", her.clone()))
            .unwrap_err()
            .to_string();
        assert!(err.contains("not whole episodes"), "{err}");
        assert!(!her.exists());
        // Same seed, same file.
        let a = dir.path().join("a.jsonl");
        let b = dir.path().join("b.jsonl");
        relabel_cmd(relabel_args("rp", a.clone())).unwrap();
        relabel_cmd(relabel_args("rp", b.clone())).unwrap();
        assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    }

    #[test]
    fn episodes_and_render_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("e.jsonl");
        episodes(EpisodesArgs {
            level: Some(Level::Easy),
            policy: Some(Policy::Straight),
            synthetic: false,
            test: false,
            count: 50,
            seed: 1,
            output: EpisodeOut {
                workspaces: 10,
                out: out.clone(),
                json: true,
            },
        })
        .unwrap();
        let eps = read(&out);
        assert_eq!(eps.len(), 50);
        assert!(
            eps.iter()
                .all(|e| e.level == Level::Easy && e.validate().is_ok())
        );
        let rl = dir.path().join("r.jsonl");
        relabel_cmd(relabel_args("ct", rl.clone())).unwrap();
        let lines = read(&rl);
        let i = lines
            .iter()
            .position(|e| e.relabeled_from.is_some())
            .unwrap();
        for (index, file) in [(i, &rl), (i - 1, &rl), (0, &out)] {
            let png = dir.path().join(format!("{index}.png"));
            render(RenderArgs {
                level: None,
                seed: 0,
                policy: Policy::Straight,
                episodes: Some(file.clone()),
                index: Some(index),
                out: png.clone(),
                json: true,
            })
            .unwrap();
            let bytes = std::fs::read(&png).unwrap();
            assert_eq!(&bytes[1..4], b"PNG");
        }
        let png = dir.path().join("ws.png");
        render(RenderArgs {
            level: Some(Level::Hard),
            seed: 4,
            policy: Policy::Random,
            episodes: None,
            index: None,
            out: png.clone(),
            json: true,
        })
        .unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
        // Past the end is an error, and writes nothing.
        let bad = dir.path().join("bad.png");
        let err = render(RenderArgs {
            level: None,
            seed: 0,
            policy: Policy::Straight,
            episodes: Some(out.clone()),
            index: Some(50),
            out: bad.clone(),
            json: false,
        })
        .unwrap_err();
        assert!(err.to_string().contains("past the end"), "{err}");
        assert!(!bad.exists());
    }

    #[test]
    fn bad_output_paths_are_refused_before_any_work() {
        let err = episodes(EpisodesArgs {
            level: Some(Level::Easy),
            policy: Some(Policy::Straight),
            synthetic: false,
            test: false,
            count: 5,
            seed: 1,
            output: EpisodeOut {
                workspaces: 10,
                out: PathBuf::from("/nonexistent-dir/e.jsonl"),
                json: false,
            },
        })
        .unwrap_err();
        assert!(err.to_string().contains("does not exist"), "{err}");
        assert!(positive("0").is_err() && positive("-1").is_err() && positive("3") == Ok(3));
    }
}
