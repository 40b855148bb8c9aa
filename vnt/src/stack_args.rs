//! Which stack a tool joins, and how: on this host over iceoryx2, or through the stack's
//! zenoh bridge from another machine.

use anyhow::Context as _;
use std::time::Duration;
use transport::Context;

/// Which stack, and how to reach it.
#[derive(clap::Args, Clone)]
pub struct StackArgs {
    /// Stack name (the manifest's `[stack] name`; the demo's is `demo`). Through a bridge
    /// with one stack alive, that one.
    #[arg(long, env = "VNT_STACK")]
    pub stack: Option<String>,
    /// Reach the stack through its zenoh bridge (e.g. tcp/192.168.1.20:7447) instead of
    /// shared memory on this host.
    #[arg(long)]
    pub connect: Option<String>,
    #[command(flatten)]
    pub tls: nodes::TlsArgs,
}

const DEFAULT_STACK: &str = "demo";

impl StackArgs {
    /// Joins the stack as node `role` (suffixed with this process id, so two tools never
    /// collide); returns the context and the stack name.
    pub fn join(&self, role: &str) -> anyhow::Result<(Context, String)> {
        let node = format!("{role}_{}", std::process::id());
        match &self.connect {
            None => {
                let stack = self.stack.clone().unwrap_or_else(|| DEFAULT_STACK.to_string());
                let ctx = Context::new(&transport::Backend::Iceoryx2, &stack, &node).with_context(|| format!("joining stack {stack} over iceoryx2"))?;
                Ok((ctx, stack))
            }
            Some(endpoint) => {
                probe_endpoint(endpoint, Duration::from_secs(5))?;
                let cfg = transport::ZenohConfig { tls: self.tls.config(), ..transport::ZenohConfig::client(&[endpoint]) };
                let backend = transport::Backend::Zenoh(cfg);
                let stack = match &self.stack {
                    Some(s) => s.clone(),
                    None => {
                        // The probe's own liveliness token names its stack: one no stack uses.
                        let own = format!("probe-{}", std::process::id());
                        let probe = Context::new(&backend, &own, &node)?;
                        let live: Vec<String> = probe.live_stacks(Duration::from_millis(800))?.into_iter().filter(|s| *s != own).collect();
                        match live.as_slice() {
                            [one] => one.clone(),
                            [] => DEFAULT_STACK.to_string(),
                            many => anyhow::bail!("--connect {endpoint}: stacks alive there: {}; pass --stack NAME", many.join(", ")),
                        }
                    }
                };
                let ctx = Context::new(&backend, &stack, &node).with_context(|| format!("joining stack {stack} at {endpoint}"))?;
                Ok((ctx, stack))
            }
        }
    }
}

/// Checks that a `tcp/` or `tls/` endpoint accepts connections within `timeout`; other
/// protocols are left to zenoh.
pub fn probe_endpoint(endpoint: &str, timeout: Duration) -> anyhow::Result<()> {
    use std::net::ToSocketAddrs;
    let Some(addr) = endpoint.strip_prefix("tcp/").or_else(|| endpoint.strip_prefix("tls/")) else { return Ok(()) };
    // zenoh endpoints may carry `#`-options after the address.
    let addr = addr.split('#').next().unwrap_or(addr);
    let targets: Vec<_> = addr.to_socket_addrs().with_context(|| format!("--connect {endpoint}: cannot resolve {addr}"))?.collect();
    let mut last = None;
    for t in &targets {
        match std::net::TcpStream::connect_timeout(t, timeout) {
            Ok(_) => return Ok(()),
            Err(e) => last = Some(e),
        }
    }
    match last {
        Some(e) => anyhow::bail!("--connect {endpoint}: cannot reach {addr} ({e}); is the robot's bridge listening there?"),
        None => anyhow::bail!("--connect {endpoint}: {addr} resolves to no address"),
    }
}
