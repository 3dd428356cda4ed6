//! The rollout movies: one per run of the report campaign, each flying the same three medium test
//! episodes (`docs/movies/`, drawn by `scripts/report-movies`).

use std::fmt::Write as _;

use super::runs::Loaded;

/// The campaign whose runs `docs/movies/` shows.
pub const MOVIES_CAMPAIGN: &str = "report";

/// The movie of `run` of [`MOVIES_CAMPAIGN`], relative to `docs/`.
pub fn movie_file(run: &str) -> String {
    format!("movies/{MOVIES_CAMPAIGN}-{run}.gif")
}

/// One rollout movie per run of the report campaign, the same three medium test episodes each.
pub(super) fn movies_section(md: &mut String, loaded: &[Loaded]) {
    let Some(l) = loaded.iter().find(|l| l.campaign.name == MOVIES_CAMPAIGN) else {
        return;
    };
    let runs: Vec<&str> = l
        .runs
        .iter()
        .filter(|(_, r)| r.is_some())
        .map(|(n, _)| n.as_str())
        .collect();
    if runs.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "## Rollout movies
"
    );
    let _ = writeln!(
        md,
        "Each policy of the report campaign (`results/{MOVIES_CAMPAIGN}/<run>/policy.safetensors`) \
         flying the same first three test episodes of medium, deterministic, true position, in \
         the current world: the workspace (obstacles light blue), the start (white), the goal \
         region (green), the path so far (orange) and the robot's disk at its end (a ring: white \
         in flight, green at the goal, red on a collision), a frame a step; the last frame of each \
         episode names its outcome and both straight-line verdicts (the box test, the physical \
         one). Drawn by `scripts/report-movies` (`hwr movie --policy P --level medium --count 3 \
         --width 360 --out F`).\n"
    );
    let _ = writeln!(md, "| run | movie |\n| --- | --- |");
    for run in runs {
        let _ = writeln!(md, "| `{run}` | ![{run}]({}) |", movie_file(run));
    }
    let _ = writeln!(md);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::campaign::Campaign;
    use crate::campaign::report::load;
    use std::path::Path;

    /// The movies the report shows are committed beside `docs/results.md`, one per committed run
    /// of the report campaign.
    #[test]
    fn every_movie_the_report_shows_is_committed() {
        let root = crate::in_checkout();
        let c = Campaign::load(&root.join("campaigns/report.toml"), Path::new("/r")).unwrap();
        let campaigns = [c];
        let loaded = load(&campaigns, &root.join("results")).unwrap();
        let mut md = String::new();
        movies_section(&mut md, &loaded);
        let shown: Vec<&str> = loaded[0]
            .runs
            .iter()
            .filter(|(_, r)| r.is_some())
            .map(|(n, _)| n.as_str())
            .collect();
        assert!(shown.len() >= 9, "{shown:?}");
        for run in shown {
            let file = movie_file(run);
            assert!(root.join("docs").join(&file).is_file(), "{file} is missing");
            assert!(md.contains(&format!("![{run}]({file})")), "{md}");
        }
    }
}
