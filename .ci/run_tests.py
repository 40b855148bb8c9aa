#!/usr/bin/env python3
"""Runs the test executables that `cargo test --no-run --message-format=json` built, as
`cargo test --no-fail-fast` would (one after another, each in its package's directory with
cargo's environment), but without holding cargo's lock on the target directory, so that
`.ci/run` can build the next things (clippy, the ndarray backend) on the cores the tests
leave idle.

    run_tests.py ARTIFACTS.jsonl [--only NAME] [--skip NAME] [-- TEST ARGS...]

`--only` / `--skip` pick executables by target name (`netns`, `stack`, or a crate's name for
its unit tests). Exits 1 when any executable failed, naming each.
"""
import json
import os
import subprocess
import sys
import time


def executables(path):
    """(package name, target name, kind, manifest path, executable), in the order cargo runs them."""
    seen = set()
    out = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line.startswith("{"):
                continue
            msg = json.loads(line)
            if msg.get("reason") != "compiler-artifact" or not msg.get("profile", {}).get("test"):
                continue
            exe = msg.get("executable")
            if not exe or exe in seen:
                continue
            seen.add(exe)
            target = msg["target"]
            pkg = msg["package_id"]
            # package_id is "path+file:///dir#name@version" (or "...#version" when the folder is the name).
            name = pkg.rsplit("#", 1)[-1].split("@")[0]
            if name[:1].isdigit():
                name = pkg.split("#", 1)[0].rstrip("/").rsplit("/", 1)[-1]
            out.append((name, target["name"], target["kind"][0], msg["manifest_path"], exe))
    # Cargo's order: package by package, unit tests before integration tests.
    return sorted(out, key=lambda e: (e[0], {"lib": 0, "bin": 1}.get(e[2], 2), e[1]))


def main(argv):
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    args, test_args = argv[1:], []
    if "--" in args:
        i = args.index("--")
        args, test_args = args[:i], args[i + 1 :]
    artifacts, only, skip = args[0], set(), set()
    rest = args[1:]
    while rest:
        flag, value = rest[0], rest[1] if len(rest) > 1 else None
        if flag not in ("--only", "--skip") or value is None:
            print(f"run_tests.py: unknown argument `{flag}`", file=sys.stderr)
            return 2
        (only if flag == "--only" else skip).add(value)
        rest = rest[2:]

    runs = [e for e in executables(artifacts) if (not only or e[1] in only) and e[1] not in skip]
    if not runs:
        print(f"run_tests.py: no test executable selected from {artifacts}", file=sys.stderr)
        return 1
    cargo = os.environ.get("CARGO", "cargo")
    failed = []
    for name, target, kind, manifest, exe in runs:
        root = os.path.dirname(manifest)
        rel = os.path.relpath(exe, os.environ.get("CARGO_TARGET_DIR", root))
        label = f"unittests {target}" if kind in ("lib", "bin") else f"tests/{target}.rs"
        print(f"     Running {label} ({name}: {rel})", flush=True)
        env = dict(os.environ, CARGO=cargo, CARGO_MANIFEST_DIR=root, CARGO_MANIFEST_PATH=manifest,
                   CARGO_PKG_NAME=name, CARGO_CRATE_NAME=target.replace("-", "_"))
        start = time.monotonic()
        rc = subprocess.call([exe, *test_args], cwd=root, env=env)
        if rc != 0:
            failed.append(f"{name} {label} (exit {rc}, {time.monotonic() - start:.1f} s)")
    if failed:
        print("error: test executables failed:\n  " + "\n  ".join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
