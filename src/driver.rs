//! Running a scene from start to finish: frames, statistics, progress and outputs. The command line
//! is a thin layer over this.

use crate::io::{write_atomic, StatsLog};
use crate::ranks::{Comm, Counted};
use crate::sim::stats::{StepRule, StepStats};
use crate::sim::Scene;
use crate::sim::Simulation;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// How a run reports progress.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// A bar redrawn in place (for terminals).
    Bar,
    /// One line per frame (for logs and pipes).
    Lines,
    /// Nothing.
    Quiet,
}

impl Progress {
    /// A bar on a terminal, lines otherwise, or nothing when `quiet`.
    pub fn detect(quiet: bool) -> Progress {
        if quiet {
            Progress::Quiet
        } else if std::io::stderr().is_terminal() {
            Progress::Bar
        } else {
            Progress::Lines
        }
    }
}

/// Options of one run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Output directory.
    pub out: PathBuf,
    /// Progress reporting.
    pub progress: Progress,
    /// Continue from `out/checkpoint.bin`.
    pub resume: bool,
    /// Refuse a scene whose initial state is estimated to need more bytes than this (default:
    /// the machine's memory).
    pub max_memory: Option<f64>,
    /// Set (by a signal handler) when the run is asked to stop: it ends the step in progress,
    /// writes a checkpoint of that state and returns [`RunError::Interrupted`].
    pub stop: Option<Arc<std::sync::atomic::AtomicBool>>,
    /// Over several ranks, the longest a collective may wait for the others (s) before the run
    /// ends on every rank (status [`crate::ranks::TIMED_OUT`]).
    pub collective_timeout: f64,
}

/// The default `--collective-timeout` (s): far past any step's wait at the sizes a shot runs
/// (the longest measured, a 512 checkpoint gathered, is seconds), and minutes, not hours.
pub const COLLECTIVE_TIMEOUT: f64 = 600.0;

/// Path of a run's checkpoint.
pub fn checkpoint_path(out: &std::path::Path) -> PathBuf {
    out.join(crate::rank_files::CHECKPOINT_FILE)
}

/// What a finished run reports (also written to `OUT/summary.json`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunSummary {
    /// Scene name.
    pub scene: String,
    /// Method.
    pub method: &'static str,
    /// Cells per axis.
    pub cells: [i32; 3],
    /// Frames simulated.
    pub frames: u32,
    /// Steps taken.
    pub steps: u64,
    /// Simulated seconds.
    pub simulated_seconds: f64,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
    /// Liquid volume at the start and the end (m³).
    pub volume_start: f64,
    /// Liquid volume at the end (m³).
    pub volume_end: f64,
    /// Largest `memory_bytes` over the steps.
    pub peak_memory_bytes: u64,
    /// Mean milliseconds per step.
    pub mean_step_ms: f64,
    /// Milliseconds spent encoding and writing frame files.
    pub output_ms: f64,
    /// Bytes of frame files written (over every rank: rank files and their manifests).
    pub output_bytes: u64,
    /// Per rank, its peak resident set (bytes, the kernel's `VmHWM`) at the end of the run.
    pub peak_rss_bytes: Vec<u64>,
}

/// Errors that stop a run.
#[derive(Debug)]
pub enum RunError {
    /// The scene (or its checkpoint) asks for something that cannot be run: exit status 2.
    Scene(String),
    /// Reading or writing the output directory failed: exit status 1.
    Io(String),
    /// The simulation reached a state it cannot advance (a zero or non-finite time step, too
    /// many steps for a frame, non-finite values): exit status 3. What was written before stays.
    Numerical(String),
    /// The run was asked to stop (SIGTERM, SIGINT, SIGHUP) and wrote a checkpoint of the step it
    /// ended on: exit status 4; `--resume` continues it.
    Interrupted(String),
}

impl RunError {
    /// The process exit status for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            RunError::Io(_) => 1,
            RunError::Scene(_) => 2,
            RunError::Numerical(_) => 3,
            RunError::Interrupted(_) => 4,
        }
    }
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Scene(m)
            | RunError::Io(m)
            | RunError::Numerical(m)
            | RunError::Interrupted(m) => f.write_str(m),
        }
    }
}

fn io_error(what: &str, e: std::io::Error) -> RunError {
    RunError::Io(format!("{what}: {e}"))
}

/// Runs `scene` for its `time.frames` frames.
pub fn run(scene: Scene, opts: &RunOptions) -> Result<RunSummary, RunError> {
    run_ranks(scene, opts, None)
}

/// Whether the scene fits the memory the run may use: everything that can refuse the scene runs
/// before anything is written. A distributed run spreads the state over its ranks, each within
/// its own machine's memory.
fn fits_the_machines(
    scene: &Scene,
    opts: &RunOptions,
    comm: Option<&Counted>,
) -> Result<(), RunError> {
    let limit = match comm {
        Some(c) => opts
            .max_memory
            .or_else(crate::sim::footprint::machine_memory)
            .map(|l| l * c.size() as f64),
        None => opts.max_memory,
    };
    crate::sim::footprint::check_fits(scene, limit)
        .map(|_| ())
        .map_err(|e| RunError::Scene(format!("{}: {e}", scene.source)))
}

/// A frame's files: a distributed frame writes its OpenVDB and particle files as rank files, or
/// assembles its OpenVDB file from the ranks' encoded leaves; meshes (and what is not written as
/// parts) read the whole state, gathered once per frame on the rank that writes (timed into the
/// frame's last step as `gather`, the writing as `output`).
fn write_frame_outputs(
    sim: &Simulation,
    opts: &RunOptions,
    distributed: bool,
    steps: &mut [StepStats],
    tally: &mut Tally,
    fail: &dyn Fn(RunError) -> RunError,
) -> Result<(), RunError> {
    let output = &sim.scene.output;
    let parted = distributed && output.vdb && crate::output::can_share_frame(sim);
    let ranked = parted && output.rank_files;
    let shared = parted && !ranked && output.vdb_parts && !output.writes_extras();
    // Rank files carry particle files too; a mesh always reads the whole state.
    let clouds = output.particles || output.spray;
    let ranked_clouds = distributed && output.rank_files && clouds;
    if ranked || shared || ranked_clouds {
        let (ms, bytes) = write_parted_frame(sim, opts, (ranked, shared)).map_err(fail)?;
        tally.output_ms += ms;
        tally.output_bytes += bytes;
        if let Some(last) = steps.last_mut() {
            last.timings_ms.add("output", ms);
        }
    }
    let t0 = Instant::now();
    let vdb_whole = output.vdb && !ranked && !shared;
    let extras = (output.mesh, clouds && !ranked_clouds);
    let gather = vdb_whole || extras.0 || extras.1;
    let whole = gather.then(|| sim.gathered()).flatten();
    if let (Some(last), true, true) = (steps.last_mut(), distributed, gather) {
        last.timings_ms
            .add("gather", t0.elapsed().as_secs_f64() * 1e3);
    }
    if let Some(whole) = &whole {
        let (ms, bytes) =
            write_frame_files(whole.as_ref(), &opts.out, (vdb_whole, extras)).map_err(fail)?;
        tally.output_ms += ms;
        tally.output_bytes += bytes;
        if let Some(last) = steps.last_mut().filter(|_| ms > 0.0) {
            last.timings_ms.add("output", ms);
        }
    }
    Ok(())
}

/// Runs `scene` as one rank of a distributed run over `comm` (or alone, without one). Rank 0
/// writes every file, from the state gathered from all ranks; an error that only rank 0 meets
/// (its files) ends every rank, since the others would wait for it forever.
pub fn run_ranks(
    scene: Scene,
    opts: &RunOptions,
    comm: Option<Arc<dyn Comm>>,
) -> Result<RunSummary, RunError> {
    let comm = comm
        .filter(|c| c.size() > 1)
        .map(|c| Counted::watched(c, opts.collective_timeout));
    let root = comm.as_ref().is_none_or(|c| c.rank() == 0);
    let opts = &RunOptions {
        progress: if root { opts.progress } else { Progress::Quiet },
        ..opts.clone()
    };
    let source = scene.source.clone();
    let frames = scene.time.frames;
    let fail = |e: RunError| end_every_rank(comm.as_ref(), e);
    let agree = |r: Result<(), RunError>| agree_across(comm.as_ref(), &source, r);
    let (mut sim, _lock) = start_run(scene, opts, comm.as_ref(), &agree, &fail)?;
    let stats_path = opts.out.join("stats.jsonl");
    let stats_error = |e| io_error(&format!("cannot write {}", stats_path.display()), e);
    let mut log = None;
    if root {
        prepare_directory(opts).map_err(fail)?;
        let l = StatsLog::open(&stats_path, opts.resume).map_err(|e| fail(stats_error(e)))?;
        log = Some(l);
    }
    let mut write_log = |steps: &[StepStats]| -> Result<(), RunError> {
        if let Some(log) = log.as_mut() {
            for s in steps {
                log.write(s).map_err(|e| fail(stats_error(e)))?;
            }
        }
        Ok(())
    };
    let started = Instant::now();
    let mut tally = Tally::default();
    let mut bar = ProgressBar::new(opts.progress, frames, root);
    // A fresh run first writes frame 0, the initial state, so that a sequence starts where the
    // simulation does (frame k is the state at k/fps); it has no steps and no checkpoint.
    let mut initial = sim.frame == 0;
    let run = FrameRun {
        opts,
        comm: comm.as_ref(),
        fail: &fail,
    };
    while initial || sim.frame < frames {
        next_frame(
            &mut sim,
            &run,
            initial,
            &mut tally,
            &mut bar,
            &mut write_log,
        )?;
        initial = false;
    }
    bar.finish();
    let summary = summarise(&sim, frames, started.elapsed().as_secs_f64(), &tally);
    if root {
        let json = serde_json::to_vec_pretty(&summary).map_err(|e| RunError::Io(e.to_string()))?;
        let path = opts.out.join("summary.json");
        write_atomic(&path, &json)
            .map_err(|e| fail(io_error(&format!("cannot write {}", path.display()), e)))?;
    }
    Ok(summary)
}

/// Ends every rank when one meets an error the others do not see (its files): they would wait
/// for it forever. Returns the error (on one process, to be reported as it is).
fn end_every_rank(comm: Option<&Counted>, e: RunError) -> RunError {
    if let Some(c) = comm {
        eprintln!(
            "exnb: rank {}: {e}; ending all {} ranks",
            c.rank(),
            c.size()
        );
        c.abort(e.exit_code() as i32);
    }
    e
}

/// A check each rank makes on its own (its memory, its view of the files) ends the run on every
/// rank if it fails on any, so that none goes on alone: `r` on this rank, an error naming
/// `source` where another rank refused. Collective.
fn agree_across(
    comm: Option<&Counted>,
    source: &str,
    r: Result<(), RunError>,
) -> Result<(), RunError> {
    let Some(c) = comm else { return r };
    let refused = c.max(if r.is_err() { 1.0 } else { 0.0 }) > 0.0;
    match r {
        Err(e) => Err(e),
        Ok(()) if refused => Err(RunError::Scene(format!(
            "{source}: another rank refused the run (its message says why)"
        ))),
        Ok(()) => Ok(()),
    }
}

/// What every frame of a run is written with.
struct FrameRun<'a> {
    opts: &'a RunOptions,
    comm: Option<&'a Counted>,
    fail: &'a dyn Fn(RunError) -> RunError,
}

/// One frame: stepped to its end (not the `initial` state, frame 0, which has no steps), its
/// outputs and statistics written, then its checkpoint when one is due (last: a checkpoint never
/// runs ahead of the frames and statistics on disk).
fn next_frame(
    sim: &mut Simulation,
    run: &FrameRun,
    initial: bool,
    tally: &mut Tally,
    bar: &mut ProgressBar,
    write_log: &mut dyn FnMut(&[StepStats]) -> Result<(), RunError>,
) -> Result<(), RunError> {
    let FrameRun { opts, comm, fail } = *run;
    let mut steps = Vec::new();
    if !initial {
        steps = step_frame(sim, opts, comm, tally, bar, write_log, fail)?;
    }
    let every = sim.scene.output.checkpoint_every;
    let checkpoint = !initial && every > 0 && sim.frame.is_multiple_of(every);
    write_frame_outputs(sim, opts, comm.is_some(), &mut steps, tally, fail)?;
    write_log(&steps)?;
    if checkpoint {
        write_checkpoint(sim, opts, comm.is_some()).map_err(fail)?;
    }
    if !initial {
        bar.frame_done(sim.frame);
    }
    Ok(())
}

/// The run's simulation, built (each rank its share only) and, with `--resume`, restored; the
/// output directory checked and locked (by rank 0, held while the returned lock lives), and the
/// resolved scene written or the log trimmed to the checkpoint. Every rank's checks agree.
fn start_run(
    scene: Scene,
    opts: &RunOptions,
    comm: Option<&Counted>,
    agree: &impl Fn(Result<(), RunError>) -> Result<(), RunError>,
    fail: &dyn Fn(RunError) -> RunError,
) -> Result<(Simulation, Option<crate::io::DirectoryLock>), RunError> {
    let root = comm.is_none_or(|c| c.rank() == 0);
    let source = scene.source.clone();
    agree(fits_the_machines(&scene, opts, comm))?;
    let scene_error = |e: crate::sim::BuildError| RunError::Scene(format!("{source}: {e}"));
    let mut sim = match comm {
        Some(c) => Simulation::new_distributed(scene, c.clone()),
        None => Simulation::new(scene),
    }
    .map_err(scene_error)?;
    agree(if opts.out.exists() && !opts.out.is_dir() {
        Err(RunError::Io(format!(
            "--out {}: is a file, not a directory",
            opts.out.display()
        )))
    } else {
        Ok(())
    })?;
    // One run writes into a directory at a time: the lock is taken before anything is read
    // from it or written to it.
    let lock = agreed(agree, root.then(|| take_directory_lock(opts)).transpose())?;
    if opts.resume {
        resume_run(&mut sim, opts, comm, agree)?;
        if root {
            trim_log(&sim, opts).map_err(fail)?;
        }
    } else if root {
        write_resolved_scene(&sim, opts).map_err(fail)?;
    }
    Ok((sim, lock))
}

/// Steps one frame, counting its steps into `tally` and `bar`, and returns their statistics. A
/// frame that fails or is stopped by a signal writes the good steps' statistics (`write_log`)
/// and ends the run: with the failure, or with a checkpoint of where it stopped.
fn step_frame(
    sim: &mut Simulation,
    opts: &RunOptions,
    comm: Option<&Counted>,
    tally: &mut Tally,
    bar: &mut ProgressBar,
    write_log: &mut dyn FnMut(&[StepStats]) -> Result<(), RunError>,
    fail: &dyn Fn(RunError) -> RunError,
) -> Result<Vec<StepStats>, RunError> {
    let mut steps: Vec<StepStats> = Vec::new();
    let ran = sim.run_frame_until(
        |s: &StepStats| {
            tally.peak = tally.peak.max(s.memory_bytes);
            tally.step_ms += s.timings_ms.get("total").unwrap_or(0.0);
            steps.push(s.clone());
            bar.step(s);
        },
        || stop_asked(opts, comm),
    );
    match ran {
        Err(why) => {
            bar.finish();
            // The good steps of the frame are kept, so the statistics show the run up to it.
            write_log(&steps)?;
            Err(RunError::Numerical(format!("{}: {why}", sim.scene.source)))
        }
        Ok(crate::sim::FrameEnd::Stopped) => {
            bar.finish();
            write_log(&steps)?;
            Err(checkpoint_stopped(sim, opts, comm.is_some()).map_err(fail)?)
        }
        Ok(crate::sim::FrameEnd::Done) => Ok(steps),
    }
}

/// What a run adds up over its steps and frames.
#[derive(Default)]
struct Tally {
    peak: u64,
    step_ms: f64,
    output_ms: f64,
    output_bytes: u64,
}

/// Whether a signal asked the run to stop. Decided by every rank together (collective), so that
/// all end on the same step.
fn stop_asked(opts: &RunOptions, comm: Option<&Counted>) -> bool {
    let mine = opts
        .stop
        .as_ref()
        .is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst));
    match comm {
        Some(c) => c.max(mine as u8 as f64) > 0.0,
        None => mine,
    }
}

/// `r` once every rank has agreed (`agree`, the collective check) that none failed.
fn agreed<T>(
    agree: &impl Fn(Result<(), RunError>) -> Result<(), RunError>,
    r: Result<T, RunError>,
) -> Result<T, RunError> {
    match r {
        Ok(v) => agree(Ok(())).map(|_| v),
        Err(e) => Err(agree(Err(e)).expect_err("agree passes an error on")),
    }
}

/// Restores `sim` from the checkpoint in `opts.out` on every rank, refusing one past the frames
/// asked for. Every rank reads the file before any decodes it: the decoding's refusals are then
/// the same on every rank, and its collective part runs on all or none.
fn resume_run(
    sim: &mut Simulation,
    opts: &RunOptions,
    comm: Option<&Counted>,
    agree: &impl Fn(Result<(), RunError>) -> Result<(), RunError>,
) -> Result<(), RunError> {
    let (stored, source) = agreed(agree, read_stored_checkpoint(sim, opts, comm))?;
    agree(resume(sim, opts, stored, &source, comm))?;
    let frames = sim.scene.time.frames;
    agree(if sim.frame > frames {
        Err(RunError::Scene(format!(
            "{}: the checkpoint is at frame {}, past the {frames} frames asked for; ask for {} \
             or more (`--frames`), or run without --resume to start afresh",
            checkpoint_path(&opts.out).display(),
            sim.frame,
            sim.frame
        )))
    } else {
        Ok(())
    })
}

/// Writes the resolved scene a later `--resume` compares its own with, to name a setting that
/// differs.
fn write_resolved_scene(sim: &Simulation, opts: &RunOptions) -> Result<(), RunError> {
    std::fs::create_dir_all(&opts.out)
        .and_then(|_| {
            write_atomic(
                &resolved_scene_path(&opts.out),
                sim.scene.resolved_toml.as_bytes(),
            )
        })
        .map_err(|e| {
            io_error(
                &format!(
                    "--out {}: cannot write the resolved scene",
                    opts.out.display()
                ),
                e,
            )
        })
}

/// Writes the checkpoint of the step a signal stopped the run at (`shared`: assembled from every
/// rank's tiles) and returns the error that says so.
fn checkpoint_stopped(
    sim: &Simulation,
    opts: &RunOptions,
    shared: bool,
) -> Result<RunError, RunError> {
    write_checkpoint(sim, opts, shared)?;
    let ckpt = checkpoint_path(&opts.out);
    Ok(RunError::Interrupted(format!(
        "{}: stopped by a signal after step {} (t = {:.6} s, in frame {} of {}); the checkpoint \
         {} holds that state: `--resume` continues the run",
        sim.scene.source,
        sim.steps,
        sim.time,
        sim.frame + 1,
        sim.scene.time.frames,
        ckpt.display()
    )))
}

/// Writes the checkpoint of `sim`'s state (`shared`: a rank of a distributed run, as rank files
/// with `output.rank_files`, else assembled on rank 0 from every rank's tiles), replacing the
/// last one in either form. Collective when shared.
fn write_checkpoint(sim: &Simulation, opts: &RunOptions, shared: bool) -> Result<(), RunError> {
    let ckpt = checkpoint_path(&opts.out);
    let cannot = |e| io_error(&format!("cannot write {}", ckpt.display()), e);
    if shared && sim.scene.output.rank_files {
        crate::rank_files::write_checkpoint(sim, &opts.out, &ckpt).map_err(cannot)?;
        return Ok(());
    }
    let bytes = if shared {
        crate::sim::checkpoint::encode_shared(sim)
    } else {
        Some(crate::sim::checkpoint::encode(sim))
    };
    match bytes {
        Some(bytes) => {
            write_atomic(&ckpt, &bytes).map_err(cannot)?;
            crate::rank_files::remove_checkpoint_parts(&opts.out).map_err(cannot)
        }
        None => Ok(()),
    }
}

/// Writes what a distributed frame writes without gathering the state: its OpenVDB file as
/// rank files (`ranked`) or assembled on rank 0 from every rank's encoded leaves (`shared`), and
/// with rank files its particle files; returns the milliseconds and bytes it took. Collective.
fn write_parted_frame(
    sim: &Simulation,
    opts: &RunOptions,
    (ranked, shared): (bool, bool),
) -> Result<(f64, u64), RunError> {
    let t0 = Instant::now();
    let number = crate::output::file_number(sim);
    let path = crate::output::frame_path(&opts.out, &sim.scene.name, number);
    let cannot = |e| io_error(&format!("cannot write {}", path.display()), e);
    let mut bytes = 0;
    if ranked {
        bytes += crate::rank_files::write_frame(sim, &opts.out).map_err(cannot)?;
    } else if let Some(file) = shared
        .then(|| crate::output::encode_frame_shared(sim))
        .flatten()
    {
        write_atomic(&path, &file).map_err(cannot)?;
        bytes += file.len() as u64;
    }
    if sim.scene.output.rank_files {
        let what = format!("cannot write the particle files of frame {number}");
        bytes +=
            crate::rank_files::write_particles(sim, &opts.out).map_err(|e| io_error(&what, e))?;
    }
    Ok((t0.elapsed().as_secs_f64() * 1e3, bytes))
}

/// Where a run keeps the resolved description of its scene.
pub fn resolved_scene_path(out: &std::path::Path) -> PathBuf {
    out.join("scene.resolved.toml")
}

/// The output directory's lock (the directory is made if it does not exist).
fn take_directory_lock(opts: &RunOptions) -> Result<crate::io::DirectoryLock, RunError> {
    if opts.out.exists() && !opts.out.is_dir() {
        return Err(RunError::Io(format!(
            "--out {}: is a file, not a directory",
            opts.out.display()
        )));
    }
    std::fs::create_dir_all(&opts.out).map_err(|e| {
        io_error(
            &format!("--out {}: cannot create the directory", opts.out.display()),
            e,
        )
    })?;
    crate::io::DirectoryLock::take(&opts.out).map_err(RunError::Scene)
}

/// The checkpoint in `opts.out`: the whole file, or its rank files (see
/// [`crate::rank_files::resumes_from_parts`]), and the file its messages name.
fn read_stored_checkpoint(
    sim: &Simulation,
    opts: &RunOptions,
    comm: Option<&Counted>,
) -> Result<(crate::rank_files::Stored, PathBuf), RunError> {
    if crate::rank_files::resumes_from_parts(&opts.out, sim.scene.output.rank_files) {
        let at = comm.map_or((0, 1), |c| (c.rank(), c.size()));
        let stored = crate::rank_files::read_checkpoint_parts(&opts.out, at);
        let manifest =
            crate::io::parts::manifest_path(&opts.out, crate::rank_files::CHECKPOINT_STEM);
        return Ok((stored.map_err(RunError::Scene)?, manifest));
    }
    let ckpt = checkpoint_path(&opts.out);
    let data = crate::io::read_regular(&ckpt, u64::MAX).map_err(|e| {
        RunError::Scene(format!(
            "{}: nothing to resume ({e}); run without --resume to start afresh",
            ckpt.display()
        ))
    })?;
    Ok((crate::rank_files::Stored::Whole(data), ckpt))
}

/// Restores `sim` from the checkpoint `stored` read from `opts.out` (`ckpt`: the file it came
/// from; a rank of a distributed run over `comm`: its share).
fn resume(
    sim: &mut Simulation,
    opts: &RunOptions,
    stored: crate::rank_files::Stored,
    ckpt: &std::path::Path,
    comm: Option<&Counted>,
) -> Result<(), RunError> {
    use crate::rank_files::Stored;
    use crate::sim::checkpoint;
    let restored = match (stored, comm) {
        (Stored::Own { head, mine }, Some(c)) => {
            checkpoint::parts::restore_own(sim, &head, &mine, c.clone())
        }
        (Stored::Whole(data), Some(c)) => checkpoint::restore_share(sim, &data, c.clone()),
        (Stored::Whole(data), None) => checkpoint::restore(sim, &data),
        (Stored::Own { .. }, None) => unreachable!("own parts are read over several ranks"),
    };
    restored.map_err(|e| {
        let what = match e {
            checkpoint::CheckpointError::OtherScene => {
                match first_difference(&resolved_scene_path(&opts.out), &sim.scene.resolved_toml) {
                    Some(d) => format!("{e}: {d}"),
                    None => e.to_string(),
                }
            }
            _ => e.to_string(),
        };
        RunError::Scene(format!(
            "{}: {what}; run without --resume to start afresh",
            ckpt.display()
        ))
    })?;
    Ok(())
}

/// The first setting in which the resolved scene a run wrote at `path` differs from `now`
/// (frame counts aside), as "`key`: was A, now B".
fn first_difference(path: &std::path::Path, now: &str) -> Option<String> {
    let then = String::from_utf8(crate::io::read_regular(path, 64 << 20).ok()?).ok()?;
    let parse = |t: &str| t.parse::<toml::Table>().ok();
    let (a, b) = (parse(&then)?, parse(now)?);
    fn walk(prefix: &str, a: &toml::Value, b: &toml::Value) -> Option<String> {
        use toml::Value;
        match (a, b) {
            (Value::Table(x), Value::Table(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    let layout = crate::sim::checkpoint::LAYOUT_KEYS;
                    if key == "time.frames" || layout.iter().any(|k| key == format!("output.{k}")) {
                        continue;
                    }
                    match (x.get(k), y.get(k)) {
                        (Some(p), Some(q)) => {
                            if let Some(d) = walk(&key, p, q) {
                                return Some(d);
                            }
                        }
                        (p, q) => {
                            let show = |v: Option<&Value>| {
                                v.map_or("(not set)".to_string(), |v| v.to_string())
                            };
                            return Some(format!("`{key}` was {}, now {}", show(p), show(q)));
                        }
                    }
                }
                None
            }
            (x, y) if x != y => Some(format!("`{prefix}` was {x}, now {y}")),
            _ => None,
        }
    }
    walk("", &toml::Value::Table(a), &toml::Value::Table(b))
}

/// Trims the statistics log of a resumed run to the frames its checkpoint holds, and says where
/// it resumes.
fn trim_log(sim: &Simulation, opts: &RunOptions) -> Result<(), RunError> {
    // The log keeps the steps the checkpoint holds: those up to its step count (a checkpoint
    // written when a signal stopped the run falls inside a frame).
    let stats_path = opts.out.join("stats.jsonl");
    let old = crate::io::read_regular(&stats_path, u64::MAX)
        .ok()
        .and_then(|b| String::from_utf8(b).ok())
        .unwrap_or_default();
    let kept: String = old
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["step"].as_u64())
                .is_some_and(|n| n <= sim.steps)
        })
        .map(|l| format!("{l}\n"))
        .collect();
    write_atomic(&stats_path, kept.as_bytes())
        .map_err(|e| io_error(&format!("cannot write {}", stats_path.display()), e))?;
    if opts.progress != Progress::Quiet {
        let frames = sim.scene.time.frames;
        let finished = opts.out.join("summary.json").exists();
        let inside = sim.time > sim.frame as f64 / sim.scene.time.fps * (1.0 + 1e-9) + 1e-12;
        eprintln!(
            "resuming {} at {} {} of {frames} (step {}){}",
            opts.out.display(),
            if inside {
                "a step inside frame"
            } else {
                "the end of frame"
            },
            if inside { sim.frame + 1 } else { sim.frame },
            sim.steps,
            if finished && frames > sim.frame {
                " (the run had finished: this extends it)"
            } else {
                ""
            }
        );
    }
    Ok(())
}

/// Creates the output directory and removes what a killed run left half-written in it.
fn prepare_directory(opts: &RunOptions) -> Result<(), RunError> {
    std::fs::create_dir_all(&opts.out).map_err(|e| {
        io_error(
            &format!("--out {}: cannot create the directory", opts.out.display()),
            e,
        )
    })?;
    let stale = crate::io::remove_stale_temporaries(&opts.out)
        + crate::io::remove_stale_temporaries(&crate::io::parts::parts_dir(&opts.out));
    if stale > 0 && opts.progress != Progress::Quiet {
        eprintln!(
            "removed {stale} temporary file(s) a killed run left in {}",
            opts.out.display()
        );
    }
    Ok(())
}

/// Writes the frame just completed (meshes and particles, then the OpenVDB file, as the scene
/// asks); returns the milliseconds and bytes it took.
fn write_frame_files(
    sim: &Simulation,
    out: &std::path::Path,
    (vdb, extras): (bool, (bool, bool)),
) -> Result<(f64, u64), RunError> {
    let mut ms = 0.0;
    let mut bytes = 0u64;
    if extras.0 || extras.1 {
        let t0 = Instant::now();
        let n = crate::output::write_extras(sim, out, extras).map_err(|e| {
            io_error(
                &format!(
                    "cannot write frame {} meshes or particles in {}",
                    crate::output::file_number(sim),
                    out.display()
                ),
                e,
            )
        })?;
        ms += t0.elapsed().as_secs_f64() * 1e3;
        bytes += n as u64;
    }
    if vdb {
        let t0 = Instant::now();
        let number = crate::output::file_number(sim);
        let path = crate::output::frame_path(out, &sim.scene.name, number);
        let n = crate::output::write_frame(sim, out)
            .map_err(|e| io_error(&format!("cannot write {}", path.display()), e))?;
        ms += t0.elapsed().as_secs_f64() * 1e3;
        bytes += n as u64;
    }
    Ok((ms, bytes))
}

/// The run's summary (complete on rank 0). Collective: every rank's peak resident set and the
/// bytes it wrote travel to rank 0.
fn summarise(sim: &Simulation, frames: u32, wall_seconds: f64, tally: &Tally) -> RunSummary {
    let mut mine = crate::bench::memory::peak_rss().to_le_bytes().to_vec();
    mine.extend_from_slice(&tally.output_bytes.to_le_bytes());
    let all = sim.gather_to_root(&mine).unwrap_or_default();
    let word = |r: &[u8], i: usize| u64::from_le_bytes(r[8 * i..8 * i + 8].try_into().unwrap());
    RunSummary {
        scene: sim.scene.name.clone(),
        method: sim.method().name(),
        cells: sim.domain.cells,
        frames,
        steps: sim.steps,
        simulated_seconds: sim.time,
        wall_seconds,
        volume_start: sim.initial_volume,
        volume_end: sim.liquid_volume(),
        peak_memory_bytes: tally.peak,
        mean_step_ms: if sim.steps > 0 {
            tally.step_ms / sim.steps as f64
        } else {
            0.0
        },
        output_ms: tally.output_ms,
        output_bytes: all.iter().map(|r| word(r, 1)).sum(),
        peak_rss_bytes: all.iter().map(|r| word(r, 0)).collect(),
    }
}

/// Frame / step / Δt / ETA, on one redrawn line or as plain lines.
struct ProgressBar {
    mode: Progress,
    frames: u32,
    started: Instant,
    last: Option<StepStats>,
    /// Steps of the frame in progress that the floor on the step set, and the largest local CFL
    /// number among them.
    floor: (u32, f64),
    /// Liquid moving obstacles destroyed so far (m³, positive).
    destroyed: f64,
    /// Whether this process prints warnings (one of a run's processes does, whatever the mode).
    warns: bool,
}

impl ProgressBar {
    fn new(mode: Progress, frames: u32, warns: bool) -> Self {
        ProgressBar {
            mode,
            frames,
            started: Instant::now(),
            last: None,
            floor: (0, 0.0),
            destroyed: 0.0,
            warns,
        }
    }

    fn eta(&self, done: f64) -> String {
        if done <= 0.0 {
            return "?".into();
        }
        let el = self.started.elapsed().as_secs_f64();
        let left = (el / done * (self.frames as f64 - done)).max(0.0) as u64;
        format!("{}m{:02}s", left / 60, left % 60)
    }

    /// What the floor on the step did in the frame so far, for the progress line.
    fn floor_note(&self) -> String {
        match self.floor {
            (0, _) => String::new(),
            (n, cfl) => format!("  floor held {n} steps (local CFL up to {cfl:.1})"),
        }
    }

    fn step(&mut self, s: &StepStats) {
        if s.ledger.obstacles < 0.0 {
            if self.destroyed == 0.0 && self.warns {
                let new_line = if self.mode == Progress::Bar { "\n" } else { "" };
                eprintln!(
                    "{new_line}warning: at t = {:.4} s a moving obstacle closes over liquid that has no room left \
                     (no air, no open face): the liquid it covers is destroyed, booked as `ledger.obstacles` in stats.jsonl",
                    s.time
                );
            }
            self.destroyed -= s.ledger.obstacles;
        }
        if s.limited_by == StepRule::Floor {
            self.floor = (self.floor.0 + 1, self.floor.1.max(s.max_local_cfl));
        }
        if self.mode == Progress::Bar {
            let done = s.frame as f64 - 1.0;
            let width = 24usize;
            let filled = ((done / self.frames.max(1) as f64) * width as f64) as usize;
            eprint!(
                "\r[{}{}] frame {}/{} step {} dt {:.2} ms  {:.0} ms/step  ETA {}{}   ",
                "#".repeat(filled.min(width)),
                " ".repeat(width - filled.min(width)),
                s.frame,
                self.frames,
                s.step,
                s.dt * 1e3,
                s.timings_ms.get("total").unwrap_or(0.0),
                self.eta(done),
                self.floor_note()
            );
            let _ = std::io::stderr().flush();
        }
        self.last = Some(s.clone());
    }

    fn frame_done(&mut self, frame: u32) {
        if self.mode == Progress::Lines {
            if let Some(s) = &self.last {
                eprintln!(
                    "frame {frame}/{} step {} t {:.4} s dt {:.3} ms volume {:.6} m3 cg {} ETA {}{}",
                    self.frames,
                    s.step,
                    s.time,
                    s.dt * 1e3,
                    s.liquid_volume,
                    s.cg_iterations,
                    self.eta(frame as f64),
                    self.floor_note()
                );
            }
        }
        self.floor = (0, 0.0);
    }

    fn finish(&self) {
        if self.mode == Progress::Bar {
            eprintln!();
        }
        if self.destroyed > 0.0 && self.warns {
            eprintln!(
                "warning: moving obstacles destroyed {:.6} m3 of liquid that had no room left",
                self.destroyed
            );
        }
    }
}
