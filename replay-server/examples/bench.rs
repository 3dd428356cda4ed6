//! The replay benchmark without the `hwr` binary (and without libtorch in the process):
//! `cargo run --release -p replay-server --example bench [-- --window N --rounds N --streams N]`.
//! Prints the report as JSON.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut o = replay_server::bench::BenchOptions::default();
    let args: Vec<String> = std::env::args().skip(1).collect();
    for pair in args.chunks(2) {
        let v = pair.get(1).ok_or("every flag takes a value")?;
        match pair[0].as_str() {
            "--window" => o.window = v.parse()?,
            "--rounds" => o.rounds = v.parse()?,
            "--streams" => o.streams = v.parse()?,
            "--episode" => o.episode = v.parse()?,
            "--transitions" => o.transitions = v.parse()?,
            "--wal-dir" => o.wal_dir = Some(v.into()),
            other => return Err(format!("unknown flag {other}").into()),
        }
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let report = rt.block_on(replay_server::bench::run(o))?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
