//! `vnt bench ipc` across two processes: every transport delivers intact frames to a child
//! process, and each part (hop, write, read, publish call) is reported. Times are not
//! asserted (they belong to the benchmark, not to a test).

use std::process::Command;

const VNT: &str = env!("CARGO_BIN_EXE_vnt");

#[test]
fn bench_ipc_reports_each_part_of_every_transports_trip_to_another_process() {
    let out = Command::new(VNT)
        .args(["bench", "ipc", "--messages", "30", "--rates", "100", "--sizes", "24B,174KB"])
        .args(["--transports", "floor-futex,floor-spin,iceoryx2-event,iceoryx2-polling,zenoh-tcp,zenoh-shm,uds-copy"])
        .output()
        .expect("run vnt");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let rows = v["results"].as_array().expect("results");
    // Two floors once each, five transports at two sizes.
    assert_eq!(rows.len(), 2 + 5 * 2, "{rows:?}");
    for r in rows {
        let name = r["transport"].as_str().expect("transport");
        let (sent, got) = (r["sent"].as_u64().expect("sent"), r["received"].as_u64().expect("received"));
        assert_eq!(sent, 30);
        // A stream may drop a frame a loaded machine could not wake for, never most of them.
        assert!(got >= sent / 2 && got <= sent, "{name}: {got} of {sent}");
        let hop = &r["hop_us"];
        assert!(
            hop["p50"].as_f64().expect("p50") > 0.0 && hop["p50"].as_f64() <= hop["p99"].as_f64() && hop["p99"].as_f64() <= hop["max"].as_f64(),
            "{name}: {hop}"
        );
        let payload = !name.starts_with("floor");
        assert_eq!(r["write_us"]["p50"].is_f64(), payload, "{name}: {r}");
        assert_eq!(r["read_us"]["p50"].is_f64(), payload, "{name}: {r}");
        // Event-driven transports carry a futex floor of their own between the same processes.
        let paired = matches!(name, "iceoryx2-event" | "zenoh-tcp" | "zenoh-shm" | "uds-copy");
        assert_eq!(r["paired_floor_hop_us"]["p50"].is_f64(), paired, "{name}: {r}");
        assert_eq!(
            r["bytes"].as_u64(),
            Some(if !payload {
                8
            } else if r["frame"] == "24B" {
                24
            } else {
                174_080
            }),
            "{name}"
        );
    }
    let ratios = v["ratios"].as_array().expect("ratios");
    assert_eq!(ratios.len(), 2);
    for q in ratios {
        assert!(q["event_hop_over_futex_floor"].as_f64().expect("event / floor") > 0.0, "{q}");
        assert!(q["event_hop_over_paired_floor"].as_f64().expect("event / paired floor") > 0.0, "{q}");
        assert!(q["uds_hop_over_event_hop"].as_f64().expect("uds / event") > 0.0, "{q}");
    }
}

#[test]
fn bench_ipc_names_an_unknown_size() {
    let out = Command::new(VNT).args(["bench", "ipc", "--sizes", "3MB", "--transports", "uds-copy"]).output().expect("run vnt");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--sizes") && err.contains("3MB") && err.contains("16MB"), "{err}");
}
