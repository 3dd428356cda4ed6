//! A bare replay server process: `serve <config.toml>`. Prints `LISTENING <addr>` once it
//! accepts connections, serves until Ctrl-C. The crash tests kill it with SIGKILL; `hwr
//! replay-server` is the real command.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: serve <config.toml>")?;
    let cfg = replay_server::ReplayConfig::from_toml_file(std::path::Path::new(&path))?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&cfg.listen).await?;
        let server = replay_server::ReplayServer::new(cfg).await?;
        println!("LISTENING {}", listener.local_addr()?);
        let signal = transport::termination_signal()?;
        server
            .serve(
                listener.into(),
                &transport::ServerSecurity::insecure(),
                async {
                    signal.await;
                },
            )
            .await?;
        Ok(())
    })
}
