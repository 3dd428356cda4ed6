//! Reading the result files the sections show that no campaign writes (`results/sb3-her/`,
//! `results/imitate/`, `results/cae/`, `results/authors-networks/`): one folder's JSON files, and
//! one file parsed, with errors that name the file and the tool that should have written it.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use crate::campaign::CampaignError;

/// The `.json` files directly in `dir`, sorted; none if `dir` is missing (the results are
/// optional: a fresh clone without them still reports).
pub fn json_files(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json") && p.is_file())
        .collect();
    files.sort();
    files
}

/// The folders directly in `dir`, sorted; none if `dir` is missing.
pub fn subdirs(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    dirs
}

/// `path` parsed as `T`; `writer` names what writes such files (`hwr imitate`, …), for the error
/// when it is not one.
pub fn read_json<T: DeserializeOwned>(path: &Path, writer: &str) -> Result<T, CampaignError> {
    let text = std::fs::read_to_string(path).map_err(|source| CampaignError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| CampaignError::Invalid {
        path: path.to_path_buf(),
        message: format!("not {writer} output: {e}"),
    })
}

/// The file's name without its extension, as a label.
pub fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[allow(clippy::disallowed_methods)]
    #[test]
    fn lists_sorted_json_files_and_names_the_writer_of_a_bad_one() {
        let dir = tempfile::tempdir().unwrap();
        assert!(json_files(&dir.path().join("missing")).is_empty());
        std::fs::write(dir.path().join("b.json"), "{\"x\": 1}").unwrap();
        std::fs::write(dir.path().join("a.json"), "not json").unwrap();
        std::fs::write(dir.path().join("c.txt"), "{}").unwrap();
        std::fs::create_dir(dir.path().join("d.json")).unwrap();
        let files = json_files(dir.path());
        let names: Vec<String> = files.iter().map(|p| stem(p)).collect();
        assert_eq!(names, ["a", "b"]);
        let v: serde_json::Value = read_json(&files[1], "`x`").unwrap();
        assert_eq!(v["x"], 1);
        let err = read_json::<serde_json::Value>(&files[0], "`hwr x`").unwrap_err();
        assert!(err.to_string().contains("not `hwr x` output"), "{err}");
        assert!(read_json::<serde_json::Value>(&dir.path().join("none.json"), "`x`").is_err());
        std::fs::create_dir(dir.path().join("run")).unwrap();
        std::fs::write(dir.path().join("run/r.json"), "{}").unwrap();
        assert_eq!(
            subdirs(dir.path()),
            [dir.path().join("d.json"), dir.path().join("run")]
        );
    }
}
