//! TLS on the zenoh link, with certificates made at test time by `openssl`: a trusted peer
//! receives; a plain-TCP peer, a peer trusting another CA and (with mutual TLS) a peer
//! without a client certificate receive nothing.

use messages::{topics, Goal, Header, Name32};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use transport::{Backend, Context, TlsConfig, ZenohConfig};

mod common;
use common::free_port;

fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl").args(args).current_dir(dir).output().expect("openssl must be installed for the TLS tests");
    assert!(out.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// A CA, and certificates it signs for 127.0.0.1 / localhost: `<name>.pem`, `<name>.key`.
fn pki(dir: &Path, ca: &str, leaves: &[&str]) {
    let ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"];
    let ca_key = format!("{ca}.key");
    let ca_pem = format!("{ca}.pem");
    let subj = format!("/CN={ca}");
    let mut a = vec!["req", "-x509"];
    a.extend(ec);
    a.extend([
        "-keyout",
        &ca_key,
        "-out",
        &ca_pem,
        "-days",
        "2",
        "-subj",
        &subj,
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
    ]);
    openssl(dir, &a);
    std::fs::write(dir.join("leaf.ext"), "subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=CA:FALSE\n")
        .expect("write leaf.ext");
    for leaf in leaves {
        let (key, csr, pem) = (format!("{leaf}.key"), format!("{leaf}.csr"), format!("{leaf}.pem"));
        let mut r = vec!["req"];
        r.extend(ec);
        r.extend(["-keyout", &key, "-out", &csr, "-subj", "/CN=localhost"]);
        openssl(dir, &r);
        openssl(dir, &["x509", "-req", "-in", &csr, "-CA", &ca_pem, "-CAkey", &ca_key, "-CAcreateserial", "-out", &pem, "-days", "2", "-extfile", "leaf.ext"]);
    }
}

fn tls(dir: &Path, ca: &str, leaf: Option<&str>, mutual: bool) -> Option<TlsConfig> {
    Some(TlsConfig {
        root_ca: dir.join(format!("{ca}.pem")),
        certificate: leaf.map(|l| dir.join(format!("{l}.pem"))),
        private_key: leaf.map(|l| dir.join(format!("{l}.key"))),
        mutual,
    })
}

fn cfg(listen: &[&str], connect: &[&str], tls: Option<TlsConfig>) -> Backend {
    Backend::Zenoh(ZenohConfig { tls, ..ZenohConfig::peer(listen, connect) })
}

/// Publishes goals for up to `wait`; returns how many the subscriber got (up to 3) and how
/// long the first took.
fn delivered(publisher: &Context, subscriber: &Context, wait: Duration) -> (usize, Duration) {
    let mut p = publisher.publisher(topics::GOAL, Default::default()).expect("publisher");
    let s = subscriber.subscriber(topics::GOAL).expect("subscriber");
    let t0 = Instant::now();
    let mut got = 0;
    let mut seq = 0;
    let mut first = wait;
    while t0.elapsed() < wait && got < 3 {
        seq += 1;
        p.publish(&Goal { header: Header { seq, stamp_ns: 0, frame_id: Name32::new("map") }, goal_id: seq, position_m: [1.0, 2.0] }, &[]).expect("publish");
        if s.recv_timeout(Duration::from_millis(100)).expect("recv").is_some() {
            if got == 0 {
                first = t0.elapsed();
            }
            got += 1;
        }
    }
    (got, first)
}

/// How long a refused peer is watched: long enough that a trusted one would have received.
fn refusal_window(trusted_first: Duration) -> Duration {
    (trusted_first * 3).max(Duration::from_secs(3))
}

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vnt-tls-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

#[test]
fn tls_link_delivers_to_trusted_peers_only() {
    let d = dir("one");
    pki(&d, "ca", &["server"]);
    pki(&d, "other-ca", &[]);
    let port = free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    let server = Context::new(&cfg(&[&ep], &[], tls(&d, "ca", Some("server"), false)), "tlsone", "server").expect("tls listener");
    let trusted = Context::new(&cfg(&[], &[&ep], tls(&d, "ca", None, false)), "tlsone", "trusted").expect("trusted client");
    let (n, first) = delivered(&server, &trusted, Duration::from_secs(20));
    assert_eq!(n, 3, "a peer trusting the CA receives over TLS");
    let plain = Context::new(&cfg(&[], &[&format!("tcp/127.0.0.1:{port}")], None), "tlsone", "plain").expect("plain client");
    assert_eq!(delivered(&server, &plain, refusal_window(first)).0, 0, "plain TCP to a TLS port gets nothing");
    let stranger = Context::new(&cfg(&[], &[&ep], tls(&d, "other-ca", None, false)), "tlsone", "stranger").expect("untrusting client");
    assert_eq!(delivered(&server, &stranger, refusal_window(first)).0, 0, "a peer that does not trust the server's CA gets nothing");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn mutual_tls_turns_away_peers_without_a_certificate() {
    let d = dir("mtls");
    pki(&d, "ca", &["server", "robot"]);
    let port = free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    let server = Context::new(&cfg(&[&ep], &[], tls(&d, "ca", Some("server"), true)), "tlsmutual", "server").expect("mtls listener");
    let robot = Context::new(&cfg(&[], &[&ep], tls(&d, "ca", Some("robot"), true)), "tlsmutual", "robot").expect("client with certificate");
    let (n, first) = delivered(&server, &robot, Duration::from_secs(20));
    assert_eq!(n, 3, "a client with a certificate from the CA receives");
    let anonymous = Context::new(&cfg(&[], &[&ep], tls(&d, "ca", None, false)), "tlsmutual", "anonymous").expect("client without certificate");
    assert_eq!(delivered(&server, &anonymous, refusal_window(first)).0, 0, "no client certificate, no data");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn tls_configuration_errors_name_what_is_missing() {
    let err = |b: Backend| Context::new(&b, "tlserr", "n").err().expect("must fail").to_string();
    let e = err(cfg(&["tls/127.0.0.1:1"], &[], None));
    assert!(e.contains("tls/ endpoints need certificates"), "{e}");
    let e = err(cfg(&[], &["tls/127.0.0.1:1"], Some(TlsConfig { root_ca: "/nonexistent/ca.pem".into(), ..Default::default() })));
    assert!(e.contains("root CA /nonexistent/ca.pem: no such file"), "{e}");
    let d = dir("err");
    pki(&d, "ca", &[]);
    let e = err(cfg(&["tls/127.0.0.1:1"], &[], tls(&d, "ca", None, false)));
    assert!(e.contains("a TLS listener needs a certificate"), "{e}");
    let _ = std::fs::remove_dir_all(&d);
}
