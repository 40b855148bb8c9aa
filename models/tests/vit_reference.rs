//! The DeFM / DINOv2 ViT port against reference outputs: `tests/python/vit_reference.py`
//! (pure Python, run here) writes two small checkpoints in the `torch.save` zip format, laid
//! out like DeFM's (SwiGLU, chunked blocks, under "model") and DINOv2's (GELU MLP, bare
//! state dict), plus the patch tokens of a float64 forward pass including DeFM's input
//! normalisation. The loader and the Burn forward pass must reproduce them.

#![allow(clippy::unwrap_used)]

use models::encoder::vit::{FfnKind, VitConfig, VitEncoder};
use models::encoder::FrameEncoder;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn reference_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vnt-vit-reference-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The run-time variable, not the compile-time one: the target directory is shared across
    // clones, and a test binary built in another clone would point into it.
    let script =
        Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("tests/python/vit_reference.py");
    let out = Command::new("python3").arg(&script).arg(&dir).output().expect("python3 must be installed to run the ViT reference");
    assert!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    dir
}

fn config(c: &Value) -> VitConfig {
    VitConfig {
        name: c["name"].as_str().unwrap().into(),
        patch: c["patch"].as_u64().unwrap() as usize,
        image: c["image"].as_u64().unwrap() as usize,
        pretrain_image: c["image"].as_u64().unwrap() as usize,
        width: c["width"].as_u64().unwrap() as usize,
        depth: c["depth"].as_u64().unwrap() as usize,
        heads: c["heads"].as_u64().unwrap() as usize,
        mlp_ratio: c["mlp_ratio"].as_f64().unwrap(),
        ffn: if c["ffn"] == "swiglu" { FfnKind::SwiGlu } else { FfnKind::Mlp },
    }
}

#[test]
fn vit_matches_the_python_reference_and_rejects_wrong_checkpoints() {
    let dir = reference_dir();
    let r: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("reference.json")).unwrap()).unwrap();
    let frame = |name: &str| -> Vec<f32> { r["frames"][name].as_array().unwrap().iter().map(|v| v.as_f64().map_or(f32::NAN, |x| x as f32)).collect() };
    let configs = r["configs"].as_array().unwrap();
    assert_eq!(configs.len(), 2);
    for c in configs {
        let cfg = config(c);
        assert_eq!(cfg.ffn_hidden() as u64, c["ffn_hidden"].as_u64().unwrap(), "{}", cfg.name);
        let enc = VitEncoder::load_pth(&cfg, &dir.join(c["pth"].as_str().unwrap()), models::cpu_device()).unwrap_or_else(|e| panic!("{}: {e}", cfg.name));
        assert_eq!(enc.tokens_per_frame(), cfg.grid() * cfg.grid());
        let frames: Vec<Vec<f32>> = c["frames"].as_array().unwrap().iter().map(|f| frame(f.as_str().unwrap())).collect();
        let refs: Vec<&[f32]> = frames.iter().map(|f| f.as_slice()).collect();
        let got = enc.encode(&refs).unwrap();
        for (i, want) in c["tokens"].as_array().unwrap().iter().enumerate() {
            let want: Vec<f32> = want.as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
            assert_eq!(got[i].len(), want.len());
            let max = got[i].iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            let scale = want.iter().map(|v| v.abs()).fold(0f32, f32::max);
            eprintln!("{} frame {i}: max abs difference {max:.1e}", cfg.name);
            assert!(max < 5e-5, "{} frame {i}: max abs difference {max} (values up to {scale})", cfg.name);
            assert!(scale > 0.5, "reference tokens are not trivial");
        }
    }
    // The DINOv2-layout file read as DeFM (SwiGLU) must fail and say which keys.
    let defm = config(&configs[0]);
    let e = VitEncoder::load_pth(&defm, &dir.join("dinov2-tiny.pth"), models::cpu_device()).err().expect("wrong layout must fail").to_string();
    eprintln!("{e}");
    assert!(e.contains("dinov2-tiny.pth") && e.contains("w12"), "{e}");
    // A truncated checkpoint is named, not a panic.
    let bytes = std::fs::read(dir.join("defm-tiny.pth")).unwrap();
    let cut = dir.join("cut.pth");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = VitEncoder::load_pth(&defm, &cut, models::cpu_device()).err().expect("truncated file must fail").to_string();
    assert!(e.contains("cut.pth"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
