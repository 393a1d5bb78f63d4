//! The `exnb` command line. Everything it does is a library call; it only parses arguments and maps
//! errors to exit codes: 1 for output that cannot be written, 2 for bad input, 3 for a run that
//! reached a state it cannot advance (the frames written before it stay), 4 for a run stopped by
//! a signal (a checkpoint holds the step it stopped at).

use clap::{Parser, Subcommand};
use exnb::driver::{self, Progress, RunOptions};
use exnb::scene::load_scene;
use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM, SIGUSR1};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// The build's x86-64 code uses AVX2 (.cargo/config.toml): on a CPU without it, say so before any
/// of that code runs, rather than die of an illegal instruction.
fn cpu_has_what_the_build_uses() -> Result<(), String> {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    if !std::arch::is_x86_feature_detected!("avx2") {
        return Err(
            "this exnb was built for CPUs with AVX2 and this one has none: rebuild with \
                    RUSTFLAGS=\"-C target-cpu=x86-64\" cargo build --release"
                .into(),
        );
    }
    Ok(())
}

/// Counts heap bytes for the benchmarks' measured memory (`exnb::heap`).
#[global_allocator]
static HEAP: exnb::heap::Counting = exnb::heap::Counting;

#[derive(Parser)]
#[command(
    name = "exnb",
    version,
    about = "Extended Narrow Band FLIP liquid simulation on a sparse grid"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The scene overrides `run` and `validate` share.
#[derive(clap::Args)]
struct SceneOptions {
    /// levelset, nbflip, exnb or flip (overrides solver.method).
    #[arg(long)]
    method: Option<String>,
    /// Cells along the longest axis of the domain (overrides domain.resolution).
    #[arg(long, allow_negative_numbers = true)]
    resolution: Option<i64>,
    /// Override any scene field by its dotted path, e.g. --set solver.cfl=5.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

impl SceneOptions {
    /// Every option as the `dotted.key=value` override it stands for, `--set`s first.
    fn overrides(self) -> Vec<String> {
        let mut set = self.set;
        if let Some(m) = self.method {
            set.push(format!("solver.method=\"{m}\""));
        }
        if let Some(r) = self.resolution {
            set.push(format!("domain.resolution={r}"));
        }
        set
    }
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene (the embedded dam break when no scene is given).
    Run(RunArgs),
    /// Run a validation case (sloshing, dam_collapse, zalesak, enright, still_obstacles) and write
    /// its error measures and cost as JSON (to stdout, or --out FILE).
    Validate {
        /// The case.
        case: String,
        #[command(flatten)]
        scene_options: SceneOptions,
        /// Write the JSON here as well as to stdout (atomically).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
    },
    /// Join the rank files a distributed run wrote (`output.rank_files = true`) into the single
    /// OpenVDB frames and checkpoint one process writes, beside them in the output directory.
    Join {
        /// The run's output directory (the one given to `exnb run --out`).
        out: PathBuf,
        /// Delete each set of parts once its file is written.
        #[arg(long)]
        remove_parts: bool,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Measure speed or memory and write JSON (to stdout, or --out FILE).
    Bench {
        /// What to measure: grid, pressure, memory or scale.
        what: String,
        #[command(flatten)]
        options: BenchOptions,
    },
}

/// What `exnb run` is given.
#[derive(clap::Args)]
struct RunArgs {
    /// Scene file (TOML). Without it, the paper's dam break with cylinders runs.
    scene: Option<PathBuf>,
    /// Output directory (default: out/<scene name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Frames to simulate (overrides time.frames).
    #[arg(long)]
    frames: Option<u32>,
    #[command(flatten)]
    scene_options: SceneOptions,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// Continue a killed run in --out from its last checkpoint (same scene and settings).
    #[arg(long)]
    resume: bool,
    /// Refuse scenes whose initial state is estimated to need more than this many GB
    /// (default: the machine's memory).
    #[arg(long, value_name = "GB", allow_negative_numbers = true)]
    max_memory: Option<f64>,
    /// Over MPI: end the run on every rank (status 5) when a collective waits longer than
    /// this many seconds for the others (a rank stopped, hung or lost its machine).
    #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
    collective_timeout: Option<f64>,
}

#[derive(clap::Args)]
struct BenchOptions {
    /// Write the JSON here as well as to stdout.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Edge of the voxel cube for `grid` (a multiple of 8).
    #[arg(long, default_value_t = 128)]
    edge: i32,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Resolutions, comma separated: for `pressure` cells along the longest axis (default
    /// 64,128), for `scale` the dam break's cells along x (default 128,256,512).
    #[arg(long)]
    sizes: Option<String>,
    /// Relative L∞ tolerance for `pressure`.
    #[arg(long, default_value_t = 1e-6)]
    tolerance: f64,
    /// Also run the slow baselines (Jacobi) at every size.
    #[arg(long)]
    all: bool,
    /// For `memory`: run one case in this process (default: every case, one process each); for
    /// `scale`: one resolution in this process.
    #[arg(long)]
    case: Option<String>,
    /// For `scale`: the method (default exnb).
    #[arg(long, default_value = "exnb")]
    method: String,
    /// For `scale`: at most this many steps per size (default: the first frame).
    #[arg(long)]
    steps: Option<u64>,
}

/// Sets the global thread pool; an error message on failure.
/// Runs `f` once the thread count is set, or refuses a bad `--threads` (exit status 2).
fn with_threads(threads: Option<usize>, f: impl FnOnce() -> ExitCode) -> ExitCode {
    match set_threads(threads) {
        Ok(()) => f(),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// `exnb join`: the joined files on stdout, a line each, and their total on stderr.
fn join(out: &std::path::Path, remove_parts: bool) -> ExitCode {
    match exnb::rank_files::join(out, remove_parts) {
        Ok(j) => {
            for f in &j.files {
                println!("{}", f.display());
            }
            eprintln!("joined {} files, {} bytes", j.files.len(), j.bytes);
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn set_threads(threads: Option<usize>) -> Result<(), String> {
    if let Some(n) = threads {
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        let most = (4 * cores).max(64);
        if n == 0 || n > most {
            return Err(format!(
                "--threads {n}: expected 1 to {most} (this machine has {cores} cores)"
            ));
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .map_err(|e| format!("--threads: {e}"))?;
    }
    Ok(())
}

fn bench(what: &str, o: BenchOptions) -> ExitCode {
    let BenchOptions {
        out,
        edge,
        threads,
        sizes,
        tolerance: tol,
        all,
        case,
        method,
        steps,
    } = o;
    let json = match what {
        "memory" => match case {
            Some(c) => match exnb::bench::memory::run_case(&c) {
                Ok(r) => serde_json::to_string_pretty(&r),
                Err(e) => {
                    eprintln!(
                        "error: bench memory --case {c}: {e} (cases: {})",
                        exnb::bench::memory::CASES.join(", ")
                    );
                    return ExitCode::from(2);
                }
            },
            None => {
                let exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("exnb"));
                Ok(case_rows(exnb::bench::memory::run_all(&exe)))
            }
        },
        "grid" => {
            if edge <= 0 || edge % 8 != 0 {
                eprintln!("error: --edge: expected a positive multiple of 8, got {edge}");
                return ExitCode::from(2);
            }
            serde_json::to_string_pretty(&exnb::bench::grid::run(edge))
        }
        "scale" => match bench_scale(case, sizes, &method, steps, threads) {
            Ok(json) => Ok(json),
            Err(code) => return code,
        },
        "pressure" => {
            let sizes = sizes.as_deref().unwrap_or("64,128");
            let sizes: Result<Vec<i64>, _> = sizes.split(',').map(|s| s.trim().parse()).collect();
            match sizes {
                Ok(s) if s.iter().all(|&n| n >= 8) && tol > 0.0 && tol < 1.0 => {
                    serde_json::to_string_pretty(&exnb::bench::pressure::run(&s, tol, all))
                }
                _ => {
                    eprintln!("error: --sizes: expected resolutions ≥ 8 like 64,128, and 0 < --tolerance < 1");
                    return ExitCode::from(2);
                }
            }
        }
        other => {
            eprintln!("error: bench `{other}`: expected grid, pressure, memory or scale");
            return ExitCode::from(2);
        }
    };
    let json = json.expect("benchmark results serialise");
    emit_json(&json, out)
}

/// `exnb bench scale`: one size in this process (`--case`), else every size in a child each.
fn bench_scale(
    case: Option<String>,
    sizes: Option<String>,
    method: &str,
    steps: Option<u64>,
    threads: Option<usize>,
) -> Result<String, ExitCode> {
    use exnb::bench::scale;
    let refuse = |m: String| {
        eprintln!("error: bench scale: {m}");
        ExitCode::from(2)
    };
    let parse = |s: &str| {
        s.trim()
            .parse::<u32>()
            .ok()
            .filter(|&r| (8..=8192).contains(&r))
    };
    if let Some(c) = case {
        let r = parse(&c)
            .ok_or_else(|| refuse(format!("--case {c}: expected a resolution 8 to 8192")))?;
        let result = scale::run_case(r, method, steps).map_err(|e| refuse(e.to_string()))?;
        return Ok(serde_json::to_string_pretty(&result).expect("results serialise"));
    }
    let sizes = sizes.unwrap_or_else(|| "128,256,512".into());
    let list: Option<Vec<u32>> = sizes.split(',').map(parse).collect();
    let list = list.ok_or_else(|| {
        refuse(format!(
            "--sizes {sizes}: expected resolutions 8 to 8192 like 128,256"
        ))
    })?;
    scale::scene(list[0], method).map_err(|e| refuse(e.to_string()))?;
    let exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("exnb"));
    Ok(case_rows(scale::run_all(
        &exe, &list, method, steps, threads,
    )))
}

/// Per-case results as a JSON array: each case's figures, or `{"error": …}` for one that failed.
fn case_rows<T: serde::Serialize>(results: Vec<Result<T, exnb::bench::BenchError>>) -> String {
    let rows: Vec<serde_json::Value> = results
        .into_iter()
        .map(|r| match r {
            Ok(c) => serde_json::to_value(c).unwrap_or_default(),
            Err(e) => serde_json::json!({ "error": e.to_string() }),
        })
        .collect();
    serde_json::to_string_pretty(&rows).expect("results serialise")
}

/// Prints a result's JSON and, with `--out`, writes it there atomically.
fn emit_json(json: &str, out: Option<PathBuf>) -> ExitCode {
    println!("{json}");
    if let Some(p) = out {
        if let Err(e) = exnb::io::write_atomic(&p, json.as_bytes()) {
            eprintln!("error: cannot write {}: {e}", p.display());
            return ExitCode::from(1);
        }
    }
    ExitCode::SUCCESS
}

fn validate(case: &str, set: &[String], out: Option<PathBuf>, quiet: bool) -> ExitCode {
    if let Err(e) = exnb::validation::scene(case, set) {
        eprintln!("error: validate {case}: {e}");
        return ExitCode::from(2);
    }
    let mut last = -1i32;
    let mut progress = |f: f64| {
        let pct = (f * 100.0).floor() as i32;
        if !quiet && pct / 10 != last / 10 {
            eprintln!("validate {case}: {pct}%");
            last = pct;
        }
    };
    let result = match exnb::validation::run(case, set, &mut progress) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: validate {case}: {e}");
            return ExitCode::from(1);
        }
    };
    let json = serde_json::to_string_pretty(&result).expect("validation results serialise");
    emit_json(&json, out)
}

/// A flag that SIGTERM, SIGINT, SIGHUP and SIGUSR1 (a farm's pre-emption or time limit, Ctrl-C,
/// a closed terminal; mpirun forwards SIGUSR1 to every rank) set: the run ends after the step in
/// progress, with a checkpoint of it. A second signal ends the process at once (status 130).
fn catch_stop_signals() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [SIGTERM, SIGINT, SIGHUP, SIGUSR1] {
        let registered = signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())
            .and_then(|_| signal_hook::flag::register(sig, stop.clone()));
        if let Err(e) = registered {
            eprintln!(
                "warning: cannot catch signal {sig}: {e}; it will end the run without a checkpoint"
            );
        }
    }
    stop
}

fn main() -> ExitCode {
    if let Err(e) = cpu_has_what_the_build_uses() {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    let cli = Cli::parse();
    match cli.command {
        Command::Validate {
            case,
            scene_options,
            out,
            threads,
            quiet,
        } => with_threads(threads, || {
            validate(&case, &scene_options.overrides(), out, quiet)
        }),
        Command::Bench { what, options } => with_threads(options.threads, || bench(&what, options)),
        Command::Run(args) => run(args),
        Command::Join {
            out,
            remove_parts,
            threads,
        } => with_threads(threads, || join(&out, remove_parts)),
    }
}

/// `exnb run`: the scene loaded, the run's options checked, and the run made over the ranks
/// `mpirun` started (or alone).
fn run(args: RunArgs) -> ExitCode {
    let RunArgs {
        scene,
        out,
        frames,
        scene_options,
        threads,
        quiet,
        resume,
        max_memory,
        collective_timeout,
    } = args;
    if let Err(e) = set_threads(threads) {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    // Under mpirun, this process is one rank of the run.
    let comm = match exnb::ranks::join() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let root = comm.as_ref().is_none_or(|c| c.rank() == 0);
    let quiet = quiet || !root;
    let collective_timeout = match checked_limits(max_memory, collective_timeout) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let mut set = scene_options.overrides();
    if let Some(f) = frames {
        set.push(format!("time.frames={f}"));
    }
    let scene = match load_scene(scene.as_deref(), &set) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if !quiet {
        for w in &scene.warnings {
            eprintln!("warning: {w}");
        }
    }
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(&scene.name));
    let stop = catch_stop_signals();
    let opts = RunOptions {
        out,
        progress: Progress::detect(quiet),
        resume,
        max_memory: max_memory.map(|gb| gb * 1e9),
        stop: Some(stop),
        collective_timeout,
    };
    if let Some(c) = comm.clone() {
        end_every_rank_on_panic(c);
    }
    let ran = driver::run_ranks(scene, &opts, comm);
    // The hook holds the communicator: dropping it lets MPI finalise.
    drop(std::panic::take_hook());
    match ran {
        Ok(s) => {
            if !quiet {
                print_done(&s, &opts.out);
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

/// `--max-memory` and `--collective-timeout` checked; returns the timeout (seconds).
fn checked_limits(max_memory: Option<f64>, timeout: Option<f64>) -> Result<f64, String> {
    if let Some(m) = max_memory.filter(|m| !(m.is_finite() && *m > 0.0)) {
        return Err(format!("--max-memory {m}: expected a number of GB > 0"));
    }
    let timeout = timeout.unwrap_or(exnb::driver::COLLECTIVE_TIMEOUT);
    if !(timeout.is_finite() && timeout >= 0.1) {
        return Err(format!(
            "--collective-timeout {timeout}: expected a number of seconds, at least 0.1"
        ));
    }
    Ok(timeout)
}

/// A rank that panics must end the run, not leave the others waiting for it.
fn end_every_rank_on_panic(c: std::sync::Arc<dyn exnb::ranks::Comm>) {
    std::panic::set_hook(Box::new(move |info| {
        eprintln!(
            "exnb: rank {}: {info}; ending all {} ranks",
            c.rank(),
            c.size()
        );
        c.abort(101);
    }));
}

/// The line a finished run ends with.
fn print_done(s: &exnb::driver::RunSummary, out: &std::path::Path) {
    eprintln!(
        "done: {} {} {}x{}x{}, {} frames, {} steps in {:.1} s ({:.0} ms/step); volume {:.4}% of start; results in {}",
        s.scene,
        s.method,
        s.cells[0],
        s.cells[1],
        s.cells[2],
        s.frames,
        s.steps,
        s.wall_seconds,
        s.mean_step_ms,
        100.0 * s.volume_end / s.volume_start.max(f64::MIN_POSITIVE),
        out.display()
    );
}
