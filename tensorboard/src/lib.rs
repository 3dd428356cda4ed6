//! TensorBoard event files (`tensorboard --logdir <run>/tb` reads them unchanged).
//!
//! Layout: one folder per process that writes (`<run>/tb/learner`, `<run>/tb/evaluator`,
//! `<run>/tb/actor-<i>`), so TensorBoard shows each as its own run and never has two files
//! growing in one folder. Each [`EventWriter::open`] starts a new file there
//! (`events.out.tfevents.<unix seconds>.hwr.<pid>.<n>`); the records are [`proto::tensorboard`]'s.
//!
//! A restarted process resumes from its newest checkpoint, so it computes again steps it had
//! already logged. The writer reads what the folder holds when it opens and drops every value
//! whose step is not after the last one of its tag: a resumed run's curves continue where they
//! stopped, with no step going back and none twice.
//!
//! [`scalars_from_json`] turns a metrics line (`metrics.jsonl`, `evaluations.jsonl`) into tags, so
//! the event files and the JSON lines carry the same numbers.

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use proto::tensorboard::{self as tb, Event, event};

/// The folder under a run folder that holds every process's event folder.
pub const DIR: &str = "tb";

/// The line `hwr train` and `hwr cluster up` print at start: how to watch the run live.
pub fn watch_hint(run_dir: &Path) -> String {
    format!(
        "TensorBoard (learner, evaluator and actors, live): tensorboard --logdir {}",
        run_dir.join(DIR).display()
    )
}

/// The event folder of one role of a run: `<run>/tb/<role>` (`learner`, `evaluator`,
/// `actor-<i>`).
pub fn role_dir(run_dir: &Path, role: &str) -> PathBuf {
    run_dir.join(DIR).join(role)
}

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Io(#[from] durable::IoError),
    #[error("{path}: {source}")]
    Record {
        path: PathBuf,
        source: tb::RecordError,
    },
    #[error("tag {tag:?}: a tag is a non-empty name without control characters")]
    Tag { tag: String },
}

/// One scalar as read back from a folder.
#[derive(Clone, Debug, PartialEq)]
pub struct Scalar {
    pub tag: String,
    pub step: i64,
    pub value: f32,
    pub wall_time: f64,
}

/// Appends scalar events to a new file in one folder.
pub struct EventWriter {
    path: PathBuf,
    file: fs::File,
    /// The last step written of each tag, by this writer or by the folder's earlier files.
    last: BTreeMap<String, i64>,
}

fn wall_time() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Tells two writers of one process apart in their file names.
static OPENED: AtomicU64 = AtomicU64::new(0);

fn is_event_file(path: &Path) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.contains("tfevents"))
}

impl EventWriter {
    /// Creates `dir` if needed, reads the last step of every tag its event files hold, and starts
    /// a new file with TensorBoard's version record.
    pub fn open(dir: &Path) -> Result<Self, Error> {
        fs::create_dir_all(dir).map_err(durable::io("create", dir))?;
        let mut last = BTreeMap::new();
        for s in read_dir(dir)? {
            let l = last.entry(s.tag).or_insert(s.step);
            *l = (*l).max(s.step);
        }
        let now = wall_time();
        let path = dir.join(format!(
            "events.out.tfevents.{:010}.hwr.{}.{}",
            now as u64,
            std::process::id(),
            OPENED.fetch_add(1, Ordering::Relaxed)
        ));
        let file = fs::OpenOptions::new()
            .create_new(true)
            .append(true)
            .open(&path)
            .map_err(durable::io("create", &path))?;
        let mut w = EventWriter { path, file, last };
        w.append(&Event {
            wall_time: now,
            step: 0,
            what: Some(event::What::FileVersion(tb::FILE_VERSION.into())),
        })?;
        Ok(w)
    }

    /// The file this writer appends to.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The last step written of `tag`, by this writer or an earlier one in the folder.
    pub fn last_step(&self, tag: &str) -> Option<i64> {
        self.last.get(tag).copied()
    }

    /// The last step written of any tag.
    pub fn max_step(&self) -> Option<i64> {
        self.last.values().copied().max()
    }

    /// Writes `values` at `step` as one event, leaving out each value whose tag already has a
    /// step at or after `step` and each value that is not finite. Returns how many were written.
    pub fn write(&mut self, step: i64, values: &[(String, f64)]) -> Result<usize, Error> {
        if let Some((tag, _)) = values
            .iter()
            .find(|(t, _)| t.is_empty() || t.chars().any(char::is_control))
        {
            return Err(Error::Tag { tag: tag.clone() });
        }
        let fresh: Vec<(String, f32)> = values
            .iter()
            .filter(|(t, v)| v.is_finite() && self.last.get(t).is_none_or(|&l| step > l))
            .map(|(t, v)| (t.clone(), *v as f32))
            .collect();
        if fresh.is_empty() {
            return Ok(0);
        }
        self.append(&tb::scalars_event(wall_time(), step, &fresh))?;
        for (t, _) in &fresh {
            self.last.insert(t.clone(), step);
        }
        Ok(fresh.len())
    }

    /// One record in one write to an append-only file: a process killed mid-way leaves at most a
    /// cut last record, which readers skip.
    fn append(&mut self, event: &Event) -> Result<(), Error> {
        self.file
            .write_all(&tb::frame_event(event))
            .map_err(durable::io("append to", &self.path))?;
        Ok(())
    }
}

/// Every scalar in `dir`'s event files, file by file in name order (the order TensorBoard reads
/// them), each file's in the order written. A missing folder holds none.
pub fn read_dir(dir: &Path) -> Result<Vec<Scalar>, Error> {
    let mut files = match fs::read_dir(dir) {
        Ok(entries) => entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| is_event_file(p))
            .collect::<Vec<_>>(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(durable::io("read", dir)(e).into()),
    };
    files.sort();
    let mut out = Vec::new();
    for path in files {
        let bytes = fs::read(&path).map_err(durable::io("read", &path))?;
        let (events, _) = tb::read_events(&bytes).map_err(|source| Error::Record {
            path: path.clone(),
            source,
        })?;
        for e in &events {
            out.extend(tb::scalars_of(e).into_iter().map(|(tag, value)| Scalar {
                tag: tag.to_string(),
                step: e.step,
                value,
                wall_time: e.wall_time,
            }));
        }
    }
    Ok(out)
}

/// The numbers of a JSON object as tags `<prefix>/<key>` (nested objects joined by `/`; booleans
/// as 0 and 1), leaving out the keys in `skip` at the top level. Strings, nulls and arrays are not
/// scalars and are left out.
pub fn scalars_from_json(prefix: &str, v: &serde_json::Value, skip: &[&str]) -> Vec<(String, f64)> {
    fn walk(path: String, v: &serde_json::Value, out: &mut Vec<(String, f64)>) {
        match v {
            serde_json::Value::Number(n) => {
                if let Some(x) = n.as_f64() {
                    out.push((path, x));
                }
            }
            serde_json::Value::Bool(b) => out.push((path, f64::from(u8::from(*b)))),
            serde_json::Value::Object(m) => {
                for (k, v) in m {
                    walk(format!("{path}/{k}"), v, out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    if let serde_json::Value::Object(m) = v {
        for (k, v) in m.iter().filter(|(k, _)| !skip.contains(&k.as_str())) {
            walk(format!("{prefix}/{k}"), v, &mut out);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vals(pairs: &[(&str, f64)]) -> Vec<(String, f64)> {
        pairs.iter().map(|(t, v)| (t.to_string(), *v)).collect()
    }

    #[test]
    fn a_reopened_folder_continues_without_going_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::open(dir.path()).unwrap();
        for step in [10, 20, 30] {
            assert_eq!(w.write(step, &vals(&[("a", step as f64)])).unwrap(), 1);
        }
        // The same step again, or an earlier one, is dropped.
        assert_eq!(w.write(30, &vals(&[("a", -1.0)])).unwrap(), 0);
        drop(w);
        // A resumed process computes steps 20.. again: only what is after 30 is written; a tag
        // it had not written yet starts wherever it starts.
        let mut w = EventWriter::open(dir.path()).unwrap();
        assert_eq!(w.last_step("a"), Some(30));
        assert_eq!(w.max_step(), Some(30));
        assert_eq!(w.write(20, &vals(&[("a", 99.0), ("b", 1.0)])).unwrap(), 1);
        assert_eq!(w.write(40, &vals(&[("a", 40.0), ("b", 2.0)])).unwrap(), 2);
        let got: Vec<(String, i64, f32)> = read_dir(dir.path())
            .unwrap()
            .into_iter()
            .map(|s| (s.tag, s.step, s.value))
            .collect();
        assert_eq!(
            got,
            vec![
                ("a".into(), 10, 10.0),
                ("a".into(), 20, 20.0),
                ("a".into(), 30, 30.0),
                ("b".into(), 20, 1.0),
                ("a".into(), 40, 40.0),
                ("b".into(), 40, 2.0),
            ]
        );
    }

    #[test]
    fn a_file_cut_mid_record_is_read_up_to_the_cut_and_the_next_writer_goes_on() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::open(dir.path()).unwrap();
        w.write(1, &vals(&[("a", 1.0)])).unwrap();
        w.write(2, &vals(&[("a", 2.0)])).unwrap();
        let path = w.path().to_path_buf();
        drop(w);
        let len = fs::metadata(&path).unwrap().len();
        fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .unwrap()
            .set_len(len - 3)
            .unwrap();
        let mut w = EventWriter::open(dir.path()).unwrap();
        assert_eq!(w.last_step("a"), Some(1));
        w.write(2, &vals(&[("a", 2.5)])).unwrap();
        let steps: Vec<i64> = read_dir(dir.path())
            .unwrap()
            .iter()
            .map(|s| s.step)
            .collect();
        assert_eq!(steps, vec![1, 2]);
    }

    #[test]
    fn bad_tags_are_refused_and_write_nothing_and_non_finite_values_are_left_out() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::open(dir.path()).unwrap();
        for bad in ["", "a\nb"] {
            let e = w.write(1, &vals(&[("ok", 1.0), (bad, 1.0)])).unwrap_err();
            assert!(matches!(e, Error::Tag { .. }), "{e}");
        }
        assert_eq!(
            w.write(1, &vals(&[("x", f64::NAN), ("y", f64::INFINITY)]))
                .unwrap(),
            0
        );
        assert!(read_dir(dir.path()).unwrap().is_empty());
        assert_eq!(w.last_step("ok"), None);
    }

    #[test]
    fn a_corrupt_file_is_an_error_that_names_it() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::open(dir.path()).unwrap();
        w.write(1, &vals(&[("a", 1.0)])).unwrap();
        let path = w.path().to_path_buf();
        drop(w);
        let mut bytes = fs::read(&path).unwrap();
        let n = bytes.len();
        bytes[n - 5] ^= 0xff;
        durable::write_atomic(&path, &bytes).unwrap();
        let e = EventWriter::open(dir.path()).err().expect("corrupt");
        assert!(e.to_string().contains(&path.display().to_string()), "{e}");
        // Files that are not event files are not read.
        let other = tempfile::tempdir().unwrap();
        durable::write_atomic(&other.path().join("notes.txt"), b"hello").unwrap();
        assert!(read_dir(other.path()).unwrap().is_empty());
        assert!(read_dir(&other.path().join("missing")).unwrap().is_empty());
    }

    #[test]
    fn json_lines_become_tags() {
        let v = serde_json::json!({
            "kind": "update", "step": 500, "critic_loss": 0.5, "ok": true,
            "sl_box": {"success_sl": 0.25}, "note": "x", "list": [1, 2]
        });
        let mut got = scalars_from_json("learner", &v, &["kind", "step"]);
        got.sort_by(|a, b| a.0.cmp(&b.0));
        assert_eq!(
            got,
            vals(&[
                ("learner/critic_loss", 0.5),
                ("learner/ok", 1.0),
                ("learner/sl_box/success_sl", 0.25)
            ])
        );
    }
}
