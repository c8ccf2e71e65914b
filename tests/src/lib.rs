//! Cross-crate end-to-end tests of osvp live in `tests/`; this library holds what they share.

/// A `tcp/127.0.0.1:PORT` endpoint on a port that was free a moment ago (bound to port 0 and
/// released), so parallel tests never share a router.
pub fn free_loopback_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port");
    format!("tcp/127.0.0.1:{port}")
}
