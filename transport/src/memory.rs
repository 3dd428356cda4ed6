//! The in-memory transport: whole-system tests run every service in one process, each
//! connection a `tokio::io::duplex` pair.
//!
//! [`in_memory`] makes a linked [`InMemoryListener`] (give it to [`serve`](crate::serve) as
//! [`Listen::InMemory`](crate::Listen::InMemory)) and [`InMemoryConnector`] (clone it freely;
//! give it to [`connect`](crate::connect) as [`Target::InMemory`](crate::Target::InMemory)).
//! Each connection the client opens makes a new duplex pair and hands the server's end to the
//! listener. Everything above the byte stream, TLS and the token included, is the same as on TCP.

use std::fmt;

use tokio::io::DuplexStream;
use tokio::sync::mpsc;

/// Bytes buffered in each direction of one in-memory connection.
pub const DUPLEX_BUFFER: usize = 256 * 1024;

/// Connections not yet accepted by the server, at most.
const BACKLOG: usize = 64;

/// Makes a linked listener and connector.
pub fn in_memory() -> (InMemoryListener, InMemoryConnector) {
    let (tx, rx) = mpsc::channel(BACKLOG);
    (InMemoryListener { rx }, InMemoryConnector { tx })
}

/// The server's side of [`in_memory`]: a stream of accepted connections.
pub struct InMemoryListener {
    pub(crate) rx: mpsc::Receiver<DuplexStream>,
}

impl fmt::Debug for InMemoryListener {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("InMemoryListener")
    }
}

/// The client's side of [`in_memory`]. Cheap to clone; every clone reaches the same listener.
#[derive(Clone)]
pub struct InMemoryConnector {
    tx: mpsc::Sender<DuplexStream>,
}

impl fmt::Debug for InMemoryConnector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("InMemoryConnector")
    }
}

/// The in-memory server was dropped (its listener is gone).
#[derive(Debug, Clone, Copy, thiserror::Error)]
#[error("the in-memory server is gone")]
pub struct InMemoryClosed;

impl InMemoryConnector {
    /// Opens one connection: the client's end of a fresh duplex pair.
    pub async fn open(&self) -> Result<DuplexStream, InMemoryClosed> {
        let (client, server) = tokio::io::duplex(DUPLEX_BUFFER);
        self.tx.send(server).await.map_err(|_| InMemoryClosed)?;
        Ok(client)
    }

    /// Whether the listener has been dropped.
    pub fn is_closed(&self) -> bool {
        self.tx.is_closed()
    }
}
