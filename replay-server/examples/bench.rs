//! The replay benchmark without the `hwr` binary (and without libtorch in the process):
//! `cargo run --release -p replay-server --example bench`. Prints the report as JSON.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let report = rt.block_on(replay_server::bench::run(Default::default()))?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
