#![no_main]
// A panic is a finding; a clean error is not.
libfuzzer_sys::fuzz_target!(|data: &[u8]| fuzz::run_target("weights", data));
