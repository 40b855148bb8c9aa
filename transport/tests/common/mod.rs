//! Helpers shared by the transport's integration tests.

/// A TCP port nothing listens on at the moment of asking.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("free port")
}

/// A keyframe embedding's header as the patch encoder makes them (256 tokens of 32).
#[allow(dead_code)] // not every test binary sends keyframes
pub fn embedding(seq: u64) -> messages::KeyframeEmbeddingHeader {
    messages::KeyframeEmbeddingHeader {
        header: messages::Header { seq, ..Default::default() },
        frame_seq: seq,
        tokens: 256,
        dim: 32,
        encoder: messages::Name32::new("patch-cnn-v1"),
        ..Default::default()
    }
}
