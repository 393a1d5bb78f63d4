//! The fuzz targets' inputs replayed on stable Rust: every file of `tests/corpus/<target>/` (the
//! seeds, and every input a fuzzing run found to crash), and a deterministic sweep of damaged
//! OpenVDB files and checkpoints. Nothing may panic, and no reader may allocate more than a small
//! multiple of its input (measured by a counting allocator on the reading thread).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};

struct Counting;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn track(delta: isize) {
    let _ = LIVE.try_with(|l| {
        let now = l.get() + delta;
        l.set(now);
        let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            track(layout.size() as isize);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        track(-(layout.size() as isize));
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            track(new_size as isize - layout.size() as isize);
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f` on one thread (a one-thread rayon pool, so parallel loops inside stay on it) and
/// returns its result and the most bytes it held at once beyond what was live before.
fn measured<R: Send>(f: impl FnOnce() -> R + Send) -> (R, usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        let base = LIVE.with(Cell::get);
        PEAK.with(|p| p.set(base));
        let r = f();
        let peak = PEAK.with(Cell::get) - base;
        (r, peak.max(0) as usize)
    })
}

fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

/// Reads `data` with `target` and checks: no panic, allocation within `factor` × its size plus
/// `slack` bytes. Returns whether the reader accepted it.
fn replay(
    name: &str,
    target: fn(&[u8]) -> Result<(), String>,
    data: &[u8],
    factor: usize,
    slack: usize,
) -> bool {
    let (r, peak) = measured(|| std::panic::catch_unwind(|| target(data)));
    let verdict = r.unwrap_or_else(|_| panic!("{name}: the reader panicked"));
    let bound = factor * data.len() + slack;
    assert!(
        peak <= bound,
        "{name}: allocated {peak} bytes for {} bytes of input (bound {bound})",
        data.len()
    );
    if let Err(e) = &verdict {
        assert!(!e.contains('\n'), "{name}: a message of several lines: {e}");
    }
    verdict.is_ok()
}

const MIB: usize = 1 << 20;

#[test]
fn every_corpus_input_is_read_or_refused_cleanly() {
    let mut accepted = 0;
    for p in files(&repo("tests/corpus/scene")) {
        let data = std::fs::read(&p).unwrap();
        // A scene builds its (small) initial state: bounded by the footprint cap, not the text.
        accepted += replay(
            &p.display().to_string(),
            exnb::fuzz::scene,
            &data,
            0,
            160 * MIB,
        ) as u32;
    }
    let vdbs = files(&repo("tests/corpus/vdb"))
        .into_iter()
        .chain(files(&repo("tests/data/openvdb-reference")));
    for p in vdbs {
        let data = std::fs::read(&p).unwrap();
        let name = p.display().to_string();
        let ok = replay(&name, exnb::fuzz::vdb, &data, 64, MIB);
        assert!(
            ok || !name.contains("openvdb-reference")
                || name.contains("tiles")
                || name.contains("vel_"),
            "{name}: OpenVDB's own file was refused"
        );
    }
    let seed = exnb::fuzz::checkpoint_seed();
    assert!(replay(
        "checkpoint seed",
        exnb::fuzz::checkpoint,
        &seed,
        8,
        64 * MIB
    ));
    for p in files(&repo("tests/corpus/checkpoint")) {
        let data = std::fs::read(&p).unwrap();
        replay(
            &p.display().to_string(),
            exnb::fuzz::checkpoint,
            &data,
            8,
            64 * MIB,
        );
    }
    assert!(accepted >= 5, "only {accepted} seed scenes were accepted");
}

/// A deterministic stream of damaged copies of `good`: truncations, length-sized windows set to
/// extreme values (where a corrupt count or size would sit), and scattered byte flips.
fn damaged(good: &[u8], seed: u64) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let n = good.len();
    for k in 1..48 {
        out.push(good[..n * k / 48].to_vec());
    }
    let mut state = seed;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 33) as usize
    };
    let positions: Vec<usize> = (0..n.min(400))
        .step_by(3)
        .chain((0..150).map(|_| next() % n))
        .collect();
    for &at in &positions {
        for fill in [[0xFF; 8], [0x7F, 0xFF, 0xFF, 0xFF, 0, 0, 0, 0], [0; 8]] {
            let mut d = good.to_vec();
            let end = (at + 8).min(n);
            d[at..end].copy_from_slice(&fill[..end - at]);
            out.push(d);
        }
    }
    for _ in 0..150 {
        let mut d = good.to_vec();
        for _ in 0..1 + next() % 8 {
            let i = next() % n;
            d[i] ^= 1 << (next() % 8);
        }
        out.push(d);
    }
    out
}

#[test]
fn damaged_openvdb_files_never_panic_or_over_allocate() {
    let mut refused = 0;
    let mut total = 0;
    for p in files(&repo("tests/data/openvdb-reference"))
        .into_iter()
        .chain(files(&repo("tests/corpus/vdb")))
    {
        let good = std::fs::read(&p).unwrap();
        for (i, d) in damaged(&good, good.len() as u64).iter().enumerate() {
            let name = format!("{} damaged #{i}", p.display());
            refused += !replay(&name, exnb::fuzz::vdb, d, 64, MIB) as u32;
            total += 1;
        }
    }
    // Most damage is caught (a flipped bit inside a float value is a valid file).
    assert!(
        refused * 3 > total,
        "only {refused} of {total} damaged files were refused"
    );
}

#[test]
fn damaged_checkpoints_never_panic_or_over_allocate() {
    let good = exnb::fuzz::checkpoint_seed();
    let payload = &good[32..];
    let mut refused = 0;
    let mut total = 0;
    for (i, d) in damaged(payload, 7).into_iter().enumerate() {
        // As payloads with a valid checksum, so the state itself is what is checked.
        let name = format!("checkpoint payload damaged #{i}");
        refused += !replay(&name, exnb::fuzz::checkpoint, &d, 8, 64 * MIB) as u32;
        total += 1;
    }
    assert!(
        refused * 3 > total,
        "only {refused} of {total} damaged states were refused"
    );
}

/// Rank files' heads, shares and manifests: valid seeds are accepted, damaged ones refused or
/// read, never a panic or an allocation beyond a small multiple of the input.
#[test]
fn damaged_rank_files_never_panic_or_over_allocate() {
    let mut refused = 0;
    let mut total = 0;
    for (k, good) in exnb::fuzz::parts_seeds().iter().enumerate() {
        assert!(replay(
            &format!("parts seed {k}"),
            exnb::fuzz::parts,
            good,
            64,
            64 * MIB
        ));
        for (i, d) in damaged(good, 11 + k as u64).iter().enumerate() {
            let name = format!("parts seed {k} damaged #{i}");
            refused += !replay(&name, exnb::fuzz::parts, d, 64, 64 * MIB) as u32;
            total += 1;
        }
    }
    assert!(
        refused * 3 > total,
        "only {refused} of {total} damaged rank files were refused"
    );
}
