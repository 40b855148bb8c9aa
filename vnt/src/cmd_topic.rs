//! `vnt topic list|echo|hz` and `vnt node list`: a running stack seen from a terminal, on
//! this host over iceoryx2 or from another machine through the stack's zenoh bridge.

use crate::stack_args::StackArgs;
use anyhow::Context as _;
use nodes::introspect::{message_json, RateMeter};
use std::time::{Duration, Instant};
use transport::{Context, Message};

#[derive(clap::Subcommand)]
pub enum TopicCmd {
    /// The stack's topics with their types (over zenoh: those heard within --seconds).
    List {
        #[command(flatten)]
        at: StackArgs,
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
    /// Prints messages of TOPIC as JSON, one per line.
    Echo {
        /// A topic name, or NAME:TYPE for a topic of no standard type.
        topic: String,
        #[command(flatten)]
        at: StackArgs,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        /// Give up after this many seconds without the --count messages (an error).
        #[arg(long, default_value_t = 30.0)]
        timeout: f64,
        /// Every payload value instead of its length and range.
        #[arg(long)]
        full: bool,
    },
    /// Publishes a message given as JSON (fields of `vnt topic echo`'s form; those left out
    /// take their defaults) COUNT times at RATE Hz. Copy i carries `header.seq` = i and the
    /// time it is sent as its stamp.
    Pub {
        topic: String,
        /// e.g. '{"goal_id": 7, "position_m": [1.0, 2.0]}'
        json: String,
        #[command(flatten)]
        at: StackArgs,
        #[arg(long, default_value_t = 1)]
        count: u64,
        #[arg(long, default_value_t = 10.0)]
        rate: f64,
        /// Seconds between joining and the first message: zenoh drops a message that has no
        /// route yet, and a new session needs a moment to learn its subscribers.
        #[arg(long, default_value_t = 1.0)]
        wait_s: f64,
    },
    /// Prints the arrival rate of TOPIC once a second.
    Hz {
        topic: String,
        #[command(flatten)]
        at: StackArgs,
        /// Messages the rate is averaged over.
        #[arg(long, default_value_t = 100)]
        window: usize,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        seconds: Option<f64>,
    },
}

/// `vnt node list`: the stack's live nodes (iceoryx2's registry, or zenoh liveliness
/// tokens through a bridge).
#[derive(clap::Parser)]
#[command(name = "vnt node list")]
pub struct NodeListArgs {
    #[command(flatten)]
    at: StackArgs,
}

pub fn topic(c: TopicCmd) -> anyhow::Result<()> {
    match c {
        TopicCmd::List { at, seconds } => {
            let (ctx, stack) = at.join("topic_list")?;
            let topics = ctx.topics(Duration::from_secs_f64(seconds.max(0.0)))?;
            if topics.is_empty() {
                eprintln!("topic list: stack `{stack}` has no topics{}", if at.connect.is_some() { " heard through the bridge" } else { " on this host" });
            }
            for t in topics {
                let qos = t.qos.map(|q| format!("{q:?}")).unwrap_or_else(|| "-".into());
                let extra = match t.heard {
                    Some(n) => format!("{n} heard"),
                    None => format!("{} nodes", t.nodes),
                };
                println!("{:32} {:18} {:8} {extra}", t.name, t.type_name.unwrap_or("?"), qos);
            }
            Ok(())
        }
        TopicCmd::Echo { topic, at, count, timeout, full } => {
            let (ctx, stack) = at.join("topic_echo")?;
            let (name, ty) = resolve(&ctx, &stack, &topic)?;
            nodes::dispatch!(ty, echo(&ctx, name, ty, count, Duration::from_secs_f64(timeout.max(0.0)), full))
        }
        TopicCmd::Pub { topic, json, at, count, rate, wait_s } => {
            let (ctx, stack) = at.join("topic_pub")?;
            let (name, ty) = resolve(&ctx, &stack, &topic)?;
            let given: serde_json::Value = serde_json::from_str(&json).with_context(|| format!("topic pub {name}: the message is not JSON: {json}"))?;
            anyhow::ensure!(rate > 0.0 && rate.is_finite(), "--rate must be > 0, got {rate}");
            nodes::dispatch!(ty, publish(&ctx, name, ty, &given, count, rate, wait_s))
        }
        TopicCmd::Hz { topic, at, window, seconds } => {
            let (ctx, stack) = at.join("topic_hz")?;
            let (name, ty) = resolve(&ctx, &stack, &topic)?;
            nodes::dispatch!(ty, hz(&ctx, name, ty, window, seconds))
        }
    }
}

pub fn node_list(args: Vec<std::ffi::OsString>) -> anyhow::Result<()> {
    let at = <NodeListArgs as clap::Parser>::parse_from(args).at;
    let (ctx, stack) = at.join("node_list")?;
    let me = ctx.node().to_string();
    let nodes: Vec<String> = ctx.live_nodes(Duration::from_millis(800))?.into_iter().filter(|n| *n != me).collect();
    if nodes.is_empty() {
        eprintln!("node list: no live node in stack `{stack}`");
    }
    for n in nodes {
        println!("{n}");
    }
    Ok(())
}

/// A topic's name and type: a standard topic's, `NAME:TYPE` as given, or the type the
/// stack's own listing reports.
fn resolve(ctx: &Context, stack: &str, spec: &str) -> anyhow::Result<(&'static str, &'static str)> {
    if let Ok(t) = nodes::parse_topic(spec) {
        return Ok(t);
    }
    let listed = ctx.topics(Duration::from_secs(1))?;
    match listed.iter().find(|t| t.name == spec) {
        Some(t) => {
            let ty = t.type_name.with_context(|| format!("topic {spec} in stack {stack} carries a type this build does not know"))?;
            Ok((Box::leak(spec.to_string().into_boxed_str()), ty))
        }
        None => {
            let names: Vec<&str> = listed.iter().map(|t| t.name.as_str()).collect();
            let names = if names.is_empty() { "none".to_string() } else { names.join(", ") };
            anyhow::bail!("topic {spec}: not a standard topic and not found in stack `{stack}` (its topics: {names}); or name its type as {spec}:TYPE")
        }
    }
}

fn echo<T: Message + serde::Serialize>(ctx: &Context, name: &'static str, ty: &str, count: Option<u64>, timeout: Duration, full: bool) -> anyhow::Result<()> {
    let sub = ctx.subscriber::<T>(nodes::topic_of(name, ty))?;
    let mut seen = 0u64;
    let mut last = Instant::now();
    while count.is_none_or(|c| seen < c) {
        match ctx.wait(Duration::from_millis(200)) {
            Err(transport::TransportError::Terminated) => return Ok(()),
            r => {
                r?;
            }
        }
        while let Some(m) = sub.try_recv()? {
            println!("{}", message_json(m.header(), m.payload(), full));
            seen += 1;
            last = Instant::now();
            if count.is_some_and(|c| seen >= c) {
                return Ok(());
            }
        }
        if count.is_some() && last.elapsed() >= timeout {
            anyhow::bail!("topic {name}: {seen} of {} messages within {:.0} s", count.unwrap_or(0), timeout.as_secs_f64());
        }
    }
    Ok(())
}

/// `over` with every field `given` names replaced, recursively.
fn merge(over: &mut serde_json::Value, given: &serde_json::Value) {
    match (over, given) {
        (serde_json::Value::Object(o), serde_json::Value::Object(g)) => {
            for (k, v) in g {
                merge(o.entry(k.clone()).or_insert(serde_json::Value::Null), v);
            }
        }
        (o, g) => *o = g.clone(),
    }
}

fn publish<T: Message + serde::Serialize + serde::de::DeserializeOwned>(
    ctx: &Context,
    name: &'static str,
    ty: &str,
    given: &serde_json::Value,
    count: u64,
    rate: f64,
    wait_s: f64,
) -> anyhow::Result<()> {
    let mut v = serde_json::to_value(T::default())?;
    merge(&mut v, given);
    anyhow::ensure!(v.get("header").is_some_and(|h| h.is_object()), "topic pub: {ty} has no header");
    let _: T = serde_json::from_value(v.clone()).with_context(|| format!("topic pub {name}: not a {ty}: {given}"))?;
    let mut p = ctx.publisher(nodes::topic_of::<T>(name, ty), transport::PublisherOptions::default())?;
    ctx.sleep(Duration::from_secs_f64(wait_s.max(0.0)))?;
    let period = Duration::from_secs_f64(1.0 / rate);
    let t0 = Instant::now();
    for i in 1..=count {
        v["header"]["seq"] = i.into();
        v["header"]["stamp_ns"] = transport::Clock::Wall.now_ns().into();
        let m: T = serde_json::from_value(v.clone())?;
        p.publish(&m, &[])?;
        let next = period.mul_f64(i as f64);
        if let Some(d) = next.checked_sub(t0.elapsed()) {
            ctx.sleep(d)?;
        }
    }
    eprintln!("topic pub {name}: {count} messages in {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}

fn hz<T: Message>(ctx: &Context, name: &'static str, ty: &str, window: usize, seconds: Option<f64>) -> anyhow::Result<()> {
    let sub = ctx.subscriber::<T>(nodes::topic_of(name, ty))?;
    let mut meter = RateMeter::new(window);
    let t0 = Instant::now();
    let mut tick = Instant::now();
    loop {
        if seconds.is_some_and(|s| t0.elapsed().as_secs_f64() >= s) {
            return Ok(());
        }
        match ctx.wait(Duration::from_millis(100)) {
            Err(transport::TransportError::Terminated) => return Ok(()),
            r => {
                r?;
            }
        }
        while sub.try_recv()?.is_some() {
            meter.see(t0.elapsed().as_secs_f64());
        }
        if tick.elapsed() >= Duration::from_secs(1) {
            tick = Instant::now();
            match meter.rate() {
                Some(r) => println!(
                    "{name}: average rate {:.3} Hz, min {:.4} s max {:.4} s std dev {:.5} s, window {} ({} messages)",
                    r.hz, r.min_period_s, r.max_period_s, r.std_period_s, r.periods, meter.count
                ),
                None => println!("{name}: {} messages so far, no rate yet", meter.count),
            }
        }
    }
}
