//! The runs as the sections read them: each campaign's committed results ([`load`] →
//! [`Loaded`]), which kind of run one is (its relabeling and training level), its result on a
//! level with both straight-line splits ([`Split`]), its settings in words where they are not
//! the report's, and how the sections print numbers (percentages, mean ± 95% interval).

use std::path::Path;

use env::Level;

use super::paper::MEDIUM_STRATEGIES;
use crate::campaign::results::{self, RunResult};
use crate::campaign::stats::MeanCi;
use crate::campaign::{Campaign, CampaignError};

/// The straight-line split of one level result: (feasible fraction, success on SL episodes,
/// success on the others).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Split {
    pub feasible: f64,
    pub sl: Option<f64>,
    pub no_sl: Option<f64>,
}

impl From<&actor::evaluate::SlSplit> for Split {
    fn from(s: &actor::evaluate::SlSplit) -> Split {
        Split {
            feasible: s.feasible,
            sl: s.success_sl,
            no_sl: s.success_no_sl,
        }
    }
}

/// The box-test split (the report's).
pub fn box_split(l: &actor::LevelResult) -> Split {
    Split::from(&l.sl_box)
}

/// The physical split (the straight line under the collision rule).
pub fn physical_split(l: &actor::LevelResult) -> Option<Split> {
    Some(Split::from(&l.sl_physical))
}

/// A run's relabeling (the strategy, `+prefill` when pre-filled) and training level, from its
/// config.
pub(super) fn kind(r: &RunResult) -> (String, Level) {
    (
        r.config.actor.relabeling_label(),
        r.config.world.train_level,
    )
}

/// The runs of `runs` trained on `level`, in their order.
pub(super) fn trained_on<'a>(runs: &[&'a RunResult], level: Level) -> Vec<&'a RunResult> {
    runs.iter()
        .copied()
        .filter(|r| kind(r).1 == level)
        .collect()
}

/// The runs of `runs` trained on medium workspaces from either generator: ours (`medium`) or
/// the authors' overlap one (`train`, configs/authors/*), in their order. The sections' Tables
/// I–III and Fig. 7 show these.
pub(super) fn on_medium_workspaces<'a>(runs: &[&'a RunResult]) -> Vec<&'a RunResult> {
    runs.iter()
        .copied()
        .filter(|r| matches!(kind(r).1, Level::Medium | Level::Train))
        .collect()
}

/// The relabelings among `runs`: the report's five (those present) in the report's order, then
/// ours in the order they first appear.
pub(super) fn medium_order(runs: &[&RunResult]) -> Vec<String> {
    let mut out: Vec<String> = MEDIUM_STRATEGIES
        .iter()
        .filter(|s| runs.iter().any(|r| kind(r).0 == **s))
        .map(|s| s.to_string())
        .collect();
    for r in runs {
        let k = kind(r).0;
        if !out.contains(&k) {
            out.push(k);
        }
    }
    out
}

pub(super) fn level_of(r: &RunResult, level: Level) -> Option<&actor::LevelResult> {
    r.evaluation.levels.iter().find(|l| l.level == level)
}

pub(super) fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{:.1}", 100.0 * v))
}

pub(super) fn pct0(v: f64) -> String {
    format!("{v:.0}")
}

pub(super) fn ci(m: Option<MeanCi>) -> String {
    match m {
        None => "–".into(),
        Some(m) => match m.half_width {
            Some(h) => format!("{:.1} ± {:.1}", 100.0 * m.mean, 100.0 * h),
            None => format!("{:.1}", 100.0 * m.mean),
        },
    }
}

/// A campaign with what `results/` holds of it.
pub struct Loaded<'a> {
    pub campaign: &'a Campaign,
    /// In the campaign's order; `None` for runs not in `results/` yet.
    pub runs: Vec<(String, Option<RunResult>)>,
}

/// Reads the committed results of `campaigns` under `results_root`.
pub fn load<'a>(
    campaigns: &'a [Campaign],
    results_root: &Path,
) -> Result<Vec<Loaded<'a>>, CampaignError> {
    campaigns
        .iter()
        .map(|c| {
            let runs = c
                .runs
                .iter()
                .map(|r| {
                    let dir = results::run_results_dir(results_root, &c.name, &r.name);
                    let res = if dir.join(results::SUMMARY).is_file() {
                        Some(results::read(&dir)?)
                    } else {
                        None
                    };
                    Ok((r.name.clone(), res))
                })
                .collect::<Result<Vec<_>, CampaignError>>()?;
            Ok(Loaded { campaign: c, runs })
        })
        .collect()
}

/// The relabelings of `runs` whose runs do not all share one [`settings`], each with the
/// settings its runs differ in (`none`: … against …), in the order first met.
pub(super) fn mixed_settings(runs: &[&RunResult]) -> Vec<String> {
    let mut seen: Vec<(String, Vec<String>)> = Vec::new();
    for r in runs {
        let (s, how) = (kind(r).0, settings(r));
        match seen.iter_mut().find(|(k, _)| *k == s) {
            Some((_, hows)) if !hows.contains(&how) => hows.push(how),
            Some(_) => {}
            None => seen.push((s, vec![how])),
        }
    }
    seen.into_iter()
        .filter(|(_, hows)| hows.len() > 1)
        .map(|(s, hows)| format!("`{s}`: {}", hows.join(" against ")))
        .collect()
}

/// The settings that tell two groups of runs of one relabeling apart in the report's prose.
pub(super) fn settings(r: &RunResult) -> String {
    setting_parts(r).join(", ")
}

/// [`settings`], one setting a part: the budget, the networks, γ and the learning rates always;
/// then each setting where the run's differs from the default.
pub(super) fn setting_parts(r: &RunResult) -> Vec<String> {
    let c = &r.config;
    let (d, w) = (model::DdpgConfig::default(), actor::WorldConfig::default());
    let hidden: Vec<String> = c.ddpg.hidden.iter().map(|h| h.to_string()).collect();
    let mut o = vec![
        format!("{}k updates", c.learner.total_updates / 1000),
        format!("networks {}", hidden.join("-")),
        format!("gamma {}", c.ddpg.gamma),
        format!(
            "actor/critic lr {:e}/{:e}",
            c.ddpg.actor_lr, c.ddpg.critic_lr
        ),
    ];
    if c.world.rays > 0 {
        o.push(format!("{} range readings", c.world.rays));
    }
    // The report's (and the default) training buffer goes unsaid.
    if c.world.buffer_size != w.buffer_size {
        o.push(format!("{} training workspaces", c.world.buffer_size));
    }
    // So do the default optimiser's gradient clipping and weight decay.
    if c.ddpg.max_grad_norm != d.max_grad_norm {
        o.push(match c.ddpg.max_grad_norm {
            Some(m) => format!("gradient clipped to norm {m:e}"),
            None => "no gradient clipping".into(),
        });
    }
    if c.ddpg.weight_decay != d.weight_decay {
        o.push(format!("weight decay {}", c.ddpg.weight_decay));
    }
    match c.ddpg.action_norm {
        model::ActionNorm::Row => {}
        model::ActionNorm::Batch => {
            o.push("actions normalised over the batch in the update".into())
        }
        model::ActionNorm::BatchTarget => o.push("target actions normalised over the batch".into()),
        model::ActionNorm::BatchPolicy => o.push("policy actions normalised over the batch".into()),
    }
    if c.actor.terminal_timeouts {
        o.push("time-outs stored as terminal".into());
    }
    o.extend(authors_settings(c));
    o
}

/// The settings of the authors' training (issue 31, `configs/authors/*`) where a run has them
/// instead of ours, in words: none for a run of ours.
fn authors_settings(c: &system::ExperimentConfig) -> Vec<String> {
    let (d, cae) = (
        model::DdpgConfig::default(),
        system::config::CaeSection::default(),
    );
    let mut o: Vec<String> = Vec::new();
    if !c.world.unit_steps {
        o.push("raw steps".into());
    }
    match c.actor.noise {
        actor::config::NoiseMode::Gaussian => {}
        actor::config::NoiseMode::Clip => o.push("noise clipped per component".into()),
    }
    match c.actor.warmup {
        actor::config::WarmupActions::Unit => {}
        actor::config::WarmupActions::Box => o.push("box warm-up".into()),
    }
    if c.ddpg.huber_delta != d.huber_delta {
        o.push(format!("Huber δ {}", c.ddpg.huber_delta));
    }
    if c.ddpg.adam_eps != d.adam_eps {
        o.push(format!("Adam ε {:e}", c.ddpg.adam_eps));
    }
    match c.ddpg.init {
        model::Init::Uniform => {}
        model::Init::Keras => o.push("Keras initialisation".into()),
    }
    for change in &c.ddpg.lr_schedule {
        let rates: Vec<String> = [("actor", change.actor_lr), ("critic", change.critic_lr)]
            .into_iter()
            .filter_map(|(net, lr)| lr.map(|lr| format!("{net} lr {lr:e}")))
            .collect();
        o.push(format!(
            "{} after {}k",
            rates.join(" and "),
            change.at / 1000
        ));
    }
    if c.ddpg.precision != d.precision {
        o.push(format!("precision {:?}", c.ddpg.precision).to_lowercase());
    }
    if c.cae.weights != cae.weights {
        o.push(format!("CAE `{}`", c.cae.weights.display()));
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::campaign::report::tests::run;

    #[test]
    fn settings_name_a_training_buffer_other_than_the_reports() {
        let mut r = run("ct", 0, 0.5);
        assert!(
            !settings(&r).contains("training workspaces"),
            "{}",
            settings(&r)
        );
        r.config.world.buffer_size = 10_000;
        assert!(
            settings(&r).ends_with(", 10000 training workspaces"),
            "{}",
            settings(&r)
        );
    }

    #[test]
    fn settings_name_an_optimiser_other_than_the_default() {
        let mut r = run("none", 0, 0.1);
        assert!(!settings(&r).contains("gradient"), "{}", settings(&r));
        assert!(!settings(&r).contains("weight decay"), "{}", settings(&r));
        // Each change, in turn, and how the settings end after it.
        type Step = (fn(&mut RunResult), &'static str);
        let steps: [Step; 4] = [
            (
                |r| {
                    r.config.ddpg.max_grad_norm = Some(1e9);
                    r.config.ddpg.weight_decay = 0.0;
                },
                ", gradient clipped to norm 1e9, weight decay 0",
            ),
            (
                |r| r.config.ddpg.max_grad_norm = None,
                ", no gradient clipping, weight decay 0",
            ),
            (
                |r| r.config.ddpg.action_norm = model::ActionNorm::Batch,
                ", actions normalised over the batch in the update",
            ),
            (
                |r| r.config.actor.terminal_timeouts = true,
                ", time-outs stored as terminal",
            ),
        ];
        for (change, ending) in steps {
            change(&mut r);
            assert!(settings(&r).ends_with(ending), "{}", settings(&r));
        }
    }

    /// A run of the authors' settings (`configs/authors/*`) says each of them; one of ours none.
    #[test]
    fn settings_name_each_of_the_authors_training_settings() {
        let mut r = run("none", 0, 0.1);
        assert_eq!(setting_parts(&r).len(), 4, "{}", settings(&r));
        let c = &mut r.config;
        c.world.unit_steps = false;
        c.actor.noise = actor::config::NoiseMode::Clip;
        c.actor.warmup = actor::config::WarmupActions::Box;
        c.ddpg.huber_delta = 10.0;
        c.ddpg.adam_eps = 1e-7;
        c.ddpg.init = model::Init::Keras;
        c.ddpg.lr_schedule = vec![model::LrChange {
            at: 310_000,
            actor_lr: Some(1e-5),
            critic_lr: None,
        }];
        c.ddpg.precision = model::Precision::F32;
        c.cae.weights = "assets/authors-cae.safetensors".into();
        assert_eq!(
            setting_parts(&r)[4..],
            [
                "raw steps",
                "noise clipped per component",
                "box warm-up",
                "Huber δ 10",
                "Adam ε 1e-7",
                "Keras initialisation",
                "actor lr 1e-5 after 310k",
                "precision f32",
                "CAE `assets/authors-cae.safetensors`",
            ]
        );
    }
}
