//! iceoryx2 <-> zenoh bridge node. See `crate::bridge`.

use crate::bridge::Preview;
use crate::Common;
use clap::Parser;
use messages::DepthFrameHeader;
use std::time::Duration;
use transport::{Backend, Clock, Context, Message, PublisherOptions, ZenohConfig};

#[derive(Parser)]
#[command(about = "Forwards topics between the local iceoryx2 stack and zenoh")]
struct Args {
    #[command(flatten)]
    common: Common,
    /// zenoh endpoints to listen on (remote monitors connect here).
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    listen: Vec<String>,
    /// zenoh endpoints to connect to (another robot, a router).
    #[arg(long)]
    connect: Vec<String>,
    /// Topics forwarded from the stack to zenoh: NAME or NAME:TYPE (repeatable).
    #[arg(long, default_values_t = ["robot/pose".to_string(), "controller/episodes".to_string(), "planner/actions".to_string(), "planner/goal".to_string()])]
    out: Vec<String>,
    /// Topics accepted from zenoh into the stack (none by default: remote access is read-only).
    #[arg(long = "allow-in")]
    allow_in: Vec<String>,
    /// Another robot's topic, republished here: `STACK:TOPIC=LOCAL_TOPIC`, e.g.
    /// `robot2:perception/embeddings=perception/shared_embeddings` (shared experience). The
    /// other robot's bridge must forward TOPIC (`--out`).
    #[arg(long)]
    import: Vec<String>,
    /// Publish a down-sampled depth preview on `camera/depth/preview` at most this often (0: off).
    #[arg(long, default_value_t = 2.0)]
    preview_hz: f64,
    #[arg(long, default_value_t = 4)]
    preview_factor: usize,
}

type Pump = Box<dyn FnMut() -> anyhow::Result<usize>>;

fn pump<T: Message>(from: &Context, to: &Context, name: &'static str, ty: &str) -> anyhow::Result<Pump> {
    pump_as::<T>(from, to, name, name, ty)
}

/// Forwards `name` on `from` as `to_name` on `to`.
fn pump_as<T: Message>(from: &Context, to: &Context, name: &'static str, to_name: &'static str, ty: &str) -> anyhow::Result<Pump> {
    let sub = from.subscriber(crate::topic_of::<T>(name, ty))?;
    // Depth frames and embeddings need room for their payload.
    let mut publ = to.publisher(crate::topic_of::<T>(to_name, ty), PublisherOptions { max_payload: 1 << 22 })?;
    let mut rejects = crate::Throttle::new(format!("bridge: rejected on {name}"), 10, Duration::from_secs(2));
    let report = |lines: Vec<String>| lines.iter().for_each(|l| eprintln!("{l}"));
    let mut counted = 0u64;
    Ok(Box::new(move || {
        let mut n = 0;
        loop {
            match sub.try_recv() {
                Ok(Some(m)) => match publ.publish(m.header(), m.payload()) {
                    Ok(_) => n += 1,
                    // Too large for the other side's shared memory: dropped, never fatal.
                    Err(e @ transport::TransportError::PayloadTooLarge { .. }) => report(rejects.hit(|| format!("bridge: dropped a message on {name}: {e}"))),
                    Err(e) => return Err(e.into()),
                },
                Ok(None) => break,
                // A malformed message from the network is dropped, never forwarded, and never
                // stops the bridge.
                Err(e @ transport::TransportError::Decode { .. }) => {
                    let k = rejects.total + 1;
                    report(rejects.hit(|| format!("bridge: rejected message #{k} on {name}: {e}")));
                }
                Err(e) => return Err(e.into()),
            }
        }
        // Rejected by the transport before decoding: oversized, forged sequence numbers.
        let seen = sub.rejected();
        report(rejects.hits(seen.saturating_sub(counted), || {
            format!(
                "bridge: rejected on {name} by the transport: oversized (over {} bytes), failing its CRC, or with a forged sequence number ({seen} so far)",
                T::MAX_WIRE_BYTES
            )
        }));
        counted = counted.max(seen);
        report(rejects.flush());
        Ok(n)
    }))
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

/// The endpoints among `listen` that take plaintext connections from beyond this machine.
fn exposed_plaintext(listen: &[String]) -> Vec<&str> {
    listen
        .iter()
        .filter(|e| !e.starts_with("tls/"))
        .filter(|e| {
            let addr = e.split_once('/').map_or(e.as_str(), |(_, a)| a).split('#').next().unwrap_or_default();
            let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h).trim_matches(['[', ']']);
            !(host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback()))
        })
        .map(String::as_str)
        .collect()
}

fn run(a: Args) -> anyhow::Result<()> {
    for e in exposed_plaintext(&a.listen) {
        eprintln!("bridge: warning: {e} takes unencrypted, unauthenticated connections from the network; use tls/ endpoints (--tls-*) off a trusted link");
    }
    let local = a.common.context("bridge")?;
    // The bridge's own --tls-* (in `common`) secure its remote side.
    let outs: Vec<(&str, &str)> = a.out.iter().map(|s| crate::parse_topic(s)).collect::<anyhow::Result<_>>()?;
    let ins: Vec<(&str, &str)> = a.allow_in.iter().map(|s| crate::parse_topic(s)).collect::<anyhow::Result<_>>()?;
    // zenoh's access control enforces the allow list in the session itself: a peer cannot
    // publish anything else through the bridge, to it or to the bridge's other peers.
    let in_names: Vec<&str> = ins.iter().map(|(n, _)| *n).collect();
    let z = ZenohConfig {
        mode: "peer".into(),
        listen: a.listen.clone(),
        connect: a.connect.clone(),
        tls: a.common.tls.config(),
        accept_puts: Some(transport::acl_put_keys(&a.common.stack, &in_names)),
        shared_memory: !a.common.no_zenoh_shm,
    };
    let remote = Context::new(&Backend::Zenoh(z.clone()), &a.common.stack, "bridge")?;
    let mut pumps = vec![];
    for (name, _) in &ins {
        if outs.iter().any(|(o, _)| o == name) {
            anyhow::bail!("topic {name} is both forwarded out and allowed in: it would echo forever");
        }
    }
    for &(name, ty) in &outs {
        pumps.push(crate::dispatch!(ty, pump(&local, &remote, name, ty))?);
    }
    for &(name, ty) in &ins {
        pumps.push(crate::dispatch!(ty, pump(&remote, &local, name, ty))?);
    }
    // One zenoh session per robot imported from: its keys live under its own stack name.
    let mut others: Vec<Context> = vec![];
    for spec in &a.import {
        let (stack, rest) = spec.split_once(':').ok_or_else(|| anyhow::anyhow!("--import {spec}: expected STACK:TOPIC=LOCAL_TOPIC"))?;
        let (from, to) = rest.split_once('=').ok_or_else(|| anyhow::anyhow!("--import {spec}: expected STACK:TOPIC=LOCAL_TOPIC"))?;
        anyhow::ensure!(stack != a.common.stack, "--import {spec}: {stack} is this stack; use --allow-in");
        let (from, ty) = crate::parse_topic(from)?;
        let (to, to_ty) = crate::parse_topic(to)?;
        anyhow::ensure!(ty == to_ty, "--import {spec}: {from} carries {ty} but {to} carries {to_ty}");
        anyhow::ensure!(!outs.iter().any(|(o, _)| *o == to), "--import {spec}: {to} is also forwarded out: it would echo");
        let ctx = Context::new(
            &Backend::Zenoh(ZenohConfig { listen: vec![], accept_puts: Some(transport::acl_put_keys(stack, &[from])), ..z.clone() }),
            stack,
            "bridge-import",
        )?;
        pumps.push(crate::dispatch!(ty, pump_as(&ctx, &local, from, to, ty))?);
        others.push(ctx);
    }
    let mut preview = (a.preview_hz > 0.0).then(|| Preview::new(a.preview_factor, a.preview_hz));
    let depth = match preview {
        Some(_) => Some(local.subscriber::<DepthFrameHeader>(a.common.topic(messages::topics::DEPTH)?)?),
        None => None,
    };
    let mut preview_pub = remote.publisher(messages::Topic::<DepthFrameHeader>::stream("camera/depth/preview"), PublisherOptions { max_payload: 1 << 20 })?;
    let clock = Clock::Wall;
    // Remote monitors see the local iceoryx2 nodes as zenoh liveliness tokens.
    let mut presence: std::collections::BTreeMap<String, transport::Presence> = Default::default();
    let mut last_presence = std::time::Instant::now() - Duration::from_secs(10);
    eprintln!("bridge: stack {} -> zenoh {:?}: out {:?}, in {:?}, import {:?}", a.common.stack, a.listen, a.out, a.allow_in, a.import);
    loop {
        // zenoh arrivals cannot wake the iceoryx2 wait set: bound the wait.
        local.wait(Duration::from_millis(20))?;
        for p in pumps.iter_mut() {
            p()?;
        }
        if last_presence.elapsed() >= Duration::from_secs(1) {
            last_presence = std::time::Instant::now();
            let alive: std::collections::BTreeSet<String> = transport::alive_nodes(&a.common.stack)?.into_iter().collect();
            presence.retain(|n, _| alive.contains(n));
            for n in alive {
                if let std::collections::btree_map::Entry::Vacant(slot) = presence.entry(n) {
                    if let Some(p) = remote.declare_presence(slot.key())? {
                        slot.insert(p);
                    }
                }
            }
        }
        if let (Some(pv), Some(sub)) = (preview.as_mut(), depth.as_ref()) {
            if let Some(m) = sub.latest()? {
                if let Some((h, d)) = pv.offer(m.header(), m.payload(), clock.now_ns()) {
                    preview_pub.publish(&h, &d)?;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn plaintext_listeners_beyond_loopback_are_the_exposed_ones() {
        let l: Vec<String> = [
            "tcp/127.0.0.1:7447",
            "tcp/[::1]:7447",
            "tcp/localhost:1",
            "tls/0.0.0.0:7448",
            "tcp/0.0.0.0:7447",
            "udp/192.168.1.2:7447#iface=eth0",
            "tcp/[::]:9",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        assert_eq!(super::exposed_plaintext(&l), ["tcp/0.0.0.0:7447", "udp/192.168.1.2:7447#iface=eth0", "tcp/[::]:9"]);
    }
}
