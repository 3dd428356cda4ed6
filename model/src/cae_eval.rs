//! What `hwr cae eval` measures: a CAE's reconstruction quality per source on held-out
//! workspaces ([`EVAL_SEED`]), whether it meets the goal on medium, and, against a reference
//! source, how well its latent tells each source apart from that one ([`separability`]).

use std::collections::BTreeMap;

use env::Grid;
use serde::Serialize;

use crate::cae::{self, Cae, EVAL_SEED, Metrics, Source};
use crate::error::Result;
use crate::separability::{Separability, separability};

/// The goal on held-out medium workspaces (issue 4).
pub const GOAL_PIXEL_ACCURACY: f64 = 0.97;
pub const GOAL_OBSTACLE_IOU: f64 = 0.80;
pub const GOAL: &str = "medium: pixel accuracy >= 0.97 and obstacle IoU >= 0.80";

/// The latent of each evaluated source against another draw of a reference source.
#[derive(Clone, Debug, Serialize)]
pub struct Against {
    pub source: String,
    /// Source name → the comparison.
    pub levels: BTreeMap<String, Separability>,
}

/// One evaluation of a CAE.
#[derive(Clone, Debug, Serialize)]
pub struct CaeReport {
    /// Source name → metrics.
    pub levels: BTreeMap<String, Metrics>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub against: Option<Against>,
    pub goal: &'static str,
    /// `None` when medium was not evaluated.
    pub goal_met_on_medium: Option<bool>,
    /// The held-out workspaces of each source, in the order given.
    #[serde(skip)]
    pub sets: Vec<(Source, Vec<Grid>)>,
}

/// Evaluates `cae` on `workspaces` held-out workspaces of each source, and against another
/// draw of `against`'s (so `against = medium` compares medium with medium, as a control).
/// Errors: no workspaces ([`crate::ModelError::EmptyBatch`]), fewer than 4 with `against`.
pub fn evaluate(
    cae: &Cae,
    sources: &[Source],
    workspaces: usize,
    against: Option<Source>,
) -> Result<CaeReport> {
    let mut levels = BTreeMap::new();
    let mut sets = Vec::new();
    for &source in sources {
        let grids = cae::workspaces(source, workspaces, EVAL_SEED);
        levels.insert(source.name().to_string(), cae::evaluate(cae, &grids)?);
        sets.push((source, grids));
    }
    let against = match against {
        None => None,
        Some(reference) => {
            let other = cae::workspaces(reference, workspaces, EVAL_SEED ^ 0x0a9a_1257);
            let mut by_source = BTreeMap::new();
            for (source, grids) in &sets {
                let s = separability(cae, grids, &other, EVAL_SEED)?;
                by_source.insert(source.name().to_string(), s);
            }
            Some(Against {
                source: reference.name().to_string(),
                levels: by_source,
            })
        }
    };
    let goal_met_on_medium = levels
        .get("medium")
        .map(|m| m.pixel_accuracy >= GOAL_PIXEL_ACCURACY && m.obstacle_iou >= GOAL_OBSTACLE_IOU);
    Ok(CaeReport {
        levels,
        against,
        goal: GOAL,
        goal_met_on_medium,
        sets,
    })
}

impl CaeReport {
    /// Up to `n` rows to draw (source name, workspace), taken from the sources in turn; row i
    /// shows workspace i of its source, so no two rows show the same workspace.
    pub fn render_rows(&self, n: usize) -> Vec<(&'static str, Grid)> {
        if self.sets.is_empty() {
            return Vec::new();
        }
        (0..n)
            .filter_map(|i| {
                let (source, grids) = &self.sets[i % self.sets.len()];
                grids.get(i).map(|g| (source.name(), *g))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ModelError;
    use env::Level;

    fn cae() -> Cae {
        Cae::new(1, [8, 8, 4, 4], crate::Device::Cpu)
    }

    #[test]
    fn reports_each_source_the_goal_and_the_comparison() {
        let cae = cae();
        let sources = [Source::Level(Level::Medium), Source::Level(Level::Easy)];
        let r = evaluate(&cae, &sources, 8, Some(Source::Level(Level::Medium))).unwrap();
        assert_eq!(
            r.levels.keys().collect::<Vec<_>>(),
            vec!["easy", "medium"],
            "one entry per source"
        );
        let medium = r.levels["medium"];
        assert_eq!(medium.workspaces, 8);
        // The same held-out set as `cae::evaluate` on EVAL_SEED gives.
        let again = cae::evaluate(
            &cae,
            &cae::workspaces(Source::Level(Level::Medium), 8, EVAL_SEED),
        )
        .unwrap();
        assert_eq!(medium, again);
        let met = medium.pixel_accuracy >= GOAL_PIXEL_ACCURACY
            && medium.obstacle_iou >= GOAL_OBSTACLE_IOU;
        assert_eq!(r.goal_met_on_medium, Some(met));
        let a = r.against.as_ref().unwrap();
        assert_eq!(a.source, "medium");
        assert_eq!(a.levels.len(), 2);
        let json = serde_json::to_value(&r).unwrap();
        assert!(json.get("sets").is_none(), "the grids stay out of the JSON");

        let rows = r.render_rows(5);
        let names: Vec<_> = rows.iter().map(|r| r.0).collect();
        assert_eq!(names, ["medium", "easy", "medium", "easy", "medium"]);
        assert_eq!(
            rows[2].1, r.sets[0].1[2],
            "row i is workspace i of its source"
        );
        assert_eq!(r.render_rows(20).len(), 8, "no more rows than workspaces");
    }

    #[test]
    fn without_medium_or_workspaces_it_says_so() {
        let cae = cae();
        let r = evaluate(&cae, &[Source::Level(Level::Hard)], 4, None).unwrap();
        assert_eq!(r.goal_met_on_medium, None);
        assert!(r.against.is_none());
        assert!(matches!(
            evaluate(&cae, &[Source::Level(Level::Hard)], 0, None),
            Err(ModelError::EmptyBatch)
        ));
        assert!(
            evaluate(&cae, &[], 4, None)
                .unwrap()
                .render_rows(3)
                .is_empty()
        );
    }
}
