#![no_main]
//! Fuzz target: exnb::fuzz::parts on arbitrary bytes (errors are fine; panics and aborts are not).
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = exnb::fuzz::parts(data);
});
