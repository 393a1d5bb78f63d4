//! The readers of untrusted input, each as one function of raw bytes: what the coverage-guided
//! fuzz targets (`fuzz/`) call, and what `tests/fuzz_corpus.rs` replays on stable Rust. Each
//! returns the reader's verdict; none may panic, abort, hang or allocate beyond a small multiple of
//! its input. The verdict is the refusal's message: the harness only asks whether there was one.

use crate::sim::Scene;
use crate::sim::Simulation;
use std::sync::OnceLock;

/// A scene file's text, then up to four `--set` overrides, one per line after a line `---`.
pub fn scene(data: &[u8]) -> Result<(), String> {
    let text = String::from_utf8_lossy(data);
    let (file, sets) = text.split_once("\n---\n").unwrap_or((&text, ""));
    let overrides: Vec<String> = sets.lines().take(4).map(str::to_string).collect();
    let scene = Scene::parse(file, "<fuzz>", &overrides).map_err(|e| e.to_string())?;
    // Only scenes whose initial state is tiny are built (a few tiles, about a millisecond): the
    // fuzzer looks for crashes in parsing, validation and set-up, at thousands of inputs a second.
    let f = crate::sim::footprint::initial_footprint(&scene);
    if f.bytes() < 2e6 {
        Simulation::new(scene).map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// An OpenVDB file: its grid list, then every float grid in it.
pub fn vdb(data: &[u8]) -> Result<(), String> {
    let grids = crate::io::vdb::list_grids(data).map_err(|e| e.to_string())?;
    let mut verdict = Ok(());
    for g in grids.iter().filter(|g| g.is_float()) {
        if let Err(e) = crate::io::vdb::read_float(data, Some(&g.name)) {
            verdict = Err(e.to_string());
        }
    }
    verdict
}

/// The small scene checkpoints are restored onto (a ball of liquid, EXNB-FLIP, 8 cells: a few
/// tiles, so that a fuzzer restores and steps it thousands of times a second).
pub const CHECKPOINT_SCENE: &str = r#"
name = "fuzz"
[domain]
resolution = 8
[[liquid]]
shape = "sphere"
center = [0.5, 0.4, 0.5]
radius = 0.3
velocity = [0.0, -0.5, 0.0]
"#;

fn checkpoint_base() -> &'static Simulation {
    static BASE: OnceLock<Simulation> = OnceLock::new();
    BASE.get_or_init(|| {
        let scene = Scene::parse(CHECKPOINT_SCENE, "<fuzz>", &[]).expect("the fuzz scene is valid");
        Simulation::new(scene).expect("the fuzz scene builds")
    })
}

/// A checkpoint restored onto [`CHECKPOINT_SCENE`]. Bytes that do not start like a checkpoint
/// file are taken as its payload alone and given a valid header and checksum, so that the fuzzer
/// explores the state's reader past the checksum.
pub fn checkpoint(data: &[u8]) -> Result<(), String> {
    let mut sim = checkpoint_base().clone();
    let bytes = if data.starts_with(b"EXNBCKPT") {
        data.to_vec()
    } else {
        crate::sim::checkpoint::with_header(&sim, data)
    };
    crate::sim::checkpoint::restore(&mut sim, &bytes).map_err(|e| e.to_string())?;
    // A restored state must be one the solver can step.
    let dt = sim.choose_dt().min(1e-3);
    sim.step(dt);
    Ok(())
}

/// A valid checkpoint of [`CHECKPOINT_SCENE`] after its first frame, the seed of the checkpoint
/// corpus.
pub fn checkpoint_seed() -> Vec<u8> {
    let mut sim = checkpoint_base().clone();
    sim.run_frame(|_| {}).expect("the fuzz scene runs");
    crate::sim::checkpoint::encode(&sim)
}

/// Rank files' readers: `data` is a 4-byte length, a head of that length, then one rank's
/// share. The head is read as a checkpoint's parts head, as a frame's grid descriptions and as a
/// particle file's description, each assembled with the share (a checkpoint that assembles is
/// restored onto [`CHECKPOINT_SCENE`]), and `data` whole as a manifest.
pub fn parts(data: &[u8]) -> Result<(), String> {
    let n = data
        .get(..4)
        .map_or(0, |b| u32::from_le_bytes(b.try_into().unwrap()) as usize);
    let rest = data.get(4..).unwrap_or(&[]);
    let (head, share) = rest.split_at(n.min(rest.len()));
    let mut verdicts = Vec::new();
    let ckpt = crate::sim::checkpoint::parts::assemble(head, &[share]).map_err(|e| e.to_string());
    verdicts.push(ckpt.and_then(|bytes| {
        let mut sim = checkpoint_base().clone();
        crate::sim::checkpoint::restore(&mut sim, &bytes).map_err(|e| e.to_string())
    }));
    let frame = crate::io::vdb::decode_described(head).map_err(|e| e.to_string());
    verdicts.push(frame.and_then(|d| {
        let file = crate::io::vdb::assemble(d, &[share]).map_err(|e| e.to_string())?;
        vdb(&file)
    }));
    let cloud = crate::output::assemble_particles(head, &[share], true).map_err(|e| e.to_string());
    verdicts.push(cloud.map(|_| ()));
    verdicts.push(crate::io::parts::decode_manifest(data).map(|_| ()));
    // Accepted if any reading of the head is: a valid input is one of the three.
    match verdicts[..3].iter().find(|v| v.is_ok()) {
        Some(_) => Ok(()),
        None => verdicts.swap_remove(0),
    }
}

/// Valid inputs of [`parts`]: the checkpoint of [`CHECKPOINT_SCENE`] after its first frame, that
/// frame's OpenVDB file and its particle file, each as its head and one process's share.
pub fn parts_seeds() -> Vec<Vec<u8>> {
    let mut sim = checkpoint_base().clone();
    sim.run_frame(|_| {}).expect("the fuzz scene runs");
    let framed = |head: Vec<u8>, share: Vec<u8>| {
        let mut v = (head.len() as u32).to_le_bytes().to_vec();
        v.extend(head);
        v.extend(share);
        v
    };
    let ckpt = crate::sim::checkpoint::parts::head(&sim);
    let share = crate::sim::checkpoint::parts::share(&sim);
    let (described, frame) = crate::output::frame_share(&sim);
    let cloud = crate::output::particle_share(&sim, true);
    vec![
        framed(ckpt, share),
        framed(crate::io::vdb::encode_described(&described), frame),
        framed(crate::output::particle_description(&sim), cloud),
    ]
}
