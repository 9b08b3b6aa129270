//! Kill-safety: `emaprog dataset generate`, `train` and `reproduce`, killed with SIGKILL at
//! seeded random moments and run again, end with the bytes of an uninterrupted run; and whenever
//! a run is killed, every file under a final name is complete.
//!
//! For each command, at small scale:
//!
//! 1. one uninterrupted reference run, in the folder the killed runs use afterwards, then moved
//!    aside (so that absolute paths recorded in the outputs agree);
//! 2. at least [`KILLS`] runs killed with SIGKILL ([`Child::kill`]) after a delay uniform over the
//!    reference run's wall time, drawn from a fixed-seed ChaCha8 stream, in rounds of
//!    [`KILLS_PER_ROUND`] kills each resuming the previous one's work. After each kill, every file
//!    under a final name is the reference's file of the same name (compared as below), or a
//!    resumable intermediate checked against the reference in its own way: a spool chunk must
//!    hold the reference database's rows and their digest, a spool's `identity.json` its
//!    metadata, a checkpoint must be of the same run at an epoch it reached (the reference's own
//!    at the last epoch), a training log the reference's lines (its last line may be cut short,
//!    being appended); and no intermediate loses ground between the kills of a round;
//! 3. each round ends with a rerun to completion (`--resume` for `train`): the same final names
//!    as the reference, the same contents, and it must reuse what the killed runs finished (spool
//!    chunks, checkpoints, finished databases and models). The folder is then emptied for the
//!    next round. A run that finishes before its kill is checked the same way and ends its round.
//!
//! Compared byte for byte: everything but what records the clock. JSON files are compared byte
//! for byte with the values of the [`VOLATILE`] keys masked; the reports with the times and
//! latencies of their cost table and latency sentences masked ([`mask_report`]); a database's
//! `*.timing.json` in a study holds nothing but its wall-clock generation time, so it need only
//! be a number.
//!
//! Temporaries may survive a kill but never carry a final name, and nothing reads them back: the
//! durable writer's hidden siblings `.NAME.tmp-PID-N` ([`ema_nn::durable::temporary_sibling`]),
//! the Parquet file being assembled (`PATH.tmp`, one fixed name so that a killed assembly is
//! overwritten by the next, not accumulated) and a spool being created (`PATH.partial.new/`).
//! Any other file is a finding.

use ema_nn::durable::temporary_sibling;
use emaprog::dataset::{Dataset, Manifest};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::rc::Rc;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Kills per command, at least.
const KILLS: usize = 9;
/// Kills in a row before a rerun to completion.
const KILLS_PER_ROUND: usize = 3;
/// Runs per command at most (some finish before their kill).
const MAX_RUNS: usize = 30;

/// JSON keys whose values are wall-clock measurements, masked before comparing: epoch and
/// training seconds (`seconds`, `elapsed_s` in logs, checkpoints, `model.json` and the study's
/// results), the achieved GFLOP/s of LM's JᵀJ (a rate), a database's generation time, the
/// inference latency, and `reused`, which says what *this* run reused (a rerun after a kill
/// legitimately reuses what the uninterrupted run made).
const VOLATILE: [&str; 6] = [
    "seconds",
    "elapsed_s",
    "jtj_gflops",
    "generation_seconds",
    "latency_us",
    "reused",
];

/// The tests share the machine's cores: run them one at a time so that each kill delay, a
/// fraction of a reference time measured alone, lands where it was meant to.
fn serial() -> MutexGuard<'static, ()> {
    static SERIAL: Mutex<()> = Mutex::new(());
    SERIAL
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn emaprog() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_emaprog"));
    command.stdin(Stdio::null());
    command
}

/// Runs `command` to completion and returns its output; a failure is a finding.
fn run_to_end(mut command: Command) -> Output {
    let out = command.output().expect("emaprog runs");
    assert!(
        out.status.success(),
        "{command:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Every file under `dir`, by its path relative to `dir`.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, found: &mut BTreeMap<PathBuf, Vec<u8>>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(root, &path, found);
            } else if let Ok(bytes) = std::fs::read(&path) {
                let rel = path.strip_prefix(root).expect("under root").to_path_buf();
                found.insert(rel, bytes);
            }
        }
    }
    let mut found = BTreeMap::new();
    walk(dir, dir, &mut found);
    found
}

/// Whether `name` is the durable writer's temporary: `.NAME.tmp-PID-N`.
fn durable_temporary(name: &str) -> bool {
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    let Some((_, tail)) = name
        .strip_prefix('.')
        .and_then(|rest| rest.rsplit_once(".tmp-"))
    else {
        return false;
    };
    matches!(tail.split_once('-'), Some((pid, n)) if digits(pid) && digits(n))
}

/// Whether `rel` is, or lies in, a temporary (see the module documentation).
fn is_temporary(rel: &Path) -> bool {
    rel.iter().any(|part| {
        let name = part.to_string_lossy();
        durable_temporary(&name) || name.ends_with(".parquet.tmp") || name.ends_with(".partial.new")
    })
}

/// The files under final names.
fn finals(snapshot: &BTreeMap<PathBuf, Vec<u8>>) -> BTreeMap<&Path, &[u8]> {
    snapshot
        .iter()
        .filter(|(rel, _)| !is_temporary(rel))
        .map(|(rel, bytes)| (rel.as_path(), bytes.as_slice()))
        .collect()
}

/// `text` with the JSON value after every `"KEY":` of `keys` replaced by `#`: the rest is
/// compared byte for byte.
fn mask_json(text: &str, keys: &[&str]) -> String {
    let patterns: Vec<String> = keys.iter().map(|k| format!("\"{k}\":")).collect();
    let mut masked = String::with_capacity(text.len());
    let mut rest = text;
    while let Some((at, len)) = patterns
        .iter()
        .filter_map(|p| rest.find(p.as_str()).map(|at| (at, p.len())))
        .min()
    {
        masked.push_str(&rest[..at + len]);
        rest = &rest[at + len..];
        let blank = rest.len() - rest.trim_start_matches(' ').len();
        masked.push_str(&rest[..blank]);
        rest = &rest[blank..];
        masked.push('#');
        rest = &rest[json_value_len(rest)..];
    }
    masked.push_str(rest);
    masked
}

/// Length of the JSON value `s` starts with (a scalar, a string, an object or an array).
fn json_value_len(s: &str) -> usize {
    let (mut depth, mut in_string, mut escaped) = (0usize, false, false);
    for (i, b) in s.bytes().enumerate() {
        if in_string {
            match b {
                _ if escaped => escaped = false,
                b'\\' => escaped = true,
                b'"' => {
                    in_string = false;
                    if depth == 0 {
                        return i + 1;
                    }
                }
                _ => {}
            }
            continue;
        }
        match b {
            b'"' => in_string = true,
            b'{' | b'[' => depth += 1,
            b'}' | b']' if depth == 0 => return i,
            b'}' | b']' => {
                depth -= 1;
                if depth == 0 {
                    return i + 1;
                }
            }
            b',' | b'\n' if depth == 0 => return i,
            _ => {}
        }
    }
    s.len()
}

/// A report (Markdown or HTML) with what describes this run's clock masked: every number
/// followed by ` s` or ` µs` (the computational-cost table, the latency sentences), a
/// database time lost to a kill, and the cost table's "this run" cells (`generated`/`trained`
/// against `reused`).
fn mask_report(text: &str) -> String {
    let text = text.replace(LOST_TIME, "# s");
    let mut masked = String::with_capacity(text.len());
    let mut rest = text.as_str();
    while !rest.is_empty() {
        let number = rest
            .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-'))
            .unwrap_or(rest.len());
        let number = if number == 0 {
            ["NaN", "inf"]
                .iter()
                .find(|w| rest.starts_with(*w))
                .map_or(0, |w| w.len())
        } else {
            number
        };
        let after = &rest[number..];
        let unit = [" µs", " s"].iter().find(|u| {
            after.starts_with(*u)
                && !after[u.len()..]
                    .chars()
                    .next()
                    .is_some_and(char::is_alphanumeric)
        });
        if number > 0 && unit.is_some() {
            masked.push('#');
            rest = after;
            continue;
        }
        let step = if number > 0 {
            number
        } else {
            rest.chars().next().map_or(1, char::len_utf8)
        };
        masked.push_str(&rest[..step]);
        rest = &rest[step..];
    }
    for word in ["generated", "trained", "reused"] {
        masked = masked
            .replace(&format!("| {word} |"), "| # |")
            .replace(&format!("<td>{word}</td>"), "<td>#</td>");
    }
    masked
}

/// The cost table's time of a database whose run was killed before it wrote its time down.
const LOST_TIME: &str = "not recorded (its run was interrupted)";

/// What a file must be compared as.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Compare {
    /// Every byte.
    Bytes,
    /// Every byte but the values of [`VOLATILE`] keys.
    Json,
    /// Every byte but [`mask_report`]'s.
    Report,
    /// A wall-clock measurement alone (`*.timing.json`): only that it is a number.
    Seconds,
}

/// How files of a command are compared, by name.
fn compare_as(rel: &Path) -> Compare {
    let name = rel.to_string_lossy();
    if name.ends_with(".timing.json") {
        Compare::Seconds
    } else if name.ends_with(".json") || name.ends_with(".jsonl") {
        Compare::Json
    } else if name.ends_with(".md") || name.ends_with(".html") {
        Compare::Report
    } else {
        Compare::Bytes
    }
}

/// Asserts that `actual` is the reference's `expected`, as [`compare_as`] says.
fn assert_same(rel: &Path, expected: &[u8], actual: &[u8], when: &str) {
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    let (want, got) = match compare_as(rel) {
        Compare::Bytes => (expected.to_vec(), actual.to_vec()),
        Compare::Json => (
            mask_json(&text(expected), &VOLATILE).into_bytes(),
            mask_json(&text(actual), &VOLATILE).into_bytes(),
        ),
        Compare::Report => (
            mask_report(&text(expected)).into_bytes(),
            mask_report(&text(actual)).into_bytes(),
        ),
        Compare::Seconds => {
            assert!(
                text(actual).trim().parse::<f64>().is_ok(),
                "{when}: {} is not a number of seconds: {:?}",
                rel.display(),
                text(actual)
            );
            return;
        }
    };
    if want != got {
        let at = want
            .iter()
            .zip(&got)
            .position(|(a, b)| a != b)
            .unwrap_or(want.len().min(got.len()));
        let around = |b: &[u8]| text(&b[at.saturating_sub(80)..(at + 80).min(b.len())]);
        panic!(
            "{when}: {} differs from the reference ({} bytes, reference {}) from byte {at}:\n\
             here:      {:?}\nreference: {:?}",
            rel.display(),
            got.len(),
            want.len(),
            around(&got),
            around(&want)
        );
    }
}

/// What was left in the output folder by a kill, beyond the finished finals.
#[derive(Debug, Default)]
struct Progress {
    /// Spool chunks, by spool.
    chunks: BTreeMap<PathBuf, BTreeSet<PathBuf>>,
    /// Spools holding their `identity.json`.
    identities: BTreeSet<PathBuf>,
    /// Checkpoint epoch, by model folder.
    epochs: BTreeMap<PathBuf, u64>,
}

/// A command under test.
trait Case {
    /// Its name in messages.
    fn name(&self) -> &'static str;
    /// The command writing into `out`; `rerun`: a run after a kill.
    fn command(&self, out: &Path, rerun: bool) -> Command;
    /// Checks a resumable intermediate `rel` left by a kill (the reference's outputs are in
    /// `reference`), and records it in `progress`; false if `rel` is not one.
    fn intermediate(
        &self,
        reference: &Path,
        rel: &Path,
        bytes: &[u8],
        progress: &mut Progress,
    ) -> bool;
    /// Checks that a rerun to completion reused what the folder held before it (`before`).
    fn resumed(&self, before: &BTreeMap<PathBuf, Vec<u8>>, output: &Output, out: &Path);
}

/// After a kill: every file under a final name is the reference's or a valid intermediate, and
/// no intermediate lost ground against the previous kill of the round.
fn check_killed(case: &dyn Case, reference: &Path, out: &Path, previous: &Progress) -> Progress {
    let expected = files(reference);
    let snapshot = files(out);
    let mut progress = Progress::default();
    for (rel, bytes) in finals(&snapshot) {
        if case.intermediate(reference, rel, bytes, &mut progress) {
            continue;
        }
        let want = expected.get(rel).unwrap_or_else(|| {
            panic!(
                "{} after a kill: {} is neither a final output nor a resumable intermediate",
                case.name(),
                rel.display()
            )
        });
        assert_same(rel, want, bytes, &format!("{} after a kill", case.name()));
    }
    // A spool has its identity until its database is in place (then it is being removed); a
    // resumed run keeps the chunks the killed one finished, and checkpoints do not go back.
    let in_place = |spool: &Path| {
        let database = spool.with_extension("");
        snapshot.contains_key(&database)
            && snapshot.contains_key(&PathBuf::from(format!(
                "{}.manifest.json",
                database.display()
            )))
    };
    for spool in progress.chunks.keys().filter(|s| !in_place(s)) {
        assert!(
            progress.identities.contains(spool),
            "{}: {} has chunks but no identity.json",
            case.name(),
            spool.display()
        );
    }
    for (spool, before) in previous.chunks.iter().filter(|(s, _)| !in_place(s)) {
        let now = progress.chunks.get(spool);
        assert!(
            now.is_some_and(|now| now.is_superset(before)),
            "{}: chunks of {} lost between kills",
            case.name(),
            spool.display()
        );
    }
    for (dir, &before) in &previous.epochs {
        if let Some(&now) = progress.epochs.get(dir) {
            assert!(
                now >= before,
                "{}: the checkpoint of {} went back from epoch {before} to {now}",
                case.name(),
                dir.display()
            );
        }
    }
    progress
}

/// A completed run: the finals are the reference's, name for name.
fn check_complete(case: &dyn Case, reference: &Path, out: &Path, when: &str) {
    let expected = files(reference);
    let snapshot = files(out);
    let (want, got) = (finals(&expected), finals(&snapshot));
    assert_eq!(
        want.keys().collect::<Vec<_>>(),
        got.keys().collect::<Vec<_>>(),
        "{} {when}: not the reference's files",
        case.name()
    );
    for (rel, bytes) in got {
        assert_same(rel, want[rel], bytes, &format!("{} {when}", case.name()));
    }
}

/// Counts of one command's kill test.
#[derive(Debug)]
struct Tally {
    kills: usize,
    completions: usize,
    reference_s: f64,
    total_s: f64,
    temporaries_left: usize,
}

/// The whole procedure of the module documentation for `case`, in `root`.
fn kill_test(case: &dyn Case, root: &Path, seed: u64) -> Tally {
    let clock = Instant::now();
    let (out, reference) = (root.join("out"), root.join("reference"));
    let t0 = Instant::now();
    run_to_end(case.command(&out, false));
    let duration = t0.elapsed();
    std::fs::rename(&out, &reference).unwrap();
    let names: BTreeSet<PathBuf> = files(&reference).into_keys().collect();
    assert!(
        !names.iter().any(|rel| is_temporary(rel)),
        "{}: an uninterrupted run left temporaries",
        case.name()
    );

    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut kills, mut completions, mut streak, mut temporaries_left) = (0, 0, 0, 0);
    let mut progress = Progress::default();
    let mut finish_round = |output: Output, before: &BTreeMap<PathBuf, Vec<u8>>, when: &str| {
        check_complete(case, &reference, &out, when);
        case.resumed(before, &output, &out);
        temporaries_left += files(&out).keys().filter(|rel| is_temporary(rel)).count();
        std::fs::remove_dir_all(&out).unwrap();
    };
    for _ in 0..MAX_RUNS {
        if streak == KILLS_PER_ROUND || kills >= KILLS {
            let before = files(&out);
            let output = run_to_end(case.command(&out, true));
            finish_round(output, &before, "rerun to completion after kills");
            completions += 1;
            (streak, progress) = (0, Progress::default());
            if kills >= KILLS {
                break;
            }
            continue;
        }
        let delay = duration.mul_f64(rng.random::<f64>());
        let before = files(&out);
        let mut child = case
            .command(&out, streak > 0)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("emaprog starts");
        if let Some(output) = wait_or_kill(&mut child, delay) {
            // Finished before its kill: a completion like any other, and the round ends.
            finish_round(output, &before, "run that finished before its kill");
            completions += 1;
            (streak, progress) = (0, Progress::default());
            continue;
        }
        kills += 1;
        streak += 1;
        progress = check_killed(case, &reference, &out, &progress);
        let left = files(&out);
        eprintln!(
            "{}: killed after {delay:.2?}: {} of the {} files in place, spooled chunks {:?}, \
             checkpoint epochs {:?}, {} temporaries",
            case.name(),
            left.keys().filter(|rel| names.contains(*rel)).count(),
            names.len(),
            progress
                .chunks
                .values()
                .map(BTreeSet::len)
                .collect::<Vec<_>>(),
            progress.epochs.values().collect::<Vec<_>>(),
            left.keys().filter(|rel| is_temporary(rel)).count()
        );
    }
    assert!(
        kills >= KILLS && streak == 0,
        "{}: {kills} kills in {MAX_RUNS} runs, {streak} of them not followed by a completion",
        case.name()
    );
    Tally {
        kills,
        completions,
        reference_s: duration.as_secs_f64(),
        total_s: clock.elapsed().as_secs_f64(),
        temporaries_left,
    }
}

/// Lets `child` run for `delay`, then SIGKILLs it. Returns its output if it finished first.
fn wait_or_kill(child: &mut Child, delay: Duration) -> Option<Output> {
    // Drain the pipes meanwhile, so that a chatty run never blocks on a full pipe.
    let drain = |pipe: Option<Box<dyn std::io::Read + Send>>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            if let Some(mut pipe) = pipe {
                let _ = pipe.read_to_end(&mut bytes);
            }
            bytes
        })
    };
    let stdout = drain(child.stdout.take().map(|p| Box::new(p) as _));
    let stderr = drain(child.stderr.take().map(|p| Box::new(p) as _));
    let deadline = Instant::now() + delay;
    let status = loop {
        if let Some(status) = child.try_wait().expect("status") {
            break Some(status);
        }
        let now = Instant::now();
        if now >= deadline {
            break None;
        }
        std::thread::sleep((deadline - now).min(Duration::from_millis(2)));
    };
    match status {
        Some(status) => {
            let output = Output {
                status,
                stdout: stdout.join().unwrap(),
                stderr: stderr.join().unwrap(),
            };
            assert!(
                status.success(),
                "a run failed: {}",
                String::from_utf8_lossy(&output.stderr)
            );
            Some(output)
        }
        None => {
            // `Child::kill` sends SIGKILL on Unix.
            child.kill().expect("SIGKILL");
            child.wait().expect("reaped");
            None
        }
    }
}

fn report(case: &str, tally: &Tally) {
    eprintln!(
        "{case}: {} kills, {} completions, reference run {:.2} s, whole test {:.1} s, \
         {} temporaries left behind",
        tally.kills, tally.completions, tally.reference_s, tally.total_s, tally.temporaries_left
    );
}

// ---------------------------------------------------------------------------------------------
// dataset generate

/// A design over k1, k2 of 16 grid points and `lhs` LHS points.
fn design(dir: &Path, lhs: usize) -> PathBuf {
    let path = dir.join("design.toml");
    let text = format!(
        "name = \"kill\"\nfaults = [\"k1\", \"k2\"]\nseed = 7\n[[parts]]\nkind = \"grid\"\n\
         levels = [4, 4]\n[[parts]]\nkind = \"lhs\"\ncount = {lhs}\n"
    );
    std::fs::write(&path, text).unwrap();
    path
}

/// Rows per spool chunk and row group.
const CHUNK_ROWS: &str = "64";

fn generate_command(design: &Path, out: &Path) -> Command {
    let mut command = emaprog();
    command
        .args(["dataset", "generate", "--json", "--chunk-rows", CHUNK_ROWS])
        .arg("--design")
        .arg(design)
        .arg("--out")
        .arg(out);
    command
}

/// The reference database at `path`, read once.
fn reference_database(path: &Path) -> Rc<Dataset> {
    thread_local! {
        static READ: RefCell<BTreeMap<PathBuf, Rc<Dataset>>> = RefCell::default();
    }
    READ.with_borrow_mut(|read| {
        read.entry(path.to_path_buf())
            .or_insert_with(|| Rc::new(Dataset::open(path).unwrap()))
            .clone()
    })
}

/// A spool chunk left by a kill: `PATH.partial/chunk-ID.f64`, the little-endian currents of
/// its rows and their SHA-256, which must be the reference database's rows.
fn check_chunk(reference: &Path, database: &Path, chunk: &str, bytes: &[u8]) {
    let id: usize = chunk
        .strip_prefix("chunk-")
        .and_then(|c| c.strip_suffix(".f64"))
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("{chunk}: not a chunk name"));
    let data = reference_database(&reference.join(database));
    let (c, n) = (data.metadata().chunk_rows as usize, data.signal_width());
    let first = data.metadata().index_start as usize;
    let (start, end) = (id * c - first, ((id + 1) * c - first).min(data.rows()));
    let payload: Vec<u8> = data.signals()[start * n..end * n]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    assert!(
        bytes.len() == payload.len() + 32 && bytes[..payload.len()] == payload[..],
        "{chunk}: not the currents of rows {start}..{end}"
    );
    use sha2::Digest;
    assert_eq!(
        bytes[payload.len()..],
        sha2::Sha256::digest(&payload)[..],
        "{chunk}: digest"
    );
}

/// A spool file: a chunk; `identity.json`, which must be the reference database's metadata; or
/// `simulated_seconds`, the wall-clock time its chunks took, which must be a time.
fn check_spool(reference: &Path, rel: &Path, bytes: &[u8], progress: &mut Progress) -> bool {
    let Some(spool) = rel.parent() else {
        return false;
    };
    let Some(database) = spool
        .to_str()
        .and_then(|s| s.strip_suffix(".partial"))
        .map(PathBuf::from)
    else {
        return false;
    };
    let name = rel.file_name().unwrap().to_string_lossy();
    if name == "simulated_seconds" {
        let text = String::from_utf8_lossy(bytes);
        let seconds: f64 = text
            .strip_suffix('\n')
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("{}: not a time: {text:?}", rel.display()));
        assert!(seconds >= 0.0, "{}: {seconds} s", rel.display());
        return true;
    }
    if name == "identity.json" {
        let manifest = Manifest::read(&reference.join(&database)).unwrap();
        assert_eq!(
            String::from_utf8_lossy(bytes),
            serde_json::to_string_pretty(&manifest.metadata).unwrap(),
            "{}: not the database's identity",
            rel.display()
        );
    } else {
        check_chunk(reference, &database, &name, bytes);
    }
    let chunks = progress.chunks.entry(spool.to_path_buf()).or_default();
    if name == "identity.json" {
        progress.identities.insert(spool.to_path_buf());
    } else {
        chunks.insert(rel.to_path_buf());
    }
    true
}

/// Spool chunks in a snapshot.
fn chunks_in(before: &BTreeMap<PathBuf, Vec<u8>>, spool: &Path) -> usize {
    before
        .keys()
        .filter(|rel| rel.parent() == Some(spool) && rel.extension().is_some_and(|e| e == "f64"))
        .count()
}

struct Generate {
    design: PathBuf,
}

impl Case for Generate {
    fn name(&self) -> &'static str {
        "dataset generate"
    }

    fn command(&self, out: &Path, _: bool) -> Command {
        generate_command(&self.design, &out.join("db.parquet"))
    }

    fn intermediate(&self, reference: &Path, rel: &Path, bytes: &[u8], p: &mut Progress) -> bool {
        check_spool(reference, rel, bytes, p)
    }

    fn resumed(&self, before: &BTreeMap<PathBuf, Vec<u8>>, output: &Output, _: &Path) {
        let report: Value = serde_json::from_slice(&output.stdout).unwrap();
        let spool = Path::new("db.parquet.partial");
        let complete = before.contains_key(Path::new("db.parquet"))
            && before.contains_key(Path::new("db.parquet.manifest.json"));
        if complete {
            assert_eq!(report["up_to_date"], true, "{report}");
        } else {
            assert_eq!(
                report["chunks_reused"],
                chunks_in(before, spool),
                "the rerun did not reuse the spooled chunks: {report}"
            );
        }
    }
}

#[test]
fn generate_killed_at_random_moments_ends_with_the_uninterrupted_bytes() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    // 2,400 rows: 38 chunks.
    let design = design(dir.path(), 2_384);
    let tally = kill_test(&Generate { design }, dir.path(), 1);
    report("dataset generate", &tally);
}

// ---------------------------------------------------------------------------------------------
// train

/// A training log line by line: each complete line is the reference's line of the same epoch
/// (timings masked); the last may be cut short, being appended when the kill came.
fn check_log(reference: &Path, rel: &Path, bytes: &[u8]) {
    let want = std::fs::read_to_string(reference.join(rel)).unwrap();
    let text = String::from_utf8_lossy(bytes);
    let mut lines: Vec<&str> = text.split_inclusive('\n').collect();
    if lines.last().is_some_and(|l| !l.ends_with('\n')) {
        lines.pop();
    }
    let want: Vec<&str> = want.split_inclusive('\n').collect();
    assert!(
        lines.len() <= want.len(),
        "{}: more epochs than the reference",
        rel.display()
    );
    for (line, want) in lines.iter().zip(want) {
        assert_eq!(
            mask_json(line, &VOLATILE),
            mask_json(want, &VOLATILE),
            "{}: a line differs from the reference's",
            rel.display()
        );
    }
}

/// A checkpoint: parses, is of the reference's run, at an epoch the reference reached; at the
/// reference's last epoch it is the reference's checkpoint.
fn check_checkpoint(reference: &Path, rel: &Path, bytes: &[u8], progress: &mut Progress) {
    let want = std::fs::read(reference.join(rel)).unwrap();
    let (c, w): (Value, Value) = (
        serde_json::from_slice(bytes).unwrap_or_else(|e| panic!("{}: {e}", rel.display())),
        serde_json::from_slice(&want).unwrap(),
    );
    for same in ["format_version", "method", "fingerprint"] {
        assert_eq!(c[same], w[same], "{}: {same}", rel.display());
    }
    let epoch = c["epoch"].as_u64().expect("an epoch");
    assert!(
        (1..=w["epoch"].as_u64().unwrap()).contains(&epoch),
        "{}: epoch {epoch}",
        rel.display()
    );
    assert_eq!(
        c["params"].as_array().map(Vec::len),
        w["params"].as_array().map(Vec::len)
    );
    if c["epoch"] == w["epoch"] {
        assert_same(rel, &want, bytes, "a checkpoint at the last epoch");
    }
    progress
        .epochs
        .insert(rel.parent().unwrap().to_path_buf(), epoch);
}

/// A model folder's intermediates: its checkpoint and its log.
fn check_training(reference: &Path, rel: &Path, bytes: &[u8], progress: &mut Progress) -> bool {
    match rel.file_name().and_then(|n| n.to_str()) {
        Some("checkpoint.json") => check_checkpoint(reference, rel, bytes, progress),
        Some("train.log.jsonl") => check_log(reference, rel, bytes),
        _ => return false,
    }
    true
}

struct Train {
    data: PathBuf,
}

impl Case for Train {
    fn name(&self) -> &'static str {
        "train"
    }

    fn command(&self, out: &Path, rerun: bool) -> Command {
        let mut command = emaprog();
        command
            .args([
                "train",
                "--hidden",
                "6",
                "--epochs",
                "40",
                "--max-fail",
                "40",
            ])
            .arg("--data")
            .arg(&self.data)
            .arg("--out")
            .arg(out.join("model"));
        if rerun {
            command.arg("--resume");
        }
        command
    }

    fn intermediate(&self, reference: &Path, rel: &Path, bytes: &[u8], p: &mut Progress) -> bool {
        check_training(reference, rel, bytes, p)
    }

    fn resumed(&self, before: &BTreeMap<PathBuf, Vec<u8>>, output: &Output, _: &Path) {
        let printed = String::from_utf8_lossy(&output.stdout);
        assert_eq!(
            printed.contains("(resumed)"),
            before.contains_key(Path::new("model/checkpoint.json")),
            "a rerun resumes exactly when a checkpoint exists: {printed}"
        );
    }
}

#[test]
fn train_killed_at_random_moments_ends_with_the_uninterrupted_bytes() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let design = design(dir.path(), 184);
    let data = dir.path().join("data.parquet");
    run_to_end(generate_command(&design, &data));
    let tally = kill_test(&Train { data }, &dir.path().join("train"), 2);
    report("train", &tally);
}

// ---------------------------------------------------------------------------------------------
// reproduce

/// The small study of `tests/reproduce.rs` (two databases, two networks) with more epochs, so
/// that kills land in training too, and a short identifiability analysis.
const STUDY: &str = r#"
case = "custom"
seed = 3
sampling = "point"

[design]
name = "small"
faults = ["k1", "k2"]
[[design.parts]]
kind = "grid"
levels = 3
[[design.parts]]
kind = "lhs"
count = 40

[training]
method = "lm"
hidden = [3]
seed = 0
val_fraction = 0.1
max_fail = 30
max_epochs = 30

[window]
hidden = [3]

[evaluation]
tests = 10
heldout = 20
seed = 1
noise_percent = [0.0, 1.0]
latency_repeats = 2
bound_points = 4
calibration_signals = 20
"#;

struct Reproduce {
    config: PathBuf,
}

impl Case for Reproduce {
    fn name(&self) -> &'static str {
        "reproduce"
    }

    fn command(&self, out: &Path, _: bool) -> Command {
        let mut command = emaprog();
        command
            .args(["reproduce", "--config"])
            .arg(&self.config)
            .arg("--out")
            .arg(out);
        command
    }

    fn intermediate(&self, reference: &Path, rel: &Path, bytes: &[u8], p: &mut Progress) -> bool {
        rel.starts_with("data") && check_spool(reference, rel, bytes, p)
            || rel.starts_with("models") && check_training(reference, rel, bytes, p)
    }

    fn resumed(&self, before: &BTreeMap<PathBuf, Vec<u8>>, _: &Output, out: &Path) {
        let run: Value =
            serde_json::from_slice(&std::fs::read(out.join("run.json")).unwrap()).unwrap();
        let had = |path: &str| {
            let rel = Path::new(path).strip_prefix(out).unwrap().to_path_buf();
            before.contains_key(&rel)
        };
        for (key, db) in run["databases"].as_object().unwrap() {
            let path = db["path"].as_str().unwrap();
            let complete = had(path) && had(&format!("{path}.manifest.json"));
            assert_eq!(db["reused"], complete, "database {key}: reused");
        }
        for (label, net) in run["networks"].as_object().unwrap() {
            let dir = net["model_dir"].as_str().unwrap();
            let complete =
                had(&format!("{dir}/model.json")) && had(&format!("{dir}/model.safetensors"));
            assert_eq!(net["reused"], complete, "network {label}: reused");
        }
    }
}

#[test]
fn reproduce_killed_at_random_moments_ends_with_the_uninterrupted_bytes() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("study.toml");
    std::fs::write(&config, STUDY).unwrap();
    let tally = kill_test(&Reproduce { config }, &dir.path().join("study"), 3);
    report("reproduce", &tally);
}

// ---------------------------------------------------------------------------------------------
// Kill windows too narrow for a random delay to find reliably, set up by hand.

/// Killed halfway through removing the spool of a finished database (the spool's entries go in
/// directory order, identity.json perhaps first): the rerun finishes the removal.
#[test]
fn a_half_removed_spool_beside_a_finished_database_is_removed() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let design = design(dir.path(), 48);
    let out = dir.path().join("db.parquet");
    run_to_end(generate_command(&design, &out));
    let bytes = std::fs::read(&out).unwrap();
    let spool = dir.path().join("db.parquet.partial");
    std::fs::create_dir(&spool).unwrap();
    std::fs::write(spool.join("chunk-000000000.f64"), b"left over").unwrap();
    let rerun = run_to_end(generate_command(&design, &out));
    let report: Value = serde_json::from_slice(&rerun.stdout).unwrap();
    assert_eq!(report["up_to_date"], true, "{report}");
    assert!(!spool.exists());
    assert_eq!(std::fs::read(&out).unwrap(), bytes);
}

/// Killed after a study's database was complete but before its generation time was written:
/// the rerun reuses the database and leaves the same files as an uninterrupted run.
#[test]
fn a_study_killed_before_recording_a_generation_time_ends_with_the_same_files() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("study.toml");
    std::fs::write(&config, STUDY).unwrap();
    let case = Reproduce { config };
    let out = dir.path().join("study");
    run_to_end(case.command(&out, false));
    let names: Vec<PathBuf> = files(&out).into_keys().collect();
    let timing: Vec<&PathBuf> = names
        .iter()
        .filter(|rel| rel.to_string_lossy().ends_with(".timing.json"))
        .collect();
    assert_eq!(timing.len(), 2);
    std::fs::remove_file(out.join(timing[0])).unwrap();
    run_to_end(case.command(&out, true));
    assert_eq!(files(&out).into_keys().collect::<Vec<_>>(), names);
    let seconds = std::fs::read_to_string(out.join(timing[0])).unwrap();
    assert!(seconds.trim().parse::<f64>().unwrap().is_nan(), "{seconds}");
}

// ---------------------------------------------------------------------------------------------
// The helpers themselves.

#[test]
fn temporaries_and_masks_are_recognised() {
    let tmp = temporary_sibling(Path::new("out/models/N3/model.json"));
    assert!(is_temporary(&tmp), "{}", tmp.display());
    assert!(is_temporary(Path::new(
        "data/x.parquet.partial.new/identity.json"
    )));
    assert!(is_temporary(Path::new("data/x.parquet.tmp")));
    for name in [
        "model.json",
        "data/x.parquet",
        "data/x.parquet.partial/chunk-000000001.f64",
        ".hidden",
        ".a.tmp-12",
    ] {
        assert!(!is_temporary(Path::new(name)), "{name}");
    }
    assert_eq!(
        mask_json(
            "{\"a\": 1, \"seconds\": 2.5e-3,\n \"latency_us\": {\"max\": 3}, \"b\":\"s\"}",
            &VOLATILE
        ),
        "{\"a\": 1, \"seconds\": #,\n \"latency_us\": #, \"b\":\"s\"}"
    );
    assert_eq!(
        mask_json("{\"epoch\":3,\"seconds\":0.01}\n", &VOLATILE),
        "{\"epoch\":3,\"seconds\":#}\n"
    );
    assert_eq!(
        mask_report("| database | 1.5 s | generated |\nmedian 2.25 µs, 3 signals, 0.5 s"),
        "| database | # s | # |\nmedian # µs, 3 signals, # s"
    );
    assert_eq!(
        mask_report(&format!("| database | {LOST_TIME} | reused |")),
        "| database | # s | # |"
    );
}
