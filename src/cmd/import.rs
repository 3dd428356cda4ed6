//! `hwr import authors`: the report's authors' published networks in our file formats.

use clap::{Args, Subcommand};

#[derive(Args)]
pub struct ImportArgs {
    #[command(subcommand)]
    pub what: ImportWhat,
}

#[derive(Subcommand)]
pub enum ImportWhat {
    /// The authors' actors and CAE encoder (safetensors in Keras layouts, as exported from their
    /// TensorFlow checkpoints: `../shared/authors/`, a copy in `assets/authors/`) as our policy
    /// and CAE files.
    ///
    /// Every `<run>.actor.safetensors` in --from becomes `<run>.policy.safetensors` in --out
    /// (for `hwr evaluate --policy`), and `cae-encoder.safetensors` becomes an encoder-only CAE
    /// file of ours (for `[cae] weights`; it encodes, and refuses to decode). LICENCE.txt is
    /// copied along. Every file is read and checked before anything is written: a missing or
    /// mis-shaped tensor is an error naming it, and nothing is written.
    #[command(
        after_help = "Example:\n  hwr import authors --from ../shared/authors --out /tmp/authors\n  \
                      hwr evaluate --policy /tmp/authors/medium-ct.policy.safetensors \
                      --config configs/authors/medium-ct.toml --level medium --episodes 1000 \
                      --stale-position"
    )]
    Authors(AuthorsArgs),
}

#[derive(Args)]
pub struct AuthorsArgs {
    /// The folder of the authors' files (`*.actor.safetensors`, `cae-encoder.safetensors`).
    #[arg(long, value_name = "DIR")]
    pub from: std::path::PathBuf,
    /// Where our files go (created if missing; files of the same names are replaced).
    #[arg(long, value_name = "DIR")]
    pub out: std::path::PathBuf,
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ImportArgs) -> anyhow::Result<()> {
    let ImportWhat::Authors(args) = args.what;
    let imported = model::authors::import_folder(&args.from, &args.out)?;
    if args.json {
        return super::print_json(&serde_json::json!({ "imported": imported }));
    }
    for i in &imported {
        let step = i.step.map(|s| format!(", {s} updates")).unwrap_or_default();
        let source = i.source.as_deref().unwrap_or("?");
        println!(
            "{:<26} {:<7} {} (from {source}{step})",
            i.name,
            i.kind,
            i.to.display()
        );
    }
    Ok(())
}
